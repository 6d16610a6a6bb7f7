"""Eq. 1 rays (SPEC §2): exact cases h = 0 and h = 1, and the Dr.Jit generator vs the reference."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lfsim.display_model import (
    Display,
    eq1_origin,
    eq1_ray,
    generate_rays,
    reference_rays,
    screen_point_h1,
)
from lfsim.errors import LfsimError


def _small(**changes) -> Display:
    return dataclasses.replace(Display.preset("small"), **changes)


def _numpy(batch) -> dict[str, np.ndarray]:
    return {"origin": batch.origin.numpy().T, "direction": batch.direction.numpy().T,
            "screen_point": batch.screen_point.numpy().T, "view_index": batch.view_index.numpy(),
            "pixel": batch.pixel.numpy().T, "centre": batch.centre.numpy().T}


def test_h0_is_one_perspective_view_from_v(backend_name):
    d = _small(h=0.0, observer_x=0.2)
    v = d.observer
    for rays in (reference_rays(d), _numpy(generate_rays(d))):
        np.testing.assert_allclose(rays["origin"], np.broadcast_to(v, rays["origin"].shape),
                                   atol=1e-6)
        towards = rays["screen_point"] - v
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        np.testing.assert_allclose(rays["direction"], towards, atol=1e-6)
    # every projector gives the same view
    r = reference_rays(d)
    n = d.projector_resolution[0] * d.projector_resolution[1]
    np.testing.assert_array_equal(r["direction"][:n], r["direction"][-n:])


@pytest.mark.parametrize("z", [0.3, 0.05, 0.0, -0.05, -0.4])
def test_h1_points_along_a_ray_are_drawn_at_its_pixel(z, backend_name):
    """Sample Q on each pixel ray in front of, on and behind the screen: the independent
    construction says the pixel's projector draws Q exactly at the pixel's screen point."""
    for d in (Display.preset("small"), dataclasses.replace(Display.preset(),
                                                           projector_resolution=(40, 4))):
        _points_along_rays_are_drawn_at_their_pixel(d, z)


def _points_along_rays_are_drawn_at_their_pixel(d, z):
    for rays, tol in ((reference_rays(d), 1e-9), (_numpy(generate_rays(d)), 2e-5)):
        o, v = rays["origin"], rays["direction"]
        q = o + ((z - o[:, 2]) / v[:, 2])[:, None] * v
        p = screen_point_h1(q, rays["centre"], d.observer)
        np.testing.assert_allclose(p, rays["screen_point"], atol=tol)


def test_h1_drawing_arbitrary_points():
    """Independent screen point of Q -> its (continuous) pixel -> Eq. 1 ray: the ray from O
    through P passes through Q, for points in front of, on and behind the screen (the
    whole-screen layout: every projector draws Q once)."""
    d = Display.preset("unsplit72")
    rng = np.random.default_rng(7)
    q = rng.uniform([-0.3, -0.2, -0.5], [0.3, 0.2, 0.5], size=(200, 3))
    q[:20, 2] = 0.0
    for proj in d.projectors[::7]:
        p = screen_point_h1(q, proj.position, d.observer)
        i, j = proj.screen_to_pixel(p)
        assert np.all((i > -0.5) & (i < 799.5) & (j > -0.5) & (j < 599.5))   # on the screen
        p_pix = proj.pixel_to_screen(i, j)
        o, v = eq1_ray(proj.position, p_pix, d.observer, 1.0)
        np.testing.assert_allclose(o[:, 1:], np.broadcast_to(d.observer[1:], (200, 2)))
        off = (q - o) - np.sum((q - o) * v, axis=1, keepdims=True) * v       # Q's offset from ray
        assert np.abs(off).max() < 1e-12
        # Eq. 1 evaluated at Q itself gives the same origin: h = 1 is consistent along the ray
        np.testing.assert_allclose(eq1_origin(proj.position, q, d.observer, 1.0), o, atol=1e-12)


def test_h1_split_display_draws_points_from_every_virtual_centre():
    """Split layout: seen from the screen, Q is drawn once per virtual centre E' whose lit interval
    holds Q's screen point from E' (built without Eq. 1); that pixel's own centre is E', and its
    Eq. 1 ray passes through Q."""
    d = Display.preset()
    rng = np.random.default_rng(3)
    q = rng.uniform([-0.3, -0.2, -0.4], [0.3, 0.2, 0.4], size=(100, 3))
    w = d.screen_width
    drawn = np.zeros(len(q), int)
    for c in d.virtual_centres()[::5]:
        proj = d.projectors[c.projector]
        p = screen_point_h1(q, c.position, d.observer)
        ok = (p[:, 0] >= c.screen_range[0]) & (p[:, 0] <= c.screen_range[1])
        drawn += ok
        if not ok.any():
            continue
        # the unfolded point: a reflection across x = +-W/2 maps x to +-W - x
        assert c.reflections <= 1
        xu = p[ok, 0] if c.reflections == 0 else np.sign(c.shift) * w - p[ok, 0]
        i, j = proj.screen_to_pixel(np.stack([xu, p[ok, 1]], -1))
        e, p_pix = proj.pixel_centres(i, j)
        np.testing.assert_allclose(e, np.broadcast_to(c.position, e.shape), atol=1e-12)
        np.testing.assert_allclose(p_pix, p[ok], atol=1e-12)
        o, v = eq1_ray(e, p_pix, d.observer, 1.0)
        off = (q[ok] - o) - np.sum((q[ok] - o) * v, axis=1, keepdims=True) * v
        assert np.abs(off).max() < 1e-12
    assert drawn.sum() > 0


def test_split_rays_use_the_per_pixel_centre(backend_name):
    """Dr.Jit rays of the split display against the reference: per-pixel centres and folded
    screen points (a preview resolution keeps the fold), and both halves of a split image."""
    d = Display.preset()
    views = [0, 20, 36, 71]
    ref = reference_rays(d, views, resolution=(40, 6))
    got = _numpy(generate_rays(d, views, resolution=(40, 6)))
    for key in ("origin", "direction", "screen_point", "centre"):
        np.testing.assert_allclose(got[key], ref[key], atol=3e-6, err_msg=key)
    assert np.all(np.abs(ref["screen_point"][:, 0]) <= d.screen_width / 2 + 1e-12)
    mirrored = np.abs(ref["centre"][:, 0]) > d.screen_width / 2
    assert 0 < mirrored.mean() < 1                          # every image is split


def test_h_interpolates_the_origin_linearly():
    e, p, v = np.array([0.7, 0.0, -2.0]), np.array([-0.3, 0.2, 0.0]), np.array([0.1, 0.05, 1.8])
    o0, o1 = eq1_origin(e, p, v, 0.0), eq1_origin(e, p, v, 1.0)
    np.testing.assert_allclose(o0, v)
    # h = 1: seen from above, the origin is on the beam's continuation beyond the screen
    assert o1[0] == pytest.approx(e[0] + (p[0] - e[0]) * (v[2] - e[2]) / (p[2] - e[2]))
    np.testing.assert_allclose(eq1_origin(e, p, v, 0.25), 0.75 * o0 + 0.25 * o1)


@pytest.mark.parametrize("layout, h", [("line", 1.0), ("arc", 0.6)])
def test_drjit_generator_matches_the_reference(layout, h, backend_name):
    d = _small(layout=layout, h=h, observer_x=-0.15)
    views = [1, 5, 6]
    ref = reference_rays(d, views, resolution=(16, 12))
    batch = generate_rays(d, views, resolution=(16, 12))
    assert len(batch) == 3 * 16 * 12 and batch.resolution == (16, 12)
    got = _numpy(batch)
    for key in ("view_index", "pixel"):
        np.testing.assert_array_equal(got[key], ref[key])
    for key in ("origin", "direction", "screen_point", "centre"):
        np.testing.assert_allclose(got[key], ref[key], atol=2e-6, err_msg=key)


def test_lane_order_and_full_batch(backend_name):
    d = Display.preset("small")
    got = _numpy(generate_rays(d))
    nx, ny = d.projector_resolution
    lane = 3 * nx * ny + 5 * nx + 7                                # view 3, row 5, column 7
    assert got["view_index"][lane] == 3 and tuple(got["pixel"][lane]) == (7, 5)
    np.testing.assert_allclose(got["screen_point"][lane],
                               d.projectors[3].pixel_to_screen(7, 5), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(got["direction"], axis=1), 1.0, atol=1e-6)


def test_bad_views_are_rejected(backend_name):
    d = Display.preset("small")
    with pytest.raises(LfsimError, match="views"):
        generate_rays(d, [8])
    with pytest.raises(LfsimError, match="views"):
        reference_rays(d, [])


def test_moving_the_observer_does_not_recompile(backend_name):
    import drjit as dr
    d = Display.preset("small")
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()                                        # clear
        for h, vx in [(1.0, 0.0), (0.5, 0.1), (0.2, -0.3)]:
            dr.eval(generate_rays(dataclasses.replace(d, h=h, observer_x=vx)))
        # the ray kernel itself (debug mode adds small kernels that upload the projector table)
        n = d.projector_count * d.projector_resolution[0] * d.projector_resolution[1]
        hashes = {k["hash"] for k in dr.kernel_history()
                  if k["type"] == dr.KernelType.JIT and k.get("size") == n}
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(hashes) == 1
