"""What a brick's own voxels show: range masks and histograms against brute force on a real store
(:mod:`lfsim.renderer.octree.own_data`)."""

from __future__ import annotations

import numpy as np

from lfsim.renderer.octree.keys import pack_keys
from lfsim.renderer.octree.own_data import (OwnHistograms, brick_histograms, mask_bits, range_bins,
                                            voxels_inside)
from lfsim.store.bricking import STORED


def bin_of(v: float, r0: float, r1: float) -> int:
    """FORMAT.md "Occupancy": clip(floor((v − r0) · 64 / (r1 − r0)), 0, 63)."""
    return min(63, max(0, int(np.floor((v - r0) * 64 / (r1 - r0)))))


def test_range_bins_against_a_loop():
    rng = np.random.default_rng(0)
    lo = rng.uniform(-20, 120, 300)
    hi = lo + rng.uniform(0, 80, 300)
    got = range_bins(lo, hi, (0.0, 100.0))
    for a, b, g in zip(lo, hi, got):
        want = sum(1 << k for k in range(bin_of(a, 0, 100), bin_of(b, 0, 100) + 1))
        assert int(g) == want, (a, b)
    assert int(range_bins(100.0, 100.0, (0.0, 100.0))) == 1 << 63          # the top value: bin 63
    assert mask_bits(5).tolist()[:4] == [True, False, True, False] and mask_bits(1 << 63)[63]


def test_brick_histograms_count_decoded_interior_voxels(neghip_store):
    """Every stored brick of every level: the histogram is the bins of its decoded interior voxels
    that lie inside the level (66³ is not a multiple of the brick: border bricks are partial)."""
    store = neghip_store
    lay, (r0, r1) = store.layout, store.value_range
    B, a = lay.brick, lay.apron
    seen_partial = False
    for level in range(lay.levels):
        li = store.index[level]
        idx = np.argwhere(li.flags == STORED)
        bricks = store.read_bricks(level, idx)
        keys = pack_keys(level, *idx.T)
        got = brick_histograms(lay, store.value_range, keys, bricks, li.offset[tuple(idx.T)],
                               li.scale[tuple(idx.T)])
        values = store.decode(level, idx, bricks)
        shape = lay.level_shape(level)
        for i, (z, y, x) in enumerate(idx):
            n = [min(B, s - c * B) for s, c in zip(shape, (z, y, x))]
            seen_partial |= n != [B, B, B]
            inner = values[i, a:a + n[0], a:a + n[1], a:a + n[2]]
            bins = np.clip(np.floor((inner.astype(np.float64) - r0) * 64 / (r1 - r0)), 0, 63)
            want = np.bincount(bins.astype(int).ravel(), minlength=64)
            np.testing.assert_array_equal(got[i], want, err_msg=f"level {level} brick {z, y, x}")
            assert voxels_inside(lay, keys[i:i + 1])[0] == int(np.prod(n)) == got[i].sum()
    assert seen_partial


def test_own_histograms_lookup_replace_and_unknown():
    h = OwnHistograms()
    keys = np.array([7, 3, 11], np.uint32)
    rows = np.zeros((3, 64), np.int64)
    rows[0, 2], rows[1, 5], rows[2, [2, 5]] = 4, 6, (1, 9)
    assert np.isnan(h.visible(keys, 1 << 2)).all()
    h.add(keys, rows)
    v0 = h.version
    np.testing.assert_array_equal(h.visible(np.array([3, 7, 11, 99], np.uint32), 1 << 2),
                                  [0, 4, 1, np.nan])
    np.testing.assert_array_equal(h.visible(keys, (1 << 2) | (1 << 5)), [4, 6, 10])
    again = np.zeros((1, 64), np.int64)
    again[0, 5] = 1
    h.add(np.array([7], np.uint32), again)                # re-read: the new histogram replaces
    assert h.version > v0 and len(h) == 3
    np.testing.assert_array_equal(h.visible(keys, (1 << 2) | (1 << 5)), [1, 6, 10])
