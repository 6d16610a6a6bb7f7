"""The device brick cache: which brick lives in which slot of the :class:`BrickAtlas` (SPEC §5
"Working set").

Slots ``1 .. capacity - 1`` hold 8-bit padded bricks (slot 0 is the atlas's reserved zero slot).
Bricks are named by their packed node key (:func:`.spatial_index.pack_keys`). Replacement is least
recently used among the bricks that are not *pinned*: the working set pins the bricks of every node
of the current cut, because the ray caster samples leaves and their parents. New bricks go up in one
``atlas.upload`` per frame, at most ``upload_budget`` of them.

All bookkeeping is per slot in NumPy arrays (key, last use), so lookups, touches and the choice of
victims are vectorised over bricks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import LfsimError
from .atlas import BrickAtlas, atlas_class, make_atlas
from .spatial_index import NONE

DEFAULT_BUDGET_BYTES = 600 * 2 ** 20       # the seed's cache per graphics board
DEFAULT_UPLOAD_BUDGET = 256                # bricks per frame
MEMO_MIN_KEYS, MEMO_SIZE = 64, 8           # lookups remembered until the cache changes


@dataclass
class CacheStats:
    """Counters of the last :meth:`BrickCache.insert` and totals."""

    resident: int = 0           # bricks in the atlas
    pinned: int = 0             # of which pinned
    uploaded: int = 0           # bricks uploaded by the last insert
    evicted: int = 0            # bricks evicted by the last insert
    dropped: int = 0            # offered bricks not stored (already resident, over budget, no room)
    uploaded_total: int = 0
    evicted_total: int = 0
    bytes: int = 0              # device bytes of the resident bricks (× P³ × bytes per voxel)


class BrickCache:
    """LRU cache of bricks in the slots of ``atlas``.

    Parameters
    ----------
    atlas : the device storage; its ``capacity - 1`` slots are managed here.
    upload_budget : most bricks :meth:`insert` uploads per call (per frame).
    """

    def __init__(self, atlas: BrickAtlas, *, upload_budget: int = DEFAULT_UPLOAD_BUDGET):
        if upload_budget < 1:
            raise LfsimError(f"upload budget {upload_budget} must be >= 1 brick per frame")
        self.atlas, self.upload_budget = atlas, int(upload_budget)
        self.slot_key = np.full(atlas.capacity, NONE, np.uint32)   # NONE: free (and slot 0)
        self.last_use = np.full(atlas.capacity, -1, np.int64)
        self.pinned = np.zeros(atlas.capacity, bool)
        self._clock = 0
        self._resident = 0
        self._sorted: tuple[np.ndarray, np.ndarray] | None = None   # (keys, slots) by key
        self._memo: dict[int, tuple[np.ndarray, np.ndarray]] = {}   # n -> (keys, slots), see lookup
        self.stats = CacheStats()

    @staticmethod
    def create(padded: int, module, *, budget_bytes: int = DEFAULT_BUDGET_BYTES,
               upload_budget: int = DEFAULT_UPLOAD_BUDGET, atlas: str = "auto") -> "BrickCache":
        """A cache with a new atlas of ``budget_bytes // (padded³ · bytes per voxel)`` slots
        (slot 0 included); ``atlas`` picks its layout (see :func:`.atlas.make_atlas`)."""
        per_brick = padded ** 3 * atlas_class(atlas, module).BYTES_PER_VOXEL
        capacity = int(budget_bytes) // per_brick
        if capacity < 2:
            raise LfsimError(f"cache budget {budget_bytes} B holds {capacity} bricks of {padded}³ "
                             f"({per_brick} B each); give at least {2 * per_brick} B")
        return BrickCache(make_atlas(capacity, padded, module, atlas), upload_budget=upload_budget)

    @property
    def capacity(self) -> int:
        """Bricks the cache can hold (slot 0 excluded)."""
        return self.atlas.capacity - 1

    def __repr__(self) -> str:
        return (f"BrickCache[{self.capacity} bricks of {self.atlas.padded}³ "
                f"({self.atlas.nbytes / 2**20:.1f} MiB), upload_budget={self.upload_budget}/frame, "
                f"resident={self.resident_count}]")

    # -- queries ----------------------------------------------------------------------------
    @property
    def resident_count(self) -> int:
        return self._resident

    def resident_keys(self) -> np.ndarray:
        """Keys of the resident bricks (sorted)."""
        return self._index()[0].copy()

    def lookup(self, keys) -> np.ndarray:
        """Slot of each key (uint32), ``NONE`` where the brick is not resident."""
        keys = np.asarray(keys, np.uint32).ravel()
        # A steady working set asks for the same few large key arrays every frame (the cut's
        # bricks: residency, pins, touches) while nothing is inserted: comparing a key array is
        # much cheaper than its binary searches, so the last answers are kept until insert.
        memo = self._memo.get(len(keys))
        if memo is not None and np.array_equal(memo[0], keys):
            return memo[1].copy()
        skeys, sslots = self._index()
        if len(skeys) == 0:
            return np.full(len(keys), NONE, np.uint32)
        pos = np.minimum(np.searchsorted(skeys, keys), len(skeys) - 1)
        slots = np.where(skeys[pos] == keys, sslots[pos], NONE).astype(np.uint32)
        if len(keys) >= MEMO_MIN_KEYS:
            if len(self._memo) >= MEMO_SIZE:
                self._memo.pop(next(iter(self._memo)))               # the oldest
            self._memo[len(keys)] = (keys.copy(), slots.copy())
        return slots

    def contains(self, keys) -> np.ndarray:
        return self.lookup(keys) != NONE

    def _index(self) -> tuple[np.ndarray, np.ndarray]:
        if self._sorted is None:
            slots = np.flatnonzero(self.slot_key != NONE)
            order = np.argsort(self.slot_key[slots], kind="stable")
            self._sorted = (self.slot_key[slots][order], slots[order])
        return self._sorted

    def _reindex(self, gone: np.ndarray, keys: np.ndarray, slots: np.ndarray) -> None:
        """Update the sorted ``(keys, slots)`` of :meth:`_index` in place of a re-sort: the keys
        ``gone`` (evicted) leave, ``keys`` arrive in ``slots`` (a cache of 13 K slots re-sorted
        for every frame's few new bricks cost milliseconds)."""
        if self._sorted is None:
            return                                   # built when next asked for
        skeys, sslots = self._sorted
        if len(gone):
            at = np.searchsorted(skeys, gone)
            skeys, sslots = np.delete(skeys, at), np.delete(sslots, at)
        order = np.argsort(keys, kind="stable")
        at = np.searchsorted(skeys, keys[order])
        self._sorted = (np.insert(skeys, at, keys[order]),
                        np.insert(sslots, at, np.asarray(slots, sslots.dtype)[order]))

    def _least_recent(self, n: int) -> np.ndarray:
        """The ``n`` unpinned resident slots used longest ago, oldest first (ties: lower slot
        first), as a stable sort of all of them would give, from a partition and a sort of the
        few at or below the ``n``-th oldest use."""
        victims = np.flatnonzero((self.slot_key != NONE) & ~self.pinned)
        use = self.last_use[victims]
        if n < len(victims):
            keep = use <= np.partition(use, n - 1)[n - 1]
            victims, use = victims[keep], use[keep]
        return victims[np.argsort(use, kind="stable")][:n]

    # -- use and pinning --------------------------------------------------------------------
    def touch(self, keys) -> None:
        """Mark the resident ``keys`` as used now, in the given order (later = more recent)."""
        slots = self.lookup(keys)
        slots = slots[slots != NONE].astype(np.int64)
        self.last_use[slots] = self._clock + np.arange(len(slots))
        self._clock += len(slots)

    def pin(self, keys) -> None:
        """Pin exactly the resident bricks among ``keys`` (the previous pins are released)."""
        self.pinned[:] = False
        slots = self.lookup(keys)
        self.pinned[slots[slots != NONE].astype(np.int64)] = True
        self.stats.pinned = int(self.pinned.sum())

    # -- insertion --------------------------------------------------------------------------
    def insert(self, keys, bricks: np.ndarray) -> np.ndarray:
        """Store new bricks: one batched upload, evicting least recently used unpinned bricks.

        Bricks already resident, repeated within ``keys``, beyond the upload budget or without a
        free or evictable slot are dropped (counted in ``stats.dropped``). Inserted bricks count as
        used now, in the order given.

        Parameters
        ----------
        keys : (n,) packed node keys. bricks : (n, P, P, P) uint8.

        Returns
        -------
        The keys that were stored, in the order given.
        """
        keys = np.asarray(keys, np.uint32).ravel()
        s = self.stats
        first = np.sort(np.unique(keys, return_index=True)[1])           # first of each repeat
        new = first[self.lookup(keys[first]) == NONE][:self.upload_budget]
        if len(new) == 0:
            s.uploaded, s.evicted, s.dropped = 0, 0, len(keys)
            return keys[:0]
        free = np.flatnonzero(self.slot_key[1:] == NONE)[:len(new)] + 1
        evicted = np.zeros(0, np.int64)
        if len(new) > len(free):
            evicted = self._least_recent(len(new) - len(free))
        slots = np.concatenate([free, evicted])[:len(new)]
        new = new[:len(slots)]
        self._reindex(self.slot_key[evicted], keys[new], slots)
        if len(new):
            bricks = np.asarray(bricks)
            whole = len(new) == len(bricks) and (new == np.arange(len(new))).all()
            self.atlas.upload(slots, bricks if whole else bricks[new])   # no copy of all of them
        self.slot_key[slots] = keys[new]
        self.last_use[slots] = self._clock + np.arange(len(slots))
        self._clock += len(slots)
        self.pinned[slots] = False
        self._memo = {}
        self._resident += len(new) - len(evicted)
        s.uploaded, s.evicted, s.dropped = len(new), len(evicted), len(keys) - len(new)
        s.uploaded_total += len(new)
        s.evicted_total += len(evicted)
        s.resident = self.resident_count
        s.bytes = s.resident * self.atlas.padded ** 3 * self.atlas.BYTES_PER_VOXEL
        return keys[new]
