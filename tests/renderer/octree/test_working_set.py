"""The working set end to end (cache + loader + cut) with synthetic visibility: a valid index with
the right bricks in the right slots, budgets, tiny caches, transfer-function changes, several views."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer._device import to_device
from lfsim.renderer.octree.cut import View
from lfsim.renderer.rays import Footprint, VolumeGeometry
from lfsim.renderer.octree.spatial_index import NONE, pack_keys, unpack_keys
from lfsim.renderer.tf.tf_emptiness import DEFAULT_MARGIN
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.working_set import WorkingSet, WorkingSetSettings, converge
from lfsim.store.bricking import CONSTANT, EMPTY, STORED

from .test_cut import mask_reference, own_bins_reference

SMALL = WorkingSetSettings(cache_bytes=20 * 2 ** 20)   # room for every brick of the test stores (5 B/voxel)
EYE = View(Footprint(0.0, 2 * np.tan(np.radians(15)) / 128), (0.2, 0.1, 1.3))




def kernel_stand_in(ws, m):
    """What the ray caster returns: every non-empty leaf marked, as a Dr.Jit UInt8 array."""
    def render(index):
        a = ws.arrays
        return to_device(m.UInt8, ((a.slot != NONE) & a.is_leaf()).astype(np.uint8))
    return render


def visible_mass_reference(store, mask: int, level: int, at) -> float:
    """Level-0 volume of a brick's own interior voxels (inside the volume) whose decoded value
    falls in a bin of ``mask``: 0 if empty, TF-empty or hollow; from the decoded brick."""
    grid = store.layout.grid(level)
    if not all(c < g for c, g in zip(at, grid)):
        return 0.0
    li = store.index[level]
    if li.flags[at] == EMPTY or int(li.occupancy[at]) & mask == 0 or \
            not any(mask >> b & 1 for b in own_bins_reference(store, level, at)):
        return 0.0
    B, a = store.layout.brick, store.layout.apron
    n = [min(B, s - c * B) for s, c in zip(store.layout.level_shape(level), at)]
    if li.flags[at] == CONSTANT:
        values = np.full(n, li.offset[at])
    else:
        brick = store.decode(level, [at], store.read_bricks(level, [list(at)]))[0]
        values = brick[a:a + n[0], a:a + n[1], a:a + n[2]]
    r0, r1 = store.value_range
    bins = np.clip(np.floor((values.astype(np.float64) - r0) * 64 / (r1 - r0)), 0, 63).astype(int)
    return float(sum(mask >> int(b) & 1 for b in bins.ravel())) * 8.0 ** level


def check_index(ws, store, tf, tf_range=None):
    """Every node's slot, offset and scale against the store; bricks in the atlas are the store's.
    Hollow nodes (own range TF-transparent) and lossy inner nodes (own visible mass < half their
    children's) are drawn as nothing / not blended: slot NONE."""
    a = ws.arrays
    # which bins the TF needs, by dense sampling (test_cut.py's reference), not by tf_mask; the
    # 0.25-bin margin is the renderer's setting (tf_emptiness.DEFAULT_MARGIN), a parameter
    mask = mask_reference(tf, store.value_range, tf_range or store.value_range, DEFAULT_MARGIN)
    level, z, y, x = (v.astype(np.int64) for v in unpack_keys(a.key))
    stored = []
    for n in range(a.size):
        lv = int(level[n])
        grid = store.layout.grid(lv)
        if not (z[n] < grid[0] and y[n] < grid[1] and x[n] < grid[2]):
            assert a.slot[n] == NONE
            continue
        li, at = store.index[lv], (z[n], y[n], x[n])
        if li.flags[at] == EMPTY or int(li.occupancy[at]) & mask == 0:
            assert a.slot[n] == NONE
        elif not any(mask >> b & 1 for b in own_bins_reference(store, lv, at)):
            assert a.slot[n] == NONE, "hollow"
        elif a.child[n] != 0 and visible_mass_reference(store, mask, lv, at) < 0.5 * sum(
                visible_mass_reference(store, mask, lv - 1, (2 * z[n] + (o >> 2), 2 * y[n] + (o >> 1 & 1),
                                                             2 * x[n] + (o & 1))) for o in range(8)):
            assert a.slot[n] == NONE, "lossy, not blended"
        elif li.flags[at] == CONSTANT:
            assert a.slot[n] == 0 and a.offset[n] == li.offset[at] and a.scale[n] == 0
        else:
            assert li.flags[at] == STORED and 0 < a.slot[n] < ws.cache.atlas.capacity
            assert a.offset[n] == li.offset[at] and a.scale[n] == li.scale[at]
            stored.append(n)
    stored = np.array(stored, np.int64)
    for lv in np.unique(level[stored]):
        sel = stored[level[stored] == lv]
        bricks = store.read_bricks(int(lv), np.stack([z[sel], y[sel], x[sel]], axis=1))
        np.testing.assert_array_equal(ws.cache.atlas.bricks(a.slot[sel]), bricks)
    check_tree(a, ws.cut.inner, store.layout.levels, [store.layout.grid(i)
                                                      for i in range(store.layout.levels)])


def check_tree(a, inner, levels: int, grids) -> None:
    """The index's tree fields by brute force from the definitions (spatial_index's docstring),
    not from ``build_index``: the root first; each inner node's ``child`` is the first of its 8
    children, in octant order ``ox + 2 oy + 4 oz``, each pointing back by ``parent``; leaves have
    ``child`` 0 and tile the octree's cube; face neighbour ``f`` is the deepest tree node (same
    level or coarser) holding the same-level cell across the face, NONE if that cell lies outside
    its level's brick grid."""
    keys = [int(k) for k in a.key]
    where = {k: n for n, k in enumerate(keys)}
    assert len(where) == len(keys), "duplicate keys"
    cell = [tuple(int(v) for v in c) for c in zip(*unpack_keys(a.key))]      # (level, z, y, x)
    assert cell[0] == (levels - 1, 0, 0, 0) and a.parent[0] == NONE
    inner = {int(k) for k in inner}
    leaf_volume = 0
    for n, (lv, z, y, x) in enumerate(cell):
        if keys[n] not in inner:
            assert a.child[n] == 0, n
            leaf_volume += 8 ** lv
            continue
        c = int(a.child[n])
        for o in range(8):
            assert cell[c + o] == (lv - 1, 2 * z + (o >> 2 & 1), 2 * y + (o >> 1 & 1), 2 * x + (o & 1))
            assert a.parent[c + o] == n
    assert leaf_volume == 8 ** (levels - 1)
    faces = ((0, 0, -1), (0, 0, 1), (0, -1, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0))   # -x +x -y ...
    for n, (lv, z, y, x) in enumerate(cell):
        for f, (dz, dy, dx) in enumerate(faces):
            cz, cy, cx = z + dz, y + dy, x + dx
            want = NONE
            if all(0 <= c < g for c, g in zip((cz, cy, cx), grids[lv])):
                for up in range(lv, levels):
                    s = up - lv
                    k = int(pack_keys(up, cz >> s, cy >> s, cx >> s))
                    if k in where:
                        want = where[k]
                        break
            assert a.neighbour[n, f] == want, (n, f)


def test_converges_to_a_correct_index(m, neghip_store):
    tf = TransferFunction.preset("mri_head")
    geo = VolumeGeometry.centred(neghip_store.layout.shape)
    settings = WorkingSetSettings(cache_bytes=20 * 2 ** 20, upload_budget=40, loader_batch=8)
    with WorkingSet(neghip_store, geo, m, settings) as ws:
        history = converge(ws, [EYE], tf, kernel_stand_in(ws, m))
        last = history[-1]
        assert not last.changed and last.pending == 0 and len(history) > 3
        assert all(h.uploaded <= 40 for h in history)
        assert sum(h.uploaded for h in history) == last.resident - 1    # the root came first
        per_voxel = ws.cache.atlas.BYTES_PER_VOXEL                  # 5 on LLVM's gradient atlas
        assert last.cache_bytes == last.resident * neghip_store.layout.padded ** 3 * per_voxel
        assert last.working_set_bricks <= last.resident and last.bits_per_node == 384
        assert set(last.timings_ms) == {"visibility", "upload", "cut", "pin", "request", "index"}
        assert last.visible_bricks > 0 and last.nodes == ws.arrays.size > 100
        check_index(ws, neghip_store, tf)
        with pytest.raises(LfsimError, match="visibility has"):
            ws.update([EYE], tf, np.zeros(3, np.uint8))
    assert ws.loader.closed


def test_tiny_cache_gives_a_coarser_valid_cut(m, ironprot_store):
    tf = TransferFunction.preset("moderately_opaque")
    geo = VolumeGeometry.centred(ironprot_store.layout.shape)
    P3 = ironprot_store.layout.padded ** 3
    with WorkingSet(ironprot_store, geo, m, WorkingSetSettings(cache_bytes=14 * P3, atlas="array")) as tiny, \
            WorkingSet(ironprot_store, geo, m, SMALL) as big:
        small_hist = converge(tiny, [EYE], tf, kernel_stand_in(tiny, m))
        big_hist = converge(big, [EYE], tf, kernel_stand_in(big, m))
        assert tiny.cache.capacity == 13
        assert small_hist[-1].working_set_bricks <= 13
        assert small_hist[-1].nodes < big_hist[-1].nodes
        check_index(tiny, ironprot_store, tf)
        check_index(big, ironprot_store, tf)


def test_transfer_function_change_never_leaves_holes(m, neghip_store):
    narrow = TransferFunction(extinction=((0.0, 0.0), (0.4, 0.0), (0.42, 40.0), (1.0, 40.0)),
                              color=((0.0, 1.0, 1.0, 1.0),))
    broad = TransferFunction.preset("transparent")
    geo = VolumeGeometry.centred(neghip_store.layout.shape)
    with WorkingSet(neghip_store, geo, m, SMALL) as ws:
        render = kernel_stand_in(ws, m)
        h1 = converge(ws, [EYE], narrow, render)
        _, stats = ws.update([EYE], broad, render(ws.index))
        assert stats.holes > 0                          # TF-empty leaves now need bricks
        check_index(ws, neghip_store, broad)
        h2 = converge(ws, [EYE], broad, render)
        assert h2[-1].working_set_bricks > h1[-1].working_set_bricks
        check_index(ws, neghip_store, broad)


def test_several_views_share_one_cut(m, neghip_store):
    tf = TransferFunction.preset("mri_head")
    geo = VolumeGeometry.centred(neghip_store.layout.shape)
    left = View(Footprint(0.0, 0.02), (-0.9, 0.0, 0.7))
    right = View(Footprint(0.0, 0.02), (0.9, 0.0, 0.7))
    cuts = {}
    for name, views in {"left": [left], "right": [right], "both": [left, right]}.items():
        with WorkingSet(neghip_store, geo, m, SMALL) as ws:
            converge(ws, views, tf, kernel_stand_in(ws, m))
            cuts[name] = set(ws.cut.inner.tolist())
            check_index(ws, neghip_store, tf)
    assert cuts["left"] | cuts["right"] <= cuts["both"]
    assert cuts["left"] != cuts["right"]


def test_settings_validation():
    with pytest.raises(LfsimError, match="upload_budget"):
        WorkingSetSettings(upload_budget=0)
    with pytest.raises(LfsimError, match="voxels_per_pixel"):
        WorkingSetSettings(voxels_per_pixel=0.0)
