"""The spatial index (tree layout, face neighbours against a brute-force search), the brick atlas
(trilinear sampling against NumPy) and whole cuts loaded from a store."""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from lfsim.errors import LfsimError
from lfsim.renderer.octree.atlas import BrickAtlas
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.octree.spatial_index import (FACES, NONE, build_tree, face_neighbours, pack_keys,
                                          unpack_keys)
from lfsim.store.bricking import CONSTANT, EMPTY, STORED

from ..kernel.test_traversal import mixed_cut




def test_keys_round_trip():
    rng = np.random.default_rng(0)
    cols = [rng.integers(0, 16, 50), *(rng.integers(0, 512, 50) for _ in range(3))]
    assert all(np.array_equal(a, b) for a, b in zip(unpack_keys(pack_keys(*cols)), cols))


def test_tree_layout(neghip_store):
    lay = neghip_store.layout
    grids = [lay.grid(lv) for lv in range(lay.levels)]
    keys, child, parent = build_tree(mixed_cut(lay, 3), lay.levels, grids)
    level, z, y, x = (v.astype(int) for v in unpack_keys(keys))
    assert parent[0] == NONE and level[0] == lay.levels - 1
    for n in np.flatnonzero(child):
        for o in range(8):
            c = child[n] + o
            assert parent[c] == n and level[c] == level[n] - 1
            assert (z[c], y[c], x[c]) == (2 * z[n] + (o >> 2), 2 * y[n] + ((o >> 1) & 1),
                                          2 * x[n] + (o & 1))
    with pytest.raises(LfsimError, match="not a tree"):
        build_tree(pack_keys([1], [0], [0], [0]), lay.levels, grids)


def test_face_neighbours_match_a_brute_force_search(neghip_store):
    lay = neghip_store.layout
    grids = [lay.grid(lv) for lv in range(lay.levels)]
    keys, child, _ = build_tree(mixed_cut(lay, 4), lay.levels, grids)
    nb = face_neighbours(keys, grids)
    np.testing.assert_array_equal(face_neighbours(keys, grids, child), nb)   # top down
    level, z, y, x = (v.astype(int) for v in unpack_keys(keys))
    for n in range(0, len(keys), 7):
        for f, (dz, dy, dx) in enumerate(FACES):
            cell = (z[n] + dz, y[n] + dy, x[n] + dx)
            g = grids[level[n]]
            want = NONE
            if all(0 <= c < s for c, s in zip(cell, g)):   # deepest node containing that cell
                up = level - level[n]
                ok = (up >= 0) & (z == cell[0] >> np.maximum(up, 0)) & \
                     (y == cell[1] >> np.maximum(up, 0)) & (x == cell[2] >> np.maximum(up, 0))
                want = np.flatnonzero(ok)[np.argmin(level[ok])]
            assert nb[n, f] == want, (n, f)


@pytest.mark.parametrize("p", [0.0, 0.3, 0.55, 0.8, 1.0])
def test_face_neighbours_top_down_match_the_search(neghip_store, ironprot_store, p):
    for store in (neghip_store, ironprot_store):
        lay = store.layout
        grids = [lay.grid(lv) for lv in range(lay.levels)]
        for seed in range(3):
            keys, child, _ = build_tree(mixed_cut(lay, seed, p), lay.levels, grids)
            nb = face_neighbours(keys, grids, child)
            assert nb.dtype == np.uint32
            np.testing.assert_array_equal(nb, face_neighbours(keys, grids))


def test_atlas_samples_trilinear_like_numpy(m):
    P, rng = 12, np.random.default_rng(1)
    atlas = BrickAtlas(4, P, m)
    bricks = rng.integers(0, 256, (2, P, P, P), dtype=np.uint8)
    atlas.upload(np.array([1, 3]), bricks)
    p = rng.uniform(0.5, P - 0.5, (200, 3))
    for slot, brick in ((1, bricks[0]), (3, bricks[1]), (0, np.zeros_like(bricks[0]))):
        got = np.asarray(atlas.sample(m.UInt32(slot), m.Array3f(*p.T.astype(np.float32))))
        want = map_coordinates(brick.astype(float), (p[:, ::-1] - 0.5).T, order=1, mode="nearest")
        np.testing.assert_allclose(got, want, atol=2e-3)
    with pytest.raises(ValueError, match="reserved"):
        atlas.upload(np.array([0]), bricks[:1])
    with pytest.raises(LfsimError):
        BrickAtlas(1, P, m)


def test_full_cut_uploads_every_node_brick(m, ironprot_store):
    store = ironprot_store
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    a = cut.arrays
    level, z, y, x = (v.astype(int) for v in unpack_keys(a.key))
    inside = np.array([z[n] < store.layout.grid(level[n])[0] and y[n] < store.layout.grid(level[n])[1]
                       and x[n] < store.layout.grid(level[n])[2] for n in range(a.size)])
    assert set(level[a.is_leaf() & inside]) == {1}     # outside the grid: empty leaves, any level
    assert set(level[~a.is_leaf()]) == set(range(2, store.layout.levels))
    data = cut.atlas.bricks(np.arange(cut.atlas.capacity))
    seen = set()
    for n in range(a.size):
        g = store.layout.grid(level[n])
        if not (z[n] < g[0] and y[n] < g[1] and x[n] < g[2]):
            assert a.slot[n] == NONE
            continue
        flag = store.index[level[n]].flags[z[n], y[n], x[n]]
        if flag == EMPTY:
            assert a.slot[n] == NONE
        elif flag == CONSTANT:
            assert a.slot[n] == 0 and a.offset[n] == store.index[level[n]].offset[z[n], y[n], x[n]]
        else:
            assert flag == STORED and a.slot[n] not in seen and a.slot[n] > 0
            seen.add(int(a.slot[n]))
            brick = store.read_bricks(int(level[n]), [(z[n], y[n], x[n])])[0]
            assert np.array_equal(data[a.slot[n]], brick)
    assert len(seen) > 10 and (a.slot == NONE).any()
    dr.eval()
