"""The working set while the view and the model move (issues 15, 17): the per-frame update carries
what it derived from the last tree over to the next by node key, and must give exactly what a
rebuild from scratch gives.

The sequence is made deterministic by draining the loader after every frame (the loader thread
otherwise decides which bricks are ready when). Visibility is synthetic but changes with the
frame (some non-empty leaves hidden, hollow leaves reached), so hidden subtrees are coarsened
under cache pressure and bricks are evicted.
"""

from __future__ import annotations

import hashlib
import time

import numpy as np

from lfsim.renderer.octree.atlas import make_atlas
from lfsim.renderer.octree.cache import BrickCache
from lfsim.renderer.octree.cut import View
from lfsim.renderer.octree.loader import BrickLoader
from lfsim.renderer.octree.own_data import OwnHistograms
from lfsim.renderer.octree.spatial_index import NONE, build_index, pack_keys, unpack_keys
from lfsim.renderer.octree.visibility import CONTRIBUTED, REACHED, PullUp, pull_up_reference
from lfsim.renderer.octree.working_set import WorkingSet, WorkingSetSettings
from lfsim.renderer.rays import Footprint, VolumeGeometry
from lfsim.renderer.tf.transfer_function import TransferFunction


def orbit(frame: int) -> View:
    """An eye orbiting the volume at 90°/s (30 fps) while zooming in and out."""
    a = np.radians(3.0 * frame)
    r = 1.3 - 0.5 * np.sin(np.pi * frame / 40)
    return View(Footprint(0.0, 2 * np.tan(np.radians(15)) / 128),
                (float(r * np.sin(a)), 0.1, float(r * np.cos(a))))


def rotated(geometry: VolumeGeometry, frame: int) -> VolumeGeometry:
    """The model turned about y by 2° per frame (the light field's moving model)."""
    a = np.radians(2.0 * frame)
    turn = np.eye(4)
    turn[[0, 0, 2, 2], [0, 2, 0, 2]] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    return VolumeGeometry(geometry.shape_zyx, turn @ geometry.voxel_to_world)


def visibility(ws: WorkingSet, frame: int) -> np.ndarray:
    """Codes a kernel could have written: non-empty leaves drew, except a pseudo-random third that
    changes every 6 frames (occluded); empty leaves of level >= 1 were reached."""
    a = ws.arrays
    leaf = a.is_leaf()
    hashed = (a.key.astype(np.uint64) * np.uint64(2654435761) >> np.uint64(7)) + frame // 6
    hidden = hashed % np.uint64(3) == 0
    codes = np.where(leaf & (a.slot != NONE) & ~hidden, CONTRIBUTED, 0)
    codes = np.where(leaf & (a.slot == NONE) & ((a.key >> 27) > 0), REACHED, codes)
    return codes.astype(np.uint8)


def run_moving(store, m, frames: int, *, move_model: bool, check=None) -> list[str]:
    """Step a working set through a moving sequence; ``check(ws, frame)`` after every update.
    Returns one fingerprint per frame of the cut and index (what :func:`fingerprint` hashes)."""
    tf = TransferFunction.preset("mri_head")
    geometry = VolumeGeometry.centred(store.layout.shape)
    P3 = store.layout.padded ** 3
    settings = WorkingSetSettings(cache_bytes=150 * P3 * 5, upload_budget=24, loader_batch=8)
    prints, codes = [], None
    with WorkingSet(store, geometry, m, settings) as ws:
        for f in range(frames):
            if move_model:
                ws.geometry = rotated(geometry, f)
            ws.update([orbit(f)], tf, codes)
            if check is not None:
                check(ws, f)
            prints.append(fingerprint(ws))
            codes = visibility(ws, f)
            ws.loader.wait(30.0, ready=10 ** 9)     # all that was asked for is ready: determinism
    return prints


def fingerprint(ws: WorkingSet) -> str:
    """sha256 of the cut's inner nodes and of the index, with slots named by the key of the brick
    they hold (independent of which slot a brick landed in)."""
    a = ws.arrays
    slot_key = ws.cache.slot_key
    held = np.where(a.slot == NONE, NONE, slot_key[np.minimum(a.slot, len(slot_key) - 1)])
    h = hashlib.sha256()
    for part in (ws.cut.inner, a.key, a.child, a.parent, a.neighbour, held, a.offset, a.scale):
        h.update(np.ascontiguousarray(part).tobytes())
    return h.hexdigest()[:16]


def check_against_rebuild(ws: WorkingSet, frame: int) -> None:
    """The index of the incremental path equals the slow reference built from the cut's inner
    nodes alone (:func:`.spatial_index.build_index`: per-node Python layout, searched neighbours,
    classification from the store's table), and the cut's carried per-node data equals a fresh
    classification of its keys."""
    cut, a = ws.cut, ws.arrays
    ref = build_index(cut.inner, cut.table.levels, cut.table.grids,
                      cut.brick_of(ws.cache.lookup, cut.mask))
    unblended = (ref.child != 0) & (cut.hollow | cut.lossy(ref.key, cut.mask))
    ref.slot = np.where(unblended, NONE, ref.slot).astype(np.uint32)
    for name in ("key", "child", "parent", "neighbour", "slot", "offset", "scale"):
        np.testing.assert_array_equal(getattr(a, name), getattr(ref, name),
                                      err_msg=f"{name}, frame {frame}")
    needs, empty, hollow = cut.classify(cut.keys, cut.mask)
    np.testing.assert_array_equal(cut.needs, needs)
    np.testing.assert_array_equal(cut.empty, empty)
    np.testing.assert_array_equal(cut.hollow, hollow)
    np.testing.assert_array_equal(cut._lossy_tree(cut.mask), cut.lossy(cut.keys, cut.mask))
    codes = visibility(ws, frame)
    np.testing.assert_array_equal(PullUp(a)(codes, cut.hollow),
                                  pull_up_reference(a, codes, cut.hollow))


def test_moving_view_index_equals_a_rebuild(m, neghip_store):
    frames = []
    run_moving(neghip_store, m, 40, move_model=False,
               check=lambda ws, f: (check_against_rebuild(ws, f), frames.append(ws.arrays.size)))
    assert max(frames) > 100 and len(set(frames)) > 5          # the tree really moved


def test_moving_model_index_equals_a_rebuild(m, neghip_store):
    run_moving(neghip_store, m, 30, move_model=True, check=check_against_rebuild)


def test_moving_sequence_is_reproducible(m, neghip_store):
    """Two runs of the same moving sequence build the same cuts (the drained loader makes the
    sequence deterministic, so a change of the update's result shows as a changed print)."""
    assert run_moving(neghip_store, m, 20, move_model=True) == \
        run_moving(neghip_store, m, 20, move_model=True)


def test_held_loader_reads_nothing_new_until_released(neghip_store):
    """While a frame's update holds the loader, the thread starts no batch (it shares the GIL
    with the frame); what was asked for arrives once it is released."""
    level = neghip_store.layout.levels - 2
    keys = np.array([int(pack_keys(level, z, y, x)) for z in (0, 1) for y in (0, 1)
                     for x in (0, 1)], np.uint32)
    with BrickLoader(neghip_store, batch=2) as loader:
        with loader.held():
            loader.request(keys)
            time.sleep(0.2)
            assert loader.stats.loaded == 0 and loader.counts["pending"] == len(keys)
        assert loader.wait(10.0, ready=len(keys))
        got, bricks = loader.take(len(keys))
        assert sorted(got.tolist()) == sorted(keys.tolist())
        want = neghip_store.read_bricks(level, np.stack(unpack_keys(got)[1:], axis=1))
        np.testing.assert_array_equal(bricks, want)


def test_histograms_added_since_names_what_changed():
    """The incremental histogram store answers as a dict of everything added (the last row of a
    key wins), its visible counts kept up to date between additions, and it names the keys added
    after a version."""
    rng = np.random.default_rng(3)
    h, everything, added = OwnHistograms(), {}, []
    mask = 0b1011 << 20
    probe = np.arange(0, 220, dtype=np.uint32)
    for _ in range(2 * OwnHistograms.LOG):
        keys = rng.integers(0, 200, 30).astype(np.uint32)
        rows = rng.integers(0, 9, (30, 64))
        added.append((h.version, keys))
        h.add(keys, rows)
        everything.update(zip(keys.tolist(), rows))
        want = [everything[k][[20, 21, 23]].sum() if k in everything else np.nan
                for k in probe.tolist()]
        np.testing.assert_array_equal(h.visible(probe, mask), want)     # kept per mask
    order = sorted(everything)
    np.testing.assert_array_equal(h.keys, order)
    np.testing.assert_array_equal(h.rows, [everything[k] for k in order])
    assert h.added_since(h.version).size == 0
    assert h.added_since(added[0][0]) is None                        # too long ago to tell
    since = added[-3][0]
    np.testing.assert_array_equal(h.added_since(since),
                                  np.unique(np.concatenate([k for _, k in added[-3:]])))


def test_cache_bookkeeping_equals_a_rebuild(m):
    """The cache's sorted key index, updated per insert, equals a sort of its slots; its LRU
    victims equal a stable sort of every unpinned slot by last use (ties included)."""
    rng = np.random.default_rng(5)
    cache = BrickCache(make_atlas(60, 4, m, "array"), upload_budget=16)
    bricks = np.zeros((16, 4, 4, 4), np.uint8)
    for frame in range(60):
        keys = rng.integers(0, 400, 16).astype(np.uint32)
        cache.pin(rng.choice(cache.resident_keys(), min(20, cache.resident_count), replace=False)
                  if cache.resident_count else keys[:0])
        cache.touch(rng.integers(0, 400, 30).astype(np.uint32))
        if frame % 7 == 3:                                  # ties in last use
            cache.last_use[1::3] = cache.last_use[1]
        for n in (1, 5, 40):
            victims = np.flatnonzero((cache.slot_key != NONE) & ~cache.pinned)
            want = victims[np.argsort(cache.last_use[victims], kind="stable")][:n]
            np.testing.assert_array_equal(cache._least_recent(n), want)
        cache.resident_keys()                               # the index exists: updated in place
        cache.insert(keys, bricks)
        slots = np.flatnonzero(cache.slot_key != NONE)
        order = np.argsort(cache.slot_key[slots])
        got_keys, got_slots = cache._index()
        np.testing.assert_array_equal(got_keys, cache.slot_key[slots][order])
        np.testing.assert_array_equal(got_slots, slots[order])
        assert (cache.lookup(cache.slot_key[slots]) == slots).all()
