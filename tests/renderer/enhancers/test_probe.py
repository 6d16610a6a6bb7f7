"""Context-preserving probe: the SPEC §4 formula against NumPy, and on a ball — its contextual
edges appear only when looking along the probe's axis."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.enhancers import Probe

from ._scene import Scene, apply, numpy_of, orbit, radius_field, random_record, smoothstep, store_of




@pytest.fixture(scope="module")
def ball(m, tmp_path_factory):
    """s = 1 − r / 0.4 inside a ball of 0.4 m (radial gradient 2.5 per metre), 0 outside."""
    store = store_of(np.clip(1 - radius_field() / 0.4, 0, 1), tmp_path_factory.mktemp("probe"))
    return Scene(m, store, {"extinction": [[0.0, 0.0], [0.05, 6.0], [1.0, 6.0]],
                            "color": [[0.0, 1.0, 1.0, 1.0]], "importance": [[0.0, 1.0]]})


def reference(rec, tool: Probe):
    v, g = rec["direction"], rec["gradient"]
    rel = rec["position"] - np.array(tool.centre)
    inside = (rel ** 2).sum(1) < tool.radius ** 2
    d = (rel * v).sum(1)
    w_d = np.maximum(0, 1 - (d / tool.radius) ** 2)
    w_a = smoothstep(v @ np.array(tool.axis), tool.axis_low, tool.axis_high)
    gn = np.linalg.norm(g, axis=1)
    h = (w_a * smoothstep(rec["importance"] * gn / tool.gradient_max, tool.g_low, tool.g_high)
         * (1 - np.abs((g * v).sum(1)) / gn) ** 4)
    op = np.where(d < 0, w_d * h, h + (1 - w_d) * (1 - h))
    it = np.where(d < 0, 1 - h, (1 - h) + (1 - w_d) * h)
    op, it = np.where(inside, op, 1), np.where(inside, it, 1)
    return dict(alpha=rec["alpha"] * op, c_alpha=rec["c_alpha"] * (op * it)[:, None])


def test_step_follows_the_formula(m):
    rec, ref_in = random_record(m, n=2048, seed=5)
    # a cone of view directions round the axis so that w_a takes every value
    ref_in["direction"][:, 2] = -np.abs(ref_in["direction"][:, 2]) - 3
    ref_in["direction"] /= np.linalg.norm(ref_in["direction"], axis=1, keepdims=True)
    rec.direction = m.Array3f(*ref_in["direction"].astype(np.float32).T)
    tool = Probe(centre=(0.1, 0, 0), radius=0.45, axis=(0, 0, -1), axis_low=0.95, axis_high=0.99,
                 gradient_max=10.0, g_low=0.05, g_high=0.2)
    got, want = numpy_of(apply(m, tool, rec)), reference(ref_in, tool)
    for key, value in want.items():
        np.testing.assert_allclose(got[key], value, rtol=1e-4, atol=1e-5, err_msg=key)
    a = want["alpha"] / ref_in["alpha"]
    assert ((a > 0.05) & (a < 0.95)).sum() > 20       # partial edges were exercised


def test_contextual_edges_appear_only_looking_along_the_axis(ball):
    tool = Probe(radius=0.45, axis=(0, 0, -1), gradient_max=2.5, g_low=0.0, g_high=0.5)
    no_edges = Probe(radius=0.45, axis=(0, 0, -1), gradient_max=2.5, g_low=5.0, g_high=6.0)
    plain = ball.render(orbit(0))
    along, cut_along = (ball.render(orbit(0), enhancers=[p]) for p in (tool, no_edges))
    across, cut_across = (ball.render(orbit(60), enhancers=[p]) for p in (tool, no_edges))
    assert (cut_along[..., 3] < plain[..., 3] - 0.05).sum() > 50      # the probe opens the ball
    np.testing.assert_array_equal(across, cut_across)                  # no edges off the axis
    extra = along[..., 3] - cut_along[..., 3]
    assert extra.max() > 0.1
    # the edges are silhouettes (∇s ⊥ v): none on the central ray, most towards the rim
    r = np.hypot(*np.meshgrid(np.arange(24) - 11.5, np.arange(24) - 11.5))
    assert extra[r < 1].max() < 0.2 * extra.max()
    assert extra[(r > 3) & (r < 9)].mean() > 2 * extra[r < 2].mean()
    # silhouette darkening: the edges are dark (intensity × (1 − h))
    lit = along[..., :3].mean(-1) / np.maximum(along[..., 3], 1e-6)
    assert lit[(extra > 0.1)].mean() < 0.9


def test_parameters_are_validated():
    with pytest.raises(LfsimError, match="radius"):
        Probe(radius=0)
    with pytest.raises(LfsimError, match="gradient_max"):
        Probe(gradient_max=-1)
    with pytest.raises(LfsimError, match="axis"):
        Probe(axis=(0, 0, 0))
