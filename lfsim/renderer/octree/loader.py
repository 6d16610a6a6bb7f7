"""Asynchronous brick loader: a background thread that reads requested bricks from a
:class:`~lfsim.store.reader.BrickStore` into a ready queue (SPEC §5 "Working set": fed
asynchronously from disk).

Requests name bricks by packed node key (:func:`.spatial_index.pack_keys`) and carry a priority
(larger = sooner; the working set sends visible, most-too-coarse, nearest first). Requesting a key
that is pending, being read or ready coalesces with it (the priority is updated). The thread takes
the ``batch`` most urgent pending keys, reads them with one ``read_bricks`` per level and moves them
to the ready queue; the frame takes what is ready (:meth:`take`), which never waits for the disk.

:meth:`want` replaces the whole wish list of a frame: keys no longer wanted are cancelled, whether
pending, being read (dropped on arrival) or ready. Shut down with :meth:`close` or a ``with`` block.

A brick that is missing or corrupt in the store is never handed out as zeros (that would render as
empty space). By default (``on_missing='error'``) the read error stops the loader and the next
:meth:`take` raises it (one line naming the brick and ``lfsim verify``). With
``on_missing='parent'`` the brick is recorded in :attr:`BrickLoader.failed`, counted in
``stats.failed``, warned about once (:class:`BrickReadWarning`, on stderr) and never read again: it
never becomes resident, so the cut never splits its parent, whose coarser data is rendered there.
"""

from __future__ import annotations

import heapq
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

from ...errors import LfsimError
from ...store.reader import BrickStore
from .spatial_index import unpack_keys


@dataclass
class LoaderStats:
    """Counters since the loader started."""

    requested: int = 0          # distinct new requests
    loaded: int = 0             # bricks read from the store
    cancelled: int = 0          # requests cancelled (pending, in flight or ready)
    taken: int = 0              # bricks handed to the frame
    failed: int = 0             # bricks that could not be read (on_missing='parent')


class BrickReadWarning(UserWarning):
    """A brick could not be read; its parent's data is rendered in its place."""


ON_MISSING = ("error", "parent")
WARN_FIRST = 10                 # failed bricks warned about one by one


class BrickLoader:
    """Background reader of bricks.

    Parameters
    ----------
    store : the brick store.
    batch : most bricks per read (one ``read_bricks`` call per level in the batch).
    max_ready : most bricks held in the ready queue; the thread pauses while it is full.
    on_missing : ``'error'`` (a missing or corrupt brick stops the loader, see the module
        docstring) or ``'parent'`` (it is skipped, warned about and counted).
    summarise : ``summarise(keys, bricks) -> (n, ...) array``, run on every batch read, in the
        loader's thread (off the frame); :meth:`take_summarised` hands the rows out with the
        bricks (the working set's own-data histograms, :mod:`.own_data`).
    """

    def __init__(self, store: BrickStore, *, batch: int = 32, max_ready: int = 1024,
                 on_missing: str = "error", summarise=None):
        if batch < 1 or max_ready < 1:
            raise LfsimError(f"loader batch {batch} and max_ready {max_ready} must be >= 1")
        if on_missing not in ON_MISSING:
            raise LfsimError(f"on_missing {on_missing!r} must be one of {', '.join(ON_MISSING)}")
        self.on_missing, self.summarise = on_missing, summarise
        self.failed: dict[int, str] = {}            # key -> why it could not be read
        self.store, self.batch, self.max_ready = store, int(batch), int(max_ready)
        self._pending: dict[int, float] = {}        # key -> priority
        self._in_flight: dict[int, float] = {}
        self._ready: dict[int, tuple[float, np.ndarray]] = {}
        self._cond = threading.Condition()
        self._closed = False
        self._held = 0                              # frames in progress (see held)
        self._error: BaseException | None = None
        self.stats = LoaderStats()
        self._thread = threading.Thread(target=self._run, name="lfsim-brick-loader", daemon=True)
        self._thread.start()

    def __repr__(self) -> str:
        return (f"BrickLoader[{self.store.path.name}, batch={self.batch}, max_ready={self.max_ready}, "
                f"pending={len(self._pending)}, in_flight={len(self._in_flight)}, "
                f"ready={len(self._ready)}]")

    def __enter__(self) -> "BrickLoader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- requests (frame thread) ------------------------------------------------------------
    def request(self, keys, priority=0.0) -> None:
        """Ask for the bricks of ``keys`` (uint32 (n,)); ``priority`` scalar or (n,), larger first.
        Keys already pending, in flight or ready only get the new priority."""
        keys, prio = self._pairs(keys, priority)
        with self._cond:
            self._check()
            new = 0
            for k, p in zip(keys.tolist(), prio.tolist()):
                if k in self.failed:                   # never retried: its parent stands in
                    continue
                if k in self._ready:
                    self._ready[k] = (p, *self._ready[k][1:])
                elif k in self._in_flight:
                    self._in_flight[k] = p
                else:
                    new += k not in self._pending
                    self._pending[k] = p
            self.stats.requested += new
            if new:                                # wake the thread only when there is work
                self._cond.notify_all()

    def cancel(self, keys) -> None:
        """Withdraw requests: pending and ready bricks are dropped, in-flight ones on arrival."""
        with self._cond:
            for k in np.asarray(keys, np.uint32).ravel().tolist():
                self.stats.cancelled += self._drop(k)

    def want(self, keys, priority=0.0) -> None:
        """Make ``keys`` the whole wish list: request them and cancel every other request."""
        keys, prio = self._pairs(keys, priority)
        keep = set(keys.tolist())
        with self._cond:
            stale = [k for k in (*self._pending, *self._in_flight, *self._ready) if k not in keep]
            for k in stale:
                self.stats.cancelled += self._drop(k)
        self.request(keys, prio)

    def _drop(self, k: int) -> bool:
        return (self._pending.pop(k, None) is not None) | (self._in_flight.pop(k, None) is not None) \
            | (self._ready.pop(k, None) is not None)

    @staticmethod
    def _pairs(keys, priority) -> tuple[np.ndarray, np.ndarray]:
        keys = np.asarray(keys, np.uint32).ravel()
        prio = np.broadcast_to(np.asarray(priority, np.float64), keys.shape)
        return keys, prio

    # -- results (frame thread) -------------------------------------------------------------
    def take(self, max_count: int) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``max_count`` ready bricks, most urgent first, without waiting.

        Returns ``(keys uint32 (n,), bricks uint8 (n, P, P, P))``. Raises :class:`LfsimError` if
        the thread failed reading the store.
        """
        return self.take_summarised(max_count)[:2]

    def take_summarised(self, max_count: int) -> tuple[np.ndarray, np.ndarray, list]:
        """:meth:`take`, and the ``summarise`` row of each brick (``None`` without one)."""
        P = self.store.layout.padded
        with self._cond:
            self._check()
            full = len(self._ready) >= self.max_ready
            # the most urgent, ties in arrival order: sorted(..., reverse=True)[:n] without the sort
            order = heapq.nlargest(max(0, int(max_count)), self._ready.items(),
                                   key=lambda kv: kv[1][0])
            for k, _ in order:
                del self._ready[k]
            self.stats.taken += len(order)
            if full and order:                     # the thread may be waiting for room
                self._cond.notify_all()
        keys = np.array([k for k, _ in order], np.uint32)
        bricks = np.stack([v[1] for _, v in order]) if order else np.zeros((0, P, P, P), np.uint8)
        return keys, bricks, [v[2] for _, v in order]

    @property
    def counts(self) -> dict[str, int]:
        """Current ``pending``, ``in_flight`` and ``ready`` sizes; raises :class:`LfsimError` if
        the thread failed (its requests are gone: an empty queue must not read as 'all done')."""
        with self._cond:
            if self._error is not None:
                self._check()
            return {"pending": len(self._pending), "in_flight": len(self._in_flight),
                    "ready": len(self._ready)}

    def wait(self, timeout: float = 10.0, *, ready: int = 1) -> bool:
        """Block until ``ready`` bricks are ready or nothing is left to read (for converge mode and
        tests, never on the frame path). Returns whether that happened before ``timeout`` s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while len(self._ready) < ready and (self._pending or self._in_flight):
                self._check()
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            self._check()
            return True

    def close(self) -> None:
        """Stop the thread (after the read in progress) and drop every request."""
        with self._cond:
            self._closed = True
            self._pending.clear()
            self._cond.notify_all()
        self._thread.join()
        self._in_flight.clear()
        self._ready.clear()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check(self) -> None:
        if self._closed:
            raise LfsimError("the brick loader is closed; create a new one")
        if self._error is not None:
            raise LfsimError(f"brick loader failed: {self._error}") from self._error

    @contextmanager
    def held(self):
        """While in this block (the frame's working-set update) the thread starts no new batch
        and no summary: its reads wait on the disk without the GIL, but decoding and summarising
        bricks is NumPy work that holds it, and a frame thread sharing the GIL with it took about
        twice its own CPU time in wall time while the view moved (issue 17). What was requested
        is read between updates (while the kernel runs) instead; what is read does not change."""
        with self._cond:
            self._held += 1
        try:
            yield self
        finally:
            with self._cond:
                self._held -= 1
                if not self._held:
                    self._cond.notify_all()

    # -- the thread -------------------------------------------------------------------------
    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._closed and (not self._pending or len(self._ready) >= self.max_ready
                                            or self._held):
                    self._cond.wait()
                if self._closed:
                    return
                room = min(self.batch, self.max_ready - len(self._ready))
                batch = sorted(self._pending.items(), key=lambda kv: -kv[1])[:room]
                for k, p in batch:
                    del self._pending[k]
                    self._in_flight[k] = p
            try:
                bricks = self._read([k for k, _ in batch])
                with self._cond:                    # a frame began while the disk was read
                    while self._held and not self._closed:
                        self._cond.wait()
                rows = self._summarise(bricks)
            except BaseException as e:          # surfaced in the frame thread by take()/request()
                with self._cond:
                    self._error = e
                    self._in_flight.clear()
                    self._cond.notify_all()
                return
            with self._cond:
                for k, _ in batch:
                    if k not in bricks:              # failed (on_missing='parent')
                        self._in_flight.pop(k, None)
                    elif k in self._in_flight:       # else cancelled while being read
                        self._ready[k] = (self._in_flight.pop(k), bricks[k], rows.get(k))
                        self.stats.loaded += 1
                self._cond.notify_all()

    def _summarise(self, bricks: dict[int, np.ndarray]) -> dict:
        if self.summarise is None or not bricks:
            return {}
        keys = list(bricks)
        rows = self.summarise(np.array(keys, np.uint32), np.stack([bricks[k] for k in keys]))
        return dict(zip(keys, rows))

    def _read(self, keys: list[int]) -> dict[int, np.ndarray]:
        arr = np.array(keys, np.uint32)
        level, z, y, x = (v.astype(np.int64) for v in unpack_keys(arr))
        out, parent = {}, self.on_missing == "parent"
        for lv in np.unique(level):
            sel = np.flatnonzero(level == lv)
            failed = [] if parent else None
            bricks = self.store.read_bricks(int(lv), np.stack([z[sel], y[sel], x[sel]], axis=1),
                                            failed=failed)
            out.update(zip(arr[sel].tolist(), bricks))
            for i, why in failed or ():
                key = int(arr[sel[i]])
                del out[key]
                with self._cond:
                    self.failed[key] = why
                    self.stats.failed += 1
                    n = self.stats.failed
                if n <= WARN_FIRST:                 # then only counted (stats.failed)
                    more = "; further failures are only counted" if n == WARN_FIRST else ""
                    warnings.warn(f"{why} (drawing its parent's data instead{more})",
                                  BrickReadWarning, stacklevel=1)
        return out
