"""MImDA (SPEC Eq. 3): against a NumPy transcription of the equation, γ = 0 is DVR bit for bit,
the important core shines through the shell as γ grows, and early termination keeps its bound."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.kernel.compositing import FrontToBack
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.kernel.mimda import MImDA
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.tf.transfer_function import TransferFunction

from ..enhancers._scene import Scene, core_in_shell, orbit, store_of


CORE_TF = {"extinction": [[0.0, 0.0], [0.2, 0.0], [0.25, 8.0], [1.0, 8.0]],
           "color": [[0.0, 0.0, 1.0, 0.0], [0.5, 0.0, 1.0, 0.0], [0.6, 1.0, 0.0, 0.0],
                     [1.0, 1.0, 0.0, 0.0]],
           "importance": [[0.0, 0.1], [0.5, 0.1], [0.6, 1.0]]}




@pytest.fixture(scope="module")
def core(m, tmp_path_factory):
    """Important core (s = 0.7, red, i = 1) of radius 0.2 m in a shell (s = 0.3, green, i = 0.1)."""
    store = store_of(core_in_shell(),
                     tmp_path_factory.mktemp("mimda"))
    return Scene(m, store, CORE_TF)


def mimda_reference(c_alpha, alpha, importance, gamma, i_tf, threshold):
    """Eq. 3 per ray, segment by segment, stopping when (1 − γ (i_tf − i_max)) A ≥ threshold."""
    steps, n = alpha.shape
    C, A, i_max = np.zeros((n, 3)), np.zeros(n), np.zeros(n)
    done = np.zeros(n, bool)
    for k in range(steps):
        live = ~done
        beta = 1 - gamma * np.maximum(importance[k] - i_max, 0)
        C = np.where(live[:, None], C * beta[:, None] + (1 - beta * A)[:, None] * c_alpha[k], C)
        A = np.where(live, A * beta + (1 - beta * A) * alpha[k], A)
        i_max = np.where(live & (alpha[k] > 0), np.maximum(i_max, importance[k]), i_max)
        done |= (1 - gamma * np.maximum(i_tf - i_max, 0)) * A >= threshold
    return C, A, done


@pytest.mark.parametrize("gamma", [0.0, 0.4, 0.9])
def test_compositor_matches_the_equation(m, gamma):
    rng = np.random.default_rng(4)
    steps, n = 12, 64
    alpha = rng.uniform(0, 0.35, (steps, n))
    alpha[rng.uniform(size=(steps, n)) < 0.2] = 0
    ca = alpha[..., None] * rng.uniform(0, 1, (steps, n, 3))
    imp = rng.uniform(0, 0.8, (steps, n))
    comp = MImDA(gamma, early_termination=0.9)
    state = comp.init(m, n, max_importance=m.Float(0.8))
    done = np.zeros(n, bool)
    for k in range(steps):
        state = comp.step(state, m.Array3f(*ca[k].T.astype(np.float32)),
                          m.Float(alpha[k].astype(np.float32)), m.Float(imp[k].astype(np.float32)),
                          m.Bool(~done))
        done |= np.asarray(comp.done(state))
    C, A, want_done = mimda_reference(ca, alpha, imp, gamma, 0.8, 0.9)
    np.testing.assert_array_equal(done, want_done)
    np.testing.assert_allclose(np.asarray(state.alpha), A, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np.asarray(state.color.x), C[:, 0], rtol=1e-4, atol=1e-6)
    assert 0 < want_done.sum() < n


def test_gamma_zero_is_dvr(m, neghip_store):
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    tf = PreintegratedTF.bind(TransferFunction.preset("moderately_opaque"), value_range=store.value_range)
    rays = orbit(30, size=32, fov=30, distance=2.0).rays(m)
    render = lambda comp: RayCaster(RenderSettings(), compositor=comp).render(  # noqa: E731
        rays, cut.index, cut.atlas, tf, geometry)
    dvr, zero = render(FrontToBack(0.99)), render(MImDA(0.0, 0.99))
    np.testing.assert_array_equal(zero.image(32, 32), dvr.image(32, 32))
    np.testing.assert_array_equal(np.asarray(zero.samples), np.asarray(dvr.samples))
    assert dvr.image(32, 32)[..., 3].max() > 0.9


def test_importance_shines_through_as_gamma_grows(core):
    c, cam = 12, orbit(0)
    reds = [core.render(cam, compositor=MImDA(g))[c, c] for g in (0.0, 0.3, 0.6, 0.9)]
    assert all(b[0] > a[0] + 0.02 for a, b in zip(reds, reds[1:]))     # the core comes forward
    assert all(b[1] < a[1] for a, b in zip(reds, reds[1:]))            # the shell recedes
    # importance decides: a shell as important as the core hides it as in DVR
    flat = Scene(core.m, core.store, {**CORE_TF, "importance": [[0.0, 1.0]]})
    np.testing.assert_allclose(flat.render(cam, compositor=MImDA(0.9)), flat.render(cam), atol=1e-6)


def test_early_termination_keeps_its_bound(core):
    """Stopping at ΔA ≤ 1 − threshold may change no channel by more than 1 − threshold."""
    cam = orbit(0)
    full = core.render(cam, compositor=MImDA(0.9, early_termination=1.0))
    early = core.render(cam, compositor=MImDA(0.9, early_termination=0.95))
    assert np.abs(full - early).max() <= 0.05 + 1e-5
    assert full[12, 12, 0] > 0.2


def test_parameters_are_validated():
    with pytest.raises(LfsimError, match="gamma"):
        MImDA(1.0)
    with pytest.raises(LfsimError, match="early_termination"):
        MImDA(0.5, early_termination=0.0)
    assert repr(MImDA(0.25)) == "MImDA(gamma=0.25, early_termination=0.99)"
