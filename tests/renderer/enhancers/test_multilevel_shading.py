"""Multilevel shading: unsharp masking and exaggerated shading against NumPy, the coarse gradient
plumbing (levels that agree change nothing), and detail enhanced on a real volume."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.enhancers import MultilevelShading
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.tf.transfer_function import TransferFunction

from ._scene import N, Scene, apply, numpy_of, orbit, random_record, store_of

SHADED = dict(ambient=0.2, diffuse=0.8, specular=0.0)




def unit_towards(g, view):
    n = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-15)
    return np.where(((n * view).sum(1) < 0)[:, None], -n, n)


@pytest.mark.parametrize("exaggeration", [0.0, 0.6])
def test_step_follows_the_formulas(m, exaggeration):
    tool = MultilevelShading(unsharp=1.5, exaggeration=exaggeration, gain=3.0)
    rec, ref = random_record(m, seed=13)
    got = numpy_of(apply(m, tool, rec))
    fine, coarse = ref["fine_gradient"], ref["coarse_gradient"]
    np.testing.assert_allclose(got["gradient"], ref["gradient"] + 1.5 * (fine - coarse), rtol=1e-5,
                               atol=1e-5)
    view = -ref["direction"]
    n_f, n_c = unit_towards(fine, view), unit_towards(coarse, view)
    l_c = view - (view * n_c).sum(1, keepdims=True) * n_c
    l_c /= np.linalg.norm(l_c, axis=1, keepdims=True)
    e = 0.5 + 0.5 * np.clip(3.0 * (n_f * l_c).sum(1), -1, 1)
    np.testing.assert_allclose(got["c_alpha"], ref["c_alpha"] * (1 + exaggeration * (e - 1))[:, None],
                               rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got["ambient"], ref["ambient"] + exaggeration * ref["diffuse"], rtol=1e-6)
    np.testing.assert_allclose(got["diffuse"], ref["diffuse"] * (1 - exaggeration), rtol=1e-5, atol=1e-7)


def test_levels_that_agree_change_nothing(m, tmp_path):
    """A linear ramp has the same gradient at every level (up to 8-bit codes): no enhancement."""
    x = (np.arange(N) + 0.5) / N
    ramp = np.broadcast_to(0.2 + 0.6 * (0.6 * x[None, None, :] + 0.4 * x[None, :, None]), (N, N, N))
    scene = Scene(m, store_of(np.array(ramp), tmp_path),
                  {"extinction": [[0.0, 3.0]], "color": [[0.0, 1.0, 1.0, 1.0]]})
    cam = orbit(20, size=16, fov=5)
    plain = scene.render(cam, **SHADED)
    sharp = scene.render(cam, enhancers=[MultilevelShading(unsharp=3.0)], **SHADED)
    assert plain[..., 3].min() > 0.5
    np.testing.assert_allclose(sharp, plain, atol=0.02)


def test_unsharp_masking_enhances_detail_on_a_real_volume(m, neghip_store):
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    tf = PreintegratedTF.bind(TransferFunction.preset("moderately_opaque"), value_range=store.value_range)
    cam = orbit(30, size=32, fov=30, distance=2.0)
    render = lambda ch: RayCaster(RenderSettings(**SHADED), enhancers=ch).render(  # noqa: E731
        cam.rays(m), cut.index, cut.atlas, tf, geometry).image(32, 32)
    plain, none, sharp = render(()), render([MultilevelShading(unsharp=0.0)]), render(
        [MultilevelShading(unsharp=1.0)])
    np.testing.assert_array_equal(none, plain)
    # more local contrast of the shading inside the opaque object: the Laplacian of the
    # un-premultiplied luminance grows
    opaque = plain[1:-1, 1:-1, 3] > 0.9
    assert opaque.sum() > 200

    def high_pass(im):
        lum = im[..., :3].mean(-1) / np.maximum(im[..., 3], 1e-6)
        lap = 4 * lum[1:-1, 1:-1] - lum[:-2, 1:-1] - lum[2:, 1:-1] - lum[1:-1, :-2] - lum[1:-1, 2:]
        return np.abs(lap)[opaque].mean()

    assert high_pass(sharp) > 1.03 * high_pass(plain)


def test_parameters_are_validated():
    with pytest.raises(LfsimError, match="exaggeration"):
        MultilevelShading(exaggeration=2.0)
    with pytest.raises(LfsimError, match="unsharp"):
        MultilevelShading(unsharp=-1.0)
