"""Overlays: glyphs intersected with the volume's rays at analytic distances, shading, layers,
label coverage, compositing, and no recompiles when glyphs move."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfsim.display_model import Display, generate_rays, reference_rays
from lfsim.display_model.overlays import (Box, Label, Mesh, Overlay, Quad, Sphere,
                                          clip_plane_quad, composite_overlay, cursor,
                                          overlay_t_max)
from lfsim.errors import LfsimError




@pytest.fixture(scope="module")
def small():
    return Display.preset("small")


def _trace(overlay, m, o, d):
    """Trace NumPy rays (n, 3); return rgba (n, 4) and t (n,) as NumPy."""
    h = overlay.trace(origin=m.Array3f(np.asarray(o, np.float32).T),
                      direction=m.Array3f(np.asarray(d, np.float32).T))
    return np.stack([np.asarray(c) for c in h.rgba], -1), np.asarray(h.t)


def _towards(o, targets):
    d = np.asarray(targets, float) - np.asarray(o, float)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


# -- exact answers ---------------------------------------------------------------------------
def test_sphere_through_centre_at_analytic_distance(m, small):
    c, r, colour = np.array([0.1, -0.05, 0.12]), 0.07, (0.9, 0.2, 0.1)
    ov = Overlay([Sphere(center=tuple(c), radius=r, colour=colour, alpha=1.0)])
    o = reference_rays(small, [0, 3, 7])["origin"][::997]          # Eq. 1 origins of real pixels
    rgba, t = _trace(ov, m, o, _towards(o, c))
    np.testing.assert_allclose(t, np.linalg.norm(c - o, axis=1) - r, rtol=2e-6)
    np.testing.assert_allclose(rgba, np.tile([*colour, 1.0], (len(o), 1)), atol=2e-6)  # n = -d
    rgba, t = _trace(ov, m, o, -_towards(o, c))                    # away from the sphere
    assert (rgba == 0).all() and np.isinf(t).all()


def test_generate_rays_hit_the_sphere_like_a_numpy_reference(m, small):
    c, r = np.array([0.05, 0.02, 0.1]), 0.15
    ov = Overlay([Sphere(center=tuple(c), radius=r)])
    rays = generate_rays(small, module=m)
    hits = ov.trace(rays)
    ref = reference_rays(small)
    o, d = ref["origin"], ref["direction"]
    b = np.einsum("ij,ij->i", c - o, d)
    disc = b * b - (np.sum((c - o) ** 2, axis=1) - r * r)
    t_ref = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    t = np.asarray(hits.t)
    clear = np.abs(disc) > 1e-5                                    # away from the silhouette
    assert clear.mean() > 0.99 and np.isfinite(t_ref).sum() > 1000
    np.testing.assert_array_equal(np.isfinite(t[clear]), np.isfinite(t_ref[clear]))
    hit = clear & np.isfinite(t_ref)
    np.testing.assert_allclose(t[hit], t_ref[hit], atol=2e-6)
    img = hits.to_images(small.projector_count, rays.resolution)
    assert img.shape == (8, 48, 64, 4)
    np.testing.assert_array_equal(img[..., 3].ravel() > 0, np.isfinite(t))
    np.testing.assert_array_equal(np.asarray(overlay_t_max(ov, rays)), t)


def test_flat_colour_times_headlight(m):
    """A big triangle in z = -0.2 seen by oblique rays: t and shade are closed-form."""
    tri = Mesh(vertices=[(-10, -10, -0.2), (10, -10, -0.2), (0, 10, -0.2)], faces=[(0, 1, 2)],
               colour=(0.5, 1.0, 0.25))
    ov = Overlay([tri], ambient=0.2)
    o = np.array([[0.0, 0.1, 1.5]] * 4)
    d = _towards(o, [(0.3, 0, 0), (-0.4, 0.2, 0), (0, 0, 0), (0.8, -0.3, 0)])
    rgba, t = _trace(ov, m, o, d)
    np.testing.assert_allclose(t, (1.5 + 0.2) / -d[:, 2], rtol=2e-6)
    shade = 0.2 + 0.8 * np.abs(d[:, 2])
    np.testing.assert_allclose(rgba[:, :3], np.outer(shade, [0.5, 1.0, 0.25]), atol=2e-6)
    np.testing.assert_array_equal(rgba[:, 3], 1.0)


def test_mesh_from_trimesh_like_object_matches_box(m):
    class Tri:  # a unit cube as trimesh would give it: 8 vertices, 12 triangles
        vertices = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
        faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                          [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    o = np.array([[x, y, 3.0] for x in (0.2, 0.5, 0.8, 1.3) for y in (0.3, 0.9)])
    d = _towards(o, o * [1, 1, 0] + [0.05, -0.02, 0.5])
    a, ta = _trace(Overlay([Mesh.from_mesh(Tri, colour=(0, 1, 0))]), m, o, d)
    box = Box(center=(0.5, 0.5, 0.5), size=(1, 1, 1), colour=(0, 1, 0))
    b, tb = _trace(Overlay([box]), m, o, d)
    np.testing.assert_allclose(ta, tb, rtol=1e-6)
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert np.isfinite(ta[:6]).all() and np.isinf(ta[6:]).all()


def test_cursor_arms(m):
    p, size = np.array([0.2, 0.1, 0.05]), 0.1
    ov = Overlay(list(cursor(p, size=size)))
    o = np.array([p + [0, 0, 1.0], p + [size / 4, 0, 1.0], p + [0, size / 3, 1.0],
                  p + [size / 4, size / 4, 1.0]])
    rgba, t = _trace(ov, m, o, [(0, 0, -1)] * 4)
    thick = size / 15
    np.testing.assert_allclose(t[0], 1.0 - size / 2, rtol=1e-6)     # the z arm's end
    np.testing.assert_allclose(t[1:3], 1.0 - thick / 2, rtol=1e-6)  # the x and y arms
    assert np.isinf(t[3]) and (rgba[3] == 0).all()


def test_clip_plane_quad_and_depth_alpha(m):
    n, p = np.array([1.0, 0.0, 1.0]) / math.sqrt(2), -0.05
    quad = clip_plane_quad(n, p, half_size=(0.2, 0.1), alpha=0.3)
    np.testing.assert_allclose(np.asarray(quad.center) @ n + p, 0, atol=1e-12)
    o = np.array([[0.0, 0.0, 1.0], [0.05, 0.05, 1.0], [0.0, 0.5, 1.0]])  # last: above the quad
    d = _towards(o, [(0.02, 0.01, 0), (0.0, 0.0, 0), (0.0, 0.5, 0)])
    t_plane = -(o @ n + p) / (d @ n)
    rgba, t = _trace(Overlay([quad]), m, o, d)
    np.testing.assert_allclose(rgba[:2, 3], 0.3, rtol=1e-6)
    assert np.isinf(t).all()                                        # 0.3 < depth_alpha = 0.5
    rgba, t = _trace(Overlay([quad], depth_alpha=0.2), m, o, d)
    np.testing.assert_allclose(t[:2], t_plane[:2], rtol=2e-6)
    assert np.isinf(t[2]) and rgba[2, 3] == 0


def test_label_alpha_is_its_coverage(m):
    label = Label(text="Probe 7", position=(0.1, 0.2, 0.05), height=0.04, alpha=0.8,
                  colour=(1, 1, 1))
    mask = label.mask()
    h, w = mask.shape
    assert mask.max() == 1.0 and mask.min() == 0.0 and w > 2 * h
    q = label.quad()
    jj, ii = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    x = q.center[0] - q.u[0] + (ii.ravel() + 0.5) / w * 2 * q.u[0]   # texel centres, rows top first
    y = q.center[1] + q.v[1] - (jj.ravel() + 0.5) / h * 2 * q.v[1]
    o = np.stack([x, y, np.full_like(x, 1.0)], -1)
    rgba, t = _trace(Overlay([label], ambient=1.0, depth_alpha=0.4), m, o, [(0, 0, -1)] * len(o))
    np.testing.assert_allclose(rgba[:, 3], 0.8 * mask.ravel(), atol=1e-4)  # float32 uv
    np.testing.assert_allclose(rgba[:, 0], 0.8 * mask.ravel(), atol=1e-4)
    np.testing.assert_array_equal(np.isfinite(t), 0.8 * mask.ravel() >= 0.4)


def test_layers_see_through_translucent_and_empty_texels(m):
    sphere = Sphere(center=(0, 0, -0.1), radius=0.05, colour=(1, 0, 0))
    glass = Quad(center=(0, 0, 0.1), u=(0.2, 0, 0), v=(0, 0.2, 0), colour=(0, 0, 1), alpha=0.3)
    o, d = [(0, 0, 1.0)], [(0, 0, -1.0)]
    rgba, t = _trace(Overlay([sphere, glass]), m, o, d)
    np.testing.assert_allclose(rgba[0], [0.7, 0, 0.3, 0.3 + 0.7], atol=1e-6)  # glass over sphere
    np.testing.assert_allclose(t, 1.0 + 0.1 - 0.05, rtol=1e-6)      # depth: the opaque sphere
    rgba1, _ = _trace(Overlay([sphere, glass], layers=1), m, o, d)
    np.testing.assert_allclose(rgba1[0], [0, 0, 0.3, 0.3], atol=1e-6)
    # the ray through the sphere's centre crosses an empty texel near the label's top left
    label = Label(text="x", position=(0.12, -0.2, 0.1), height=0.5, colour=(0, 1, 0))
    q, mask = label.quad(), label.mask()
    col = (0 - (q.center[0] - q.u[0])) / (2 * q.u[0]) * mask.shape[1]
    row = (q.center[1] + q.v[1] - 0) / (2 * q.v[1]) * mask.shape[0]
    assert 0 < col < mask.shape[1] and 0 < row < mask.shape[0]
    assert mask[int(row) - 1:int(row) + 2, int(col) - 1:int(col) + 2].max() == 0
    rgba, _ = _trace(Overlay([sphere, label]), m, o, d)
    np.testing.assert_allclose(rgba[0], [1, 0, 0, 1], atol=1e-6)    # the sphere, not the label
    rgba1, t1 = _trace(Overlay([sphere, label], layers=1), m, o, d)
    assert (rgba1 == 0).all() and np.isinf(t1).all()                # stopped at the empty texel


def test_empty_overlay(m):
    rgba, t = _trace(Overlay([]), m, [(0, 0, 1)], [(0, 0, -1)])
    assert (rgba == 0).all() and np.isinf(t).all()


def test_moving_and_recolouring_glyphs_reuses_the_kernel(m, small):
    import drjit as dr
    rays = generate_rays(small, [2], module=m)

    def compiled(ov):
        dr.kernel_history()                                          # clears the history
        h = ov.trace(rays)
        dr.eval(h.rgba, h.t)
        return [k for k in dr.kernel_history([dr.KernelType.JIT]) if not k["cache_hit"]]

    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        compiled(Overlay([Sphere(center=(0, 0, 0.1), radius=0.1), Label(text="a")]))
        assert compiled(Overlay([Sphere(center=(0.2, 0.1, 0), radius=0.05, colour=(0, 1, 0)),
                                 Label(text="other", position=(0.1, 0, 0))])) == []


# -- compositing -----------------------------------------------------------------------------
def test_composite_is_the_over_operator(m):
    rng = np.random.default_rng(3)
    vol, ov = rng.random((2, 5, 7, 4))
    vol[..., :3] *= vol[..., 3:]                                     # premultiplied
    ov[..., :3] *= ov[..., 3:]
    np.testing.assert_allclose(composite_overlay(vol, ov), ov + (1 - ov[..., 3:]) * vol)
    np.testing.assert_allclose(composite_overlay(vol, ov, depth_test=True),
                               vol + (1 - vol[..., 3:]) * ov)
    opaque = ov.copy()
    opaque[..., 3] = 1
    np.testing.assert_array_equal(composite_overlay(vol, opaque), opaque)
    a, b = (m.Array4f(x.reshape(-1, 4).T.astype(np.float32)) for x in (vol, ov))
    got = composite_overlay(a, b)
    np.testing.assert_allclose(np.stack([np.asarray(c) for c in got], -1),
                               (ov + (1 - ov[..., 3:]) * vol).reshape(-1, 4), rtol=1e-6)
    with pytest.raises(LfsimError, match="same shape"):
        composite_overlay(vol, ov[:, :3])


# -- validation ------------------------------------------------------------------------------
@pytest.mark.parametrize("make, match", [
    (lambda: Sphere(radius=0), r"radius=0 must be a finite number > 0"),
    (lambda: Sphere(center=(0, 0)), "center must be 3 finite numbers"),
    (lambda: Box(colour=(2, 0, 0)), r"colour must be RGB in \[0, 1\]"),
    (lambda: Box(size=(1, 0, 1)), "size must be three lengths"),
    (lambda: Quad(u=(1, 0, 0), v=(1, 1, 0)), "perpendicular"),
    (lambda: Mesh(vertices=np.zeros((3, 3)), faces=[(0, 1, 3)]), "indices into the 3"),
    (lambda: Label(text=" "), "non-empty string"),
    (lambda: Label(text="a", alpha=0), r"alpha=0 must be a finite number in \(0, 1\]"),
    (lambda: Overlay([Sphere()], layers=0), "layers must be an integer"),
    (lambda: Overlay(["sphere"]), "glyphs must be"),
    (lambda: clip_plane_quad((0, 0, 0), 0.0), "normal must be"),
])
def test_bad_input(make, match):
    with pytest.raises(LfsimError, match=match):
        make()


def test_repr_prints_configuration():
    text = repr(Overlay([Sphere(radius=0.1), *cursor((0, 0, 0))], ambient=0.5))
    assert "ambient=0.5" in text and "radius=0.1" in text and text.count("Box(") == 3
