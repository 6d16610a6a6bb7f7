"""Chains of enhancers: pass-through chains change nothing, order matters where it should, a
three-tool chain is one kernel that a new pose or threshold does not recompile; configuration
from dicts and TOML with unknown types and keys rejected."""

from __future__ import annotations

import dataclasses

import drjit as dr
import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer import enhancers as E
from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.tf.transfer_function import TransferFunction


W = H = 32




@pytest.fixture(scope="module")
def scene(m, neghip_store):
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    tf = PreintegratedTF.bind(TransferFunction.preset("transparent"), value_range=store.value_range)
    cam = PinholeCamera(position=(0.3, 0.4, 1.8), width=W, height=H, fov_y_deg=35)

    def render(chain=(), camera=cam, **settings):
        out = RayCaster(RenderSettings(**settings), enhancers=chain).render(
            camera.rays(m), cut.index, cut.atlas, tf, geometry)
        return out.image(camera.width, camera.height)
    return render


def three_tools(angle=0.0, threshold=0.3):
    a = np.radians(angle)
    return [E.ClipPlane(normal=(np.sin(a), 0.0, np.cos(a)), point=(0.0, 0.0, 0.05),
                        f_low=threshold, thickness=0.05),
            E.Probe(centre=(0.1, 0.1, 0.1), radius=0.2, axis=(-0.15, -0.2, -0.95),
                    gradient_max=2000.0),
            E.ViewLayer(band=(60.0, 90.0, 140.0, 200.0), axis=(0, 0, -1),
                        opacity=((0.0, 0.2), (40.0, 1.0)))]


def test_pass_through_chain_equals_no_chain(scene):
    plain = scene()
    np.testing.assert_array_equal(scene([E.PassThrough()] * 3), plain)
    np.testing.assert_array_equal(scene([E.PassThrough(), E.PassThrough()], diffuse=0.5),
                                  scene(diffuse=0.5))


def test_order_matters_where_it_should(scene):
    clip = E.ClipPlane(normal=(0, 0, 1), point=(0, 0, 0.05), thickness=0.1, cut_gain=1e4)
    layer = E.ViewLayer(band=(60.0, 90.0, 140.0, 200.0), axis=(0, 0, -1),
                        opacity=((0.0, 0.3), (90.0, 0.3)))
    plain_clip = E.ClipPlane(normal=(0, 0, 1), point=(0, 0, 0.05))
    # opacity scalings commute (to float rounding) ...
    np.testing.assert_allclose(scene([plain_clip, layer]), scene([layer, plain_clip]), atol=1e-5)
    # ... the cut layer's saturation min(1, gain·α) does not: after it the layer scales the cut
    # to 0.3, before it the cut saturates anyway
    a, b = scene([clip, layer]), scene([layer, clip])
    assert np.abs(a - b).max() > 0.05


def test_three_tool_chain_is_one_kernel_and_new_parameters_do_not_recompile(scene):
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        def kernels(chain):
            dr.kernel_history_clear()
            scene(chain)
            return [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]

        base = kernels([])
        first = kernels(three_tools(0.0, 0.3))
        moved = kernels(three_tools(25.0, 0.5))           # new pose and threshold
        reordered = kernels(three_tools()[::-1])
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(first) == len(base)                        # fused: no extra kernel per tool
    assert [k["hash"] for k in moved] == [k["hash"] for k in first]
    assert all(k["cache_hit"] for k in moved)
    assert {k["hash"] for k in reordered} != {k["hash"] for k in first}
    assert not np.array_equal(scene(three_tools(0.0)), scene(three_tools(25.0)))


def test_config_builds_chains_and_rejects_unknowns(tmp_path):
    chain = E.chain_from_config([{"type": "clip_plane", "normal": [0, 0, 2], "thickness": 0.01},
                                 {"type": "view_layer", "opacity": [[0, 0], [60, 1]]},
                                 {"type": "pass_through"}])
    assert chain == (E.ClipPlane(normal=(0, 0, 1), thickness=0.01),
                     E.ViewLayer(opacity=((0, 0), (60, 1))), E.PassThrough())
    with pytest.raises(LfsimError, match="unknown enhancer type 'lens'.*clip_plane"):
        E.from_config({"type": "lens"})
    with pytest.raises(LfsimError, match="unknown key.*radus.*radius"):
        E.from_config({"type": "probe", "radus": 0.1})
    with pytest.raises(LfsimError, match="'type' key"):
        E.from_config({"radius": 0.1})
    with pytest.raises(LfsimError, match="radius"):
        E.from_config({"type": "probe", "radius": -1})
    path = tmp_path / "chain.toml"
    path.write_text('[[enhancer]]\ntype = "band_picker"\nband = [10, 20, 30, 40]\n\n'
                    '[[enhancer]]\ntype = "probe"\nradius = 0.1\n')
    assert E.chain_from_toml(path) == (E.BandPicker(band=(10, 20, 30, 40)), E.Probe(radius=0.1))
    path.write_text('[[enhancers]]\ntype = "probe"\n')
    with pytest.raises(LfsimError, match="enhancers"):
        E.chain_from_toml(path)


def test_registry_takes_a_new_enhancer_in_one_line(scene):
    @dataclasses.dataclass(frozen=True)
    class Dim(E.Enhancer):
        """Multiplies opacity by ``factor`` and counts segments per ray (per-ray state)."""
        factor: float = 0.5

        def start(self, k, m, ray):
            return dr.zeros(m.UInt32, dr.width(ray.t_near))

        def step(self, k, record, count, active):
            record.alpha = record.alpha * k.factor
            record.c_alpha = record.c_alpha * k.factor
            return record, dr.select(active, count + 1, count)

        def end(self, k, rgba, count):
            return type(rgba)(rgba.x, rgba.y, rgba.z, type(rgba.w)(count))

    E.register("test_dim", Dim)
    assert "test_dim" in E.registered()
    dim = E.from_config({"type": "test_dim", "factor": 1.0})
    assert repr(dim).endswith("Dim(factor=1.0)")
    img, plain = scene([dim]), scene()
    np.testing.assert_array_equal(img[..., :3], plain[..., :3])
    assert img[..., 3].max() > 10                         # segments counted by the ray_end hook
    with pytest.raises(TypeError):
        E.register("bad", int)
