"""The octree walker: ray clipping, and the leaf sequence against a brute-force walk of the cut."""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings
from lfsim.renderer.rays import Footprint, Rays, VolumeGeometry
from lfsim.renderer.octree.spatial_index import pack_keys, unpack_keys
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.kernel.traversal import OctreeWalker, affine_coefficients, voxel_rays
from lfsim.errors import LfsimError


MIN_LENGTH = 1e-3       # voxels: shorter visits (a ray grazing an edge) are ambiguous, not compared
CHEAP = dict(multilevel=False, ambient=1.0, diffuse=0.0, specular=0.0)   # small kernels, quick builds




def random_rays(m, geometry, n, seed):
    """Rays from a sphere around the volume towards random points inside it (NumPy and Dr.Jit)."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    origin = 1.2 * u / np.linalg.norm(u, axis=1, keepdims=True)
    target = rng.uniform(-0.45, 0.45, size=(n, 3))
    d = target - origin
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rays = Rays(m.Array3f(*origin.T.astype(np.float32)), m.Array3f(*d.T.astype(np.float32)),
                Footprint(0.0, 0.0))
    return rays, origin, d


def mixed_cut(layout, seed, p=0.55):
    """Inner keys of a random cut: each child of an inner node is refined with probability p."""
    rng = np.random.default_rng(seed)
    inner = [int(pack_keys(layout.levels - 1, 0, 0, 0))]
    frontier = list(inner)
    while frontier:
        nxt = []
        for k in frontier:
            level, z, y, x = (int(v) for v in unpack_keys(np.uint32(k)))
            if level == 1:
                continue
            g = layout.grid(level - 1)
            for o in range(8):
                c = (2 * z + (o >> 2), 2 * y + ((o >> 1) & 1), 2 * x + (o & 1))
                if all(a < b for a, b in zip(c, g)) and rng.random() < p:
                    nxt.append(int(pack_keys(level - 1, *c)))
        inner += nxt
        frontier = nxt
    return np.array(inner, np.uint32)


def brute_force_leaves(arrays, brick, geometry, origin, direction):
    """For one world ray: every leaf's box intersected with the clipped ray, sorted by entry."""
    w2v = geometry.world_to_voxel
    o = w2v[:3, :3] @ origin + w2v[:3, 3]
    d = w2v[:3, :3] @ direction
    d /= np.linalg.norm(d)
    with np.errstate(divide="ignore"):
        inv = 1.0 / d
    shape = np.array(geometry.shape_xyz, float)
    t_near = max(np.max(np.minimum(-o * inv, (shape - o) * inv)), 0.0)
    t_far = np.min(np.maximum(-o * inv, (shape - o) * inv))
    level, z, y, x = (v.astype(float) for v in unpack_keys(arrays.key))
    size = brick * 2.0 ** level
    lo = np.stack([x, y, z], 1) * size[:, None]
    hi = lo + size[:, None]
    a, b = (lo - o) * inv, (hi - o) * inv
    t0 = np.maximum(np.max(np.minimum(a, b), 1), t_near)
    t1 = np.minimum(np.min(np.maximum(a, b), 1), t_far)
    keep = (arrays.child == 0) & (t1 - t0 > MIN_LENGTH)
    order = np.argsort(t0[keep])
    return [(int(n), t0[n], t1[n]) for n in np.flatnonzero(keep)[order]]


# ---------------------------------------------------------------------------------------------
def test_voxel_rays_clip_to_the_box_and_t_max(m):
    geometry = VolumeGeometry.centred((20, 40, 30), spacing_xyz=(1.0, 1.0, 2.0))
    rays, origin, d = random_rays(m, geometry, 64, seed=3)
    t_max = np.full(64, 1.25, np.float32)
    ray = voxel_rays(rays, affine_coefficients(m, geometry.world_to_voxel),
                     tuple(m.Float(float(v)) for v in geometry.shape_xyz), m.Float(t_max))
    w2v = geometry.world_to_voxel
    for i in range(64):
        o = w2v[:3, :3] @ origin[i] + w2v[:3, 3]
        dv = w2v[:3, :3] @ d[i]
        inv = 1.0 / (dv / np.linalg.norm(dv))
        shape = np.array(geometry.shape_xyz, float)
        t0 = max(np.max(np.minimum(-o * inv, (shape - o) * inv)), 0.0)
        t1 = min(np.min(np.maximum(-o * inv, (shape - o) * inv)), 1.25 * np.linalg.norm(dv))
        assert np.asarray(ray.t_near)[i] == pytest.approx(t0, abs=1e-3)
        assert np.asarray(ray.t_far)[i] == pytest.approx(t1, abs=1e-3)
        assert np.asarray(ray.metres)[i] == pytest.approx(1 / np.linalg.norm(dv), rel=1e-5)


@pytest.mark.parametrize("mode", ["stackless", "kd_restart"])
@pytest.mark.parametrize("seed", [0, 1])
def test_walk_visits_the_leaves_of_a_brute_force_walk(m, neghip_store, mode, seed):
    store = neghip_store
    cut = load_cut(store, mixed_cut(store.layout, seed), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    rays, origin, d = random_rays(m, geometry, 48, seed=10 + seed)
    tf = PreintegratedTF.bind(TransferFunction.preset("transparent"), value_range=store.value_range)
    out = RayCaster(RenderSettings(traversal=mode, **CHEAP)).render(
        rays, cut.index, cut.atlas, tf, geometry, trace=(48, 128))
    visited = out.trace.numpy()
    assert len(np.unique(unpack_keys(cut.arrays.key)[0][cut.arrays.is_leaf()])) > 1  # mixed levels
    for i in range(48):
        got = [v for v in visited[i] if v[2] - v[1] > MIN_LENGTH]
        want = brute_force_leaves(cut.arrays, store.layout.brick, geometry, origin[i], d[i])
        assert [g[0] for g in got] == [w[0] for w in want], f"ray {i}"
        np.testing.assert_allclose([g[1:] for g in got], [w[1:] for w in want], atol=2e-3)
    assert all(cut.arrays.child[n] == 0 for r in visited for n, _, _ in r)


def test_full_cut_visits_leaves_of_one_level_only(m, neghip_store):
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    rays, origin, d = random_rays(m, geometry, 16, seed=5)
    tf = PreintegratedTF.bind(TransferFunction.preset("transparent"), value_range=store.value_range)
    out = RayCaster(RenderSettings(**CHEAP)).render(rays, cut.index, cut.atlas, tf, geometry,
                                                    trace=(16, 64))
    nodes = [n for r in out.trace.numpy() for n, _, _ in r]
    assert nodes and set(unpack_keys(cut.arrays.key[nodes])[0]) == {1}
    assert np.array_equal(np.asarray(out.leaves), [len(r) for r in out.trace.numpy()])


def test_rays_that_miss_visit_nothing(m, neghip_store):
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    rays = Rays(m.Array3f([2.0, 0.0], [0.0, 3.0], [2.0, 2.0]), m.Array3f([0.0, 0.0], [0.0, 0.0],
                                                                       [-1.0, -1.0]),
                Footprint(0.0, 0.0))
    tf = PreintegratedTF.bind(TransferFunction.preset("transparent"), value_range=store.value_range)
    out = RayCaster(RenderSettings(background=(0.1, 0.2, 0.3), **CHEAP)).render(
        rays, cut.index, cut.atlas, tf, geometry)
    assert np.asarray(out.leaves).tolist() == [0, 0]
    np.testing.assert_allclose(out.image(2, 1)[0], [[0.1, 0.2, 0.3, 0.0]] * 2, atol=1e-7)
    assert np.asarray(out.visibility).sum() == 0


def test_walker_rejects_unknown_mode(m, neghip_store):
    cut = load_cut(neghip_store, full_cut_keys(neghip_store.layout, 2), m)
    with pytest.raises(LfsimError, match="traversal"):
        OctreeWalker(cut.index, "bfs")
    assert "stackless" in repr(OctreeWalker(cut.index))
    dr.eval()
