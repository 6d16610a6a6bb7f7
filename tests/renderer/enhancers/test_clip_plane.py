"""Clip plane with view-dependent context: the SPEC §4 formula against NumPy, and on a constant
cube — facing the viewer it removes what is in front, turned parallel the context returns."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.enhancers import ClipPlane

from ._scene import N, Scene, apply, numpy_of, orbit, random_record, smoothstep, store_of

TAU = 2.0                     # per metre: the cube is 1 m across




@pytest.fixture(scope="module")
def cube(m, tmp_path_factory):
    store = store_of(np.full((N, N, N), 0.5), tmp_path_factory.mktemp("clip"))
    return Scene(m, store, {"extinction": [[0.0, TAU]], "color": [[0.0, 1.0, 1.0, 1.0]]})


def reference(rec, tool: ClipPlane):
    n, p = np.array(tool.normal), np.array(tool.point)
    d = (rec["position"] - p) @ n
    m_ = smoothstep(1 - np.maximum(0, -(rec["direction"] @ n)), tool.f_low, tool.f_high)
    a = rec["alpha"] * np.where(d > 0, m_, 1)
    ca = rec["c_alpha"] * np.where(d > 0, m_, 1)[:, None]
    w = np.where((d <= 0) & (d > -tool.thickness), 1 + d / max(tool.thickness, 1e-30), 0)
    a_new = a + w * (np.minimum(a * tool.cut_gain, 1) - a)
    ca = ca * np.where(a > 0, a_new / np.where(a > 0, a, 1), 0)[:, None]
    return dict(alpha=a_new, c_alpha=ca, ambient=rec["ambient"] + w * (1 - rec["ambient"]),
                diffuse=rec["diffuse"] * (1 - w), specular=rec["specular"] * (1 - w))


@pytest.mark.parametrize("thickness", [0.0, 0.2])
def test_step_follows_the_formula(m, thickness):
    tool = ClipPlane(normal=(0.3, -0.5, 0.8), point=(0.05, 0.0, -0.1), f_low=0.2, f_high=0.7,
                     thickness=thickness, cut_gain=5.0)
    rec, ref_in = random_record(m, seed=3)
    got, want = numpy_of(apply(m, tool, rec)), reference(ref_in, tool)
    for key, value in want.items():
        np.testing.assert_allclose(got[key], value, rtol=2e-5, atol=2e-6, err_msg=key)
    d = (ref_in["position"] - tool.point) @ np.array(tool.normal)
    assert (d > 0).sum() > 50 and ((d < 0) & (d > -thickness)).sum() > (20 if thickness else -1)


def test_facing_removes_the_front_and_parallel_brings_the_context_back(cube):
    tool = ClipPlane(normal=(0.0, 0.0, 1.0), point=(0.0, 0.0, 0.0))
    c = 12                                   # the image centre (24 × 24)
    plain_front = cube.render(orbit(0))
    clipped_front = cube.render(orbit(0), enhancers=[tool])
    # the central ray crosses 1 m of material, half of it in front of the plane
    assert plain_front[c, c, 3] == pytest.approx(1 - np.exp(-TAU), abs=0.01)
    assert clipped_front[c, c, 3] == pytest.approx(1 - np.exp(-TAU / 2), abs=0.03)
    # turned parallel (view ⊥ normal) the clip plane has no effect at all
    side = orbit(90)
    np.testing.assert_allclose(cube.render(side, enhancers=[tool]), cube.render(side), atol=1e-6)
    # in between, the removed half comes back gradually
    alphas = [cube.render(orbit(a), enhancers=[tool])[c, c, 3] for a in (0, 50, 65, 80)]
    assert all(b >= a - 1e-6 for a, b in zip(alphas, alphas[1:])) and alphas[-1] > alphas[0] + 0.1
    # seen from behind (the normal points away from the viewer) nothing is removed
    np.testing.assert_allclose(cube.render(orbit(180), enhancers=[tool]), cube.render(orbit(180)),
                               atol=1e-6)


def test_cut_layer_is_emphasised(cube):
    plain = cube.render(orbit(0), enhancers=[ClipPlane()])
    cut = cube.render(orbit(0), enhancers=[ClipPlane(thickness=0.1, cut_gain=50.0)])
    c = 12                                   # the image centre (24 × 24)
    assert cut[c, c, 3] > plain[c, c, 3] + 0.2


def test_parameters_are_validated():
    with pytest.raises(LfsimError, match="normal"):
        ClipPlane(normal=(0, 0, 0))
    with pytest.raises(LfsimError, match="f_low"):
        ClipPlane(f_low=0.9, f_high=0.5)
    with pytest.raises(LfsimError, match="thickness"):
        ClipPlane(thickness=-1)
    assert ClipPlane(normal=(0, 0, 2)).normal == (0.0, 0.0, 1.0)
    assert "thickness=0.0" in repr(ClipPlane())
