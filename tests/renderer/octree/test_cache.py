"""The brick cache: LRU order, pinning, budgets, no duplicate residency, atlas contents."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.octree.atlas import BrickAtlas
from lfsim.renderer.octree.cache import BrickCache
from lfsim.renderer.octree.spatial_index import NONE, pack_keys, unpack_keys
from lfsim.store.bricking import STORED





@pytest.fixture(scope="module")
def stored(neghip_store):
    """Keys and bricks of 40 stored level-0 bricks of neghip."""
    idx = np.argwhere(neghip_store.index[0].flags == STORED)[:40]
    keys = pack_keys(0, idx[:, 0], idx[:, 1], idx[:, 2])
    return keys, neghip_store.read_bricks(0, idx)


def atlas_brick(cache: BrickCache, slot: int) -> np.ndarray:
    return cache.atlas.bricks([slot])[0]


def check_consistent(cache: BrickCache, store) -> None:
    """Every resident key once, in a real slot, holding exactly its brick."""
    keys = cache.slot_key[cache.slot_key != NONE]
    assert len(np.unique(keys)) == len(keys), "a brick is resident twice"
    assert cache.slot_key[0] == NONE
    for slot in np.flatnonzero(cache.slot_key != NONE):
        level, z, y, x = (int(v) for v in unpack_keys(cache.slot_key[slot]))
        np.testing.assert_array_equal(atlas_brick(cache, slot), store.read_bricks(level, [[z, y, x]])[0])


@pytest.mark.parametrize("kind, per_voxel", [("array", 1), ("gradient", 5)])
def test_capacity_from_budget(m, neghip_store, kind, per_voxel):
    """The budget counts device bytes: a gradient atlas stores 5 per voxel (value + differences)."""
    P = neghip_store.layout.padded
    cache = BrickCache.create(P, m, budget_bytes=10 * per_voxel * P ** 3 + 5, atlas=kind)
    assert cache.atlas.capacity == 10 and cache.capacity == 9
    assert cache.atlas.nbytes == 10 * per_voxel * P ** 3
    with pytest.raises(LfsimError, match="cache budget"):
        BrickCache.create(P, m, budget_bytes=per_voxel * P ** 3, atlas=kind)


def test_lru_order_and_pinning(m, neghip_store, stored):
    keys, bricks = stored
    cache = BrickCache(BrickAtlas(4, neghip_store.layout.padded, m))        # 3 bricks
    a, b, c, d, e = keys[:5]
    cache.insert(keys[:3], bricks[:3])
    cache.touch([a])                                  # order now b, c, a
    cache.insert([d], bricks[3:4])
    assert not cache.contains([b])[0] and cache.contains([a, c, d]).all()
    assert cache.stats.evicted == 1
    cache.pin([c])                                    # c is the oldest but pinned
    cache.insert([e], bricks[4:5])
    assert cache.contains([c, d, e]).all() and not cache.contains([a])[0]
    cache.pin([c, d, e])                              # everything pinned: new bricks are dropped
    stored_keys = cache.insert([a], bricks[:1])
    assert len(stored_keys) == 0 and cache.stats.dropped == 1 and cache.contains([c, d, e]).all()
    check_consistent(cache, neghip_store)


def test_no_duplicates_and_budgets(m, neghip_store, stored):
    keys, bricks = stored
    cache = BrickCache(BrickAtlas(9, neghip_store.layout.padded, m), upload_budget=5)
    calls = []
    upload = cache.atlas.upload
    cache.atlas.upload = lambda s, b: (calls.append(len(s)), upload(s, b))
    got = cache.insert(keys[[0, 1, 0, 2, 1, 3, 4, 5, 6]], bricks[[0, 1, 0, 2, 1, 3, 4, 5, 6]])
    np.testing.assert_array_equal(got, keys[:5])      # repeats dropped, then the upload budget
    assert calls == [5] and cache.stats.dropped == 4
    got = cache.insert(keys[:8], bricks[:8])          # 0..4 resident: only 5..7 are new
    np.testing.assert_array_equal(got, keys[5:8])
    assert calls == [5, 3] and cache.resident_count == 8

    rng = np.random.default_rng(1)                    # random traffic with random pins
    for _ in range(30):
        pick = rng.choice(len(keys), 6)
        pins = keys[rng.choice(len(keys), 3)]
        cache.pin(pins)
        pinned_before = set(cache.slot_key[cache.pinned].tolist())
        cache.insert(keys[pick], bricks[pick])
        assert pinned_before <= set(cache.resident_keys().tolist()), "a pinned brick was evicted"
        assert cache.resident_count <= cache.capacity
        assert cache.stats.bytes == cache.resident_count * neghip_store.layout.padded ** 3
    check_consistent(cache, neghip_store)


def test_lookup_of_absent_keys(m, neghip_store, stored):
    keys, bricks = stored
    cache = BrickCache(BrickAtlas(5, neghip_store.layout.padded, m))
    assert (cache.lookup(keys[:3]) == NONE).all()
    cache.insert(keys[:2], bricks[:2])
    slots = cache.lookup(keys[[1, 5, 0]])
    assert slots[1] == NONE and set(slots[[0, 2]].tolist()) == {1, 2}


def test_repeated_lookups_follow_inserts(m, neghip_store, stored):
    """Large lookups are remembered until the next insert: the same answers as a fresh search,
    never stale after an eviction, and callers may modify what they get."""
    keys, bricks = stored
    cache = BrickCache(BrickAtlas(31, neghip_store.layout.padded, m))          # 30 bricks
    many = np.concatenate([keys, keys, keys])[:100]                           # > MEMO_MIN_KEYS
    cache.insert(keys[:30], bricks[:30])
    want = cache.lookup(many).copy()
    for _ in range(2):
        got = cache.lookup(many.copy())
        np.testing.assert_array_equal(got, want)
        got[:] = 0                                                             # the caller's
    cache.pin(keys[:5])
    cache.insert(keys[30:], bricks[30:])                                      # evicts 10
    after = cache.lookup(many)
    assert (after == NONE).sum() == (~np.isin(many, cache.resident_keys())).sum() > 0
    slots = dict(zip(cache.slot_key.tolist(), range(cache.atlas.capacity)))
    np.testing.assert_array_equal(after, [slots.get(int(k), NONE) for k in many])
