"""The working set end to end (cache + loader + cut) with synthetic visibility: a valid index with
the right bricks in the right slots, budgets, tiny caches, transfer-function changes, several views."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer._device import to_device
from lfsim.renderer.cut import View
from lfsim.renderer.rays import Footprint, VolumeGeometry
from lfsim.renderer.spatial_index import NONE, build_index, unpack_keys
from lfsim.renderer.tf_emptiness import tf_mask
from lfsim.renderer.transfer_function import TransferFunction
from lfsim.renderer.working_set import WorkingSet, WorkingSetSettings, converge
from lfsim.store.bricking import CONSTANT, EMPTY, STORED

from ._stores import ironprot_store, neghip_store  # noqa: F401  (fixtures)

SMALL = WorkingSetSettings(cache_bytes=4 * 2 ** 20)    # room for every brick of the test stores
EYE = View(Footprint(0.0, 2 * np.tan(np.radians(15)) / 128), (0.2, 0.1, 1.3))




def kernel_stand_in(ws, m):
    """What the ray caster returns: every non-empty leaf marked, as a Dr.Jit UInt8 array."""
    def render(index):
        a = ws.arrays
        return to_device(m.UInt8, ((a.slot != NONE) & a.is_leaf()).astype(np.uint8))
    return render


def check_index(ws, store, tf, tf_range=None):
    """Every node's slot, offset and scale against the store; bricks in the atlas are the store's."""
    a, P = ws.arrays, store.layout.padded
    mask = tf_mask(tf, store.value_range, tf_range)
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
    ref = build_index(ws.cut.inner, store.layout.levels, [store.layout.grid(i) for i in
                                                          range(store.layout.levels)],
                      ws.cut.brick_of(ws.cache.lookup, mask))
    for name in ("child", "parent", "neighbour", "key", "slot", "offset", "scale"):
        np.testing.assert_array_equal(getattr(a, name), getattr(ref, name), err_msg=name)


def test_converges_to_a_correct_index(m, neghip_store):
    tf = TransferFunction.preset("mri_head")
    geo = VolumeGeometry.centred(neghip_store.layout.shape)
    settings = WorkingSetSettings(cache_bytes=4 * 2 ** 20, upload_budget=40, loader_batch=8)
    with WorkingSet(neghip_store, geo, m, settings) as ws:
        history = converge(ws, [EYE], tf, kernel_stand_in(ws, m))
        last = history[-1]
        assert not last.changed and last.pending == 0 and len(history) > 3
        assert all(h.uploaded <= 40 for h in history)
        assert sum(h.uploaded for h in history) == last.resident - 1    # the root came first
        assert last.cache_bytes == last.resident * neghip_store.layout.padded ** 3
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
    with WorkingSet(ironprot_store, geo, m, WorkingSetSettings(cache_bytes=14 * P3)) as tiny, \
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
