"""The asynchronous brick loader: exact bricks, coalescing, priorities, cancellation, shutdown."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.octree.loader import BrickLoader
from lfsim.renderer.octree.spatial_index import pack_keys, unpack_keys



class GatedStore:
    """A store whose reads wait for ``gate`` and are logged (to control the thread's timing)."""

    def __init__(self, store, fail: bool = False):
        self.store, self.layout, self.path = store, store.layout, store.path
        self.gate, self.reads, self.fail = threading.Event(), [], fail
        self.started = threading.Event()

    def read_bricks(self, level, indices, failed=None):
        self.started.set()
        self.gate.wait(10)
        if self.fail:
            raise LfsimError("corrupt chunk (test)")
        idx = np.asarray(indices).reshape(-1, 3)
        self.reads.append([int(pack_keys(level, *i)) for i in idx])
        return self.store.read_bricks(level, idx, failed=failed)


def some_keys(store, n_per_level=6):
    keys = []
    for level in range(store.layout.levels):
        grid = store.layout.grid(level)
        idx = np.argwhere(np.ones(grid, bool))[:n_per_level]
        keys.append(pack_keys(level, idx[:, 0], idx[:, 1], idx[:, 2]))
    return np.concatenate(keys)


def take_all(loader, n, timeout=10.0):
    keys, bricks = [], []
    deadline = time.monotonic() + timeout
    while sum(map(len, keys)) < n and time.monotonic() < deadline:
        loader.wait(1.0)
        k, b = loader.take(1000)
        keys.append(k)
        bricks.append(b)
    return np.concatenate(keys), np.concatenate(bricks)


def test_returns_exactly_the_requested_bricks(neghip_store):
    keys = some_keys(neghip_store)
    with BrickLoader(neghip_store, batch=4) as loader:
        loader.request(keys, 1.0)
        loader.request(keys[:5], 2.0)                 # duplicates coalesce
        got, bricks = take_all(loader, len(keys))
        assert sorted(got.tolist()) == sorted(keys.tolist())
        assert loader.stats.requested == len(keys) and loader.stats.loaded == len(keys)
        for k, b in zip(got, bricks):
            level, z, y, x = (int(v) for v in unpack_keys(k))
            np.testing.assert_array_equal(b, neghip_store.read_bricks(level, [[z, y, x]])[0])
        assert loader.take(10)[0].size == 0


def test_priorities_honoured(neghip_store):
    gated = GatedStore(neghip_store)
    keys = some_keys(neghip_store, 3)
    with BrickLoader(gated, batch=1) as loader:
        loader.request(keys[:1], 0.0)                 # occupies the thread at the gate
        assert gated.started.wait(5)
        rest = keys[1:]
        prio = np.random.default_rng(0).permutation(len(rest)).astype(float)
        loader.request(rest, prio)
        gated.gate.set()
        got, _ = take_all(loader, len(keys))
        read_order = [r[0] for r in gated.reads[1:]]
        assert read_order == rest[np.argsort(-prio)].tolist()
        assert sorted(got.tolist()) == sorted(keys.tolist())


def test_take_returns_most_urgent_first_without_waiting(neghip_store):
    gated = GatedStore(neghip_store)
    keys = some_keys(neghip_store, 2)
    with BrickLoader(gated, batch=len(keys)) as loader:
        t = time.perf_counter()
        k, b = loader.take(5)                         # nothing ready, a read about to block
        assert len(k) == 0 and b.shape[1:] == (neghip_store.layout.padded,) * 3
        loader.request(keys, np.arange(len(keys), dtype=float))
        assert gated.started.wait(5)
        assert len(loader.take(5)[0]) == 0            # the read is stuck: take does not wait
        assert time.perf_counter() - t < 1.0
        gated.gate.set()
        assert loader.wait(5, ready=len(keys))
        k, _ = loader.take(3)
        assert k.tolist() == keys[::-1][:3].tolist()


def test_cancellation(neghip_store):
    gated = GatedStore(neghip_store)
    keys = some_keys(neghip_store, 2)
    with BrickLoader(gated, batch=1) as loader:
        loader.request(keys[:1], 5.0)                 # in flight at the gate
        assert gated.started.wait(5)
        loader.request(keys[1:], 1.0)
        loader.cancel(keys[:3])                       # one in flight, two pending
        loader.want(keys[3:6], 1.0)                   # drops everything else
        gated.gate.set()
        got, _ = take_all(loader, 3)
        assert sorted(got.tolist()) == sorted(keys[3:6].tolist())
        assert loader.wait(5) and loader.counts == {"pending": 0, "in_flight": 0, "ready": 0}
        assert keys[0] not in [r[0] for r in gated.reads[1:]]   # the cancelled ones never re-read
        assert loader.stats.cancelled == len(keys) - 3


def test_shutdown_and_errors(neghip_store):
    gated = GatedStore(neghip_store)
    loader = BrickLoader(gated, batch=2)
    loader.request(some_keys(neghip_store, 3), 1.0)
    assert gated.started.wait(5)
    gated.gate.set()
    loader.close()                                    # with pending work
    assert not loader._thread.is_alive() and loader.closed
    with pytest.raises(LfsimError, match="closed"):
        loader.request([0], 1.0)

    failing = GatedStore(neghip_store, fail=True)
    failing.gate.set()
    with BrickLoader(failing) as loader:
        loader.request(some_keys(neghip_store, 1), 1.0)
        deadline = time.monotonic() + 5
        with pytest.raises(LfsimError, match="brick loader failed: corrupt chunk"):
            while time.monotonic() < deadline:
                loader.take(1)
                time.sleep(0.01)


# -- missing or corrupt bricks (issue 11) -----------------------------------------------------------
@pytest.fixture
def damaged(neghip_store, tmp_path):
    """A copy of the neghip store with one stored level-0 brick dropped from its shard index
    (the index checksum still matches), and that brick's key."""
    import shutil

    from lfsim.store import faults
    from lfsim.store.reader import BrickStore

    out = tmp_path / "d.lfs"
    shutil.copytree(neghip_store.path, out)
    t = next(t for t in faults.targets(out) if t.is_brick and t.array == "lfsim/levels/0/bricks")
    faults.damage(t, "delete", np.random.default_rng(0))
    return BrickStore(out), int(pack_keys(0, *t.index))


def test_missing_brick_is_an_error_by_default(damaged):
    store, bad = damaged
    with BrickLoader(store) as loader:
        loader.request([bad], 1.0)
        deadline = time.monotonic() + 10
        with pytest.raises(LfsimError, match=r"level 0 brick .*lfsim verify"):
            while time.monotonic() < deadline:
                loader.counts                      # an emptied queue must not read as 'done'
                time.sleep(0.01)


def test_missing_brick_with_parent_policy_is_skipped_counted_and_not_retried(damaged, neghip_store):
    from lfsim.renderer.octree.loader import BrickReadWarning

    store, bad = damaged
    good = [k for k in some_keys(store, 4).tolist() if k != bad][:8]
    with BrickLoader(store, on_missing="parent", batch=4) as loader:
        with pytest.warns(BrickReadWarning, match="level 0 brick"):
            loader.request([bad, *good], 1.0)
            keys, bricks = take_all(loader, len(good))
            assert loader.wait(5)
        assert sorted(keys.tolist()) == sorted(good)     # the bad one is never handed out
        for k, b in zip(keys.tolist(), bricks):
            level, z, y, x = (int(v[0]) for v in unpack_keys(np.array([k], np.uint32)))
            np.testing.assert_array_equal(b, neghip_store.read_bricks(level, [[z, y, x]])[0])
        assert list(loader.failed) == [bad] and loader.stats.failed == 1
        loader.request([bad], 2.0)                        # not retried: its parent stands in
        assert loader.counts == {"pending": 0, "in_flight": 0, "ready": 0}
    with pytest.raises(LfsimError, match="on_missing"):
        BrickLoader(store, on_missing="zeros")


def test_unreadable_root_is_an_error_and_leaves_no_loader_thread(m, neghip_store, tmp_path):
    """The root has no parent to stand in for it, whatever the policy."""
    import shutil

    from lfsim.renderer.rays import VolumeGeometry
    from lfsim.renderer.octree.working_set import WorkingSet, WorkingSetSettings
    from lfsim.store.reader import BrickStore

    out = tmp_path / "r.lfs"
    shutil.copytree(neghip_store.path, out)
    top = neghip_store.layout.levels - 1
    (out / f"lfsim/levels/{top}/bricks/c/0/0/0").unlink()
    store = BrickStore(out)
    geo = VolumeGeometry.centred(store.layout.shape, (1.0, 1.0, 1.0))
    before = sum(t.name == "lfsim-brick-loader" for t in threading.enumerate())
    with pytest.raises(LfsimError, match=f"level {top} brick"):
        WorkingSet(store, geo, m, WorkingSetSettings(on_missing_brick="parent"))
    assert sum(t.name == "lfsim-brick-loader" for t in threading.enumerate()) == before


def test_summaries_come_with_their_bricks(neghip_store):
    """``summarise`` runs on each batch in the loader's thread; take_summarised hands each brick's
    row out with it (here the brick's code sum, against the brick itself)."""
    idx = np.argwhere(neghip_store.index[0].flags == 4)[:20]
    keys = pack_keys(0, *idx.T)
    with BrickLoader(neghip_store, batch=7,
                     summarise=lambda k, b: b.reshape(len(k), -1).sum(axis=1)) as loader:
        loader.request(keys, np.arange(len(keys), dtype=float))
        assert loader.wait(10.0, ready=len(keys))
        got, bricks, rows = loader.take_summarised(100)
    assert sorted(got.tolist()) == sorted(keys.tolist())
    assert rows == [int(b.astype(np.int64).sum()) for b in bricks]
