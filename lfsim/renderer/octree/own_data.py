"""What a node's own, averaged voxels show, beside what its subtree holds (:mod:`.cut`: *hollow*
and *lossy* nodes; FORMAT.md "Occupancy").

A store's ``occupancy`` of a coarse brick covers its whole subtree (format 4), while its voxels
are 2× box-filtered averages of its children's. Under a thresholding transfer function averaging
moves thin bright features (a stent's wire, a vessel) below the threshold: the subtree is
non-empty, the node's own data draws little or nothing. Two summaries of the own data, neither
stored as such (no store format change):

- :func:`range_bins`: the bins between the brick's own ``vmin`` and ``vmax`` (in the store's
  index, so known before any brick is read): a node whose range misses every bin the transfer
  function shows is *hollow* — it surely draws nothing;
- :func:`brick_histograms`: per brick read, how many of its interior voxels (inside the volume)
  fall in each occupancy bin. With it, the *visible mass* of a node under a transfer function is
  the level-0 volume its visible voxels stand for, ``Σ_{b ∈ mask} count_b · 8^L``; a 2× average
  of a thick object keeps it (a boundary moves by at most a voxel), of a thin one loses it.
  Computed in the loader's thread from the bricks it reads anyway (:class:`.loader.BrickLoader`
  ``summarise``).
"""

from __future__ import annotations

import numpy as np

from ...store.bricking import OCCUPANCY_BINS
from ...store.layout import OctreeLayout
from .keys import unpack_keys


def _bins(values, value_range) -> np.ndarray:
    """Occupancy bin of source values, FORMAT.md: ``clip(floor((v − r0) · 64 / (r1 − r0)), 0, 63)``."""
    r0, r1 = (float(v) for v in value_range)
    to_bin = OCCUPANCY_BINS / max(r1 - r0, 1e-30)
    v = np.nan_to_num(np.asarray(values, np.float64))
    return np.clip(np.floor((v - r0) * to_bin), 0, OCCUPANCY_BINS - 1).astype(np.int64)


def range_bins(vmin, vmax, value_range) -> np.ndarray:
    """uint64 occupancy-style masks of every bin between ``vmin`` and ``vmax`` (the bricks' own
    value ranges, source units): a superset of the bins of every decoded code and every trilinear
    sample of the brick."""
    lo, hi = _bins(vmin, value_range), _bins(vmax, value_range)
    hi = np.maximum(hi, lo)
    ones = np.uint64(0xFFFFFFFFFFFFFFFF)
    return (ones >> (np.uint64(OCCUPANCY_BINS - 1) - (hi - lo).astype(np.uint64))) \
        << lo.astype(np.uint64)


_CHUNK = 32                     # bricks per bincount (bounds the temporary index array)


def brick_histograms(layout: OctreeLayout, value_range, keys, bricks, offset, scale) -> np.ndarray:
    """``(n, 64)`` int64: per brick, its interior voxels that lie inside the volume, by occupancy
    bin of their decoded value ``offset + code · scale``.

    keys : uint32 (n,) packed node keys. bricks : uint8 (n, P, P, P) codes, apron included.
    offset, scale : float (n,) the bricks' dequantisation (store index).
    """
    keys = np.asarray(keys, np.uint32)
    n = len(keys)
    if not n:
        return np.zeros((0, OCCUPANCY_BINS), np.int64)
    B, a = layout.brick, layout.apron
    inner = np.asarray(bricks)[:, a:a + B, a:a + B, a:a + B]
    # codes counted per brick, a bincount over (brick, code) pairs per chunk of bricks
    per_code = np.zeros((n, 256), np.int64)
    for i in range(0, n, _CHUNK):
        part = inner[i:i + _CHUNK]
        pairs = part + (np.arange(len(part), dtype=np.int32) * 256)[:, None, None, None]
        per_code[i:i + _CHUNK] = np.bincount(pairs.ravel(), minlength=len(part) * 256).reshape(-1, 256)
    # bricks at the far border of a level hold clamped copies past the volume: not counted
    level, z, y, x = (v.astype(np.int64) for v in unpack_keys(keys))
    shapes = np.array([layout.level_shape(lv) for lv in range(layout.levels)], np.int64)
    extent = np.clip(shapes[level] - np.stack([z, y, x], 1) * B, 0, B)
    for i in np.flatnonzero((extent < B).any(axis=1)):
        nz, ny, nx = extent[i]
        keep = np.zeros((B, B, B), bool)
        keep[:nz, :ny, :nx] = True
        per_code[i] = np.bincount(inner[i][keep], minlength=256)
    # each code's bin, per brick, from the brick's dequantisation; then codes summed into bins
    code = np.arange(256, dtype=np.float64)
    lut = _bins(np.asarray(offset, np.float64)[:, None] + code * np.asarray(scale, np.float64)[:, None],
                value_range)
    flat = (lut + np.arange(n, dtype=np.int64)[:, None] * OCCUPANCY_BINS).ravel()
    return np.bincount(flat, weights=per_code.ravel(),
                       minlength=n * OCCUPANCY_BINS).reshape(n, OCCUPANCY_BINS).astype(np.int64)


def voxels_inside(layout: OctreeLayout, keys) -> np.ndarray:
    """int64 (n,): interior voxels of each node's brick that lie inside its level's extent."""
    level, z, y, x = (v.astype(np.int64) for v in unpack_keys(np.asarray(keys, np.uint32)))
    shapes = np.array([layout.level_shape(lv) for lv in range(layout.levels)], np.int64)
    extent = shapes[np.minimum(level, layout.levels - 1)] - np.stack([z, y, x], 1) * layout.brick
    return np.prod(np.clip(extent, 0, layout.brick), axis=1)


def mask_bits(mask: int) -> np.ndarray:
    """bool (64,): the bins a transfer-function mask shows."""
    return ((np.uint64(mask) >> np.arange(OCCUPANCY_BINS, dtype=np.uint64)) & np.uint64(1)) != 0


class OwnHistograms:
    """The :func:`brick_histograms` of every brick read so far, by node key, and their visible
    counts under a transfer-function mask (kept per mask, updated for the bricks added).

    ``version`` counts additions, so that what is derived from them can be memoised;
    :meth:`added_since` names the keys whose rows changed since a version, so that it can be
    updated for those alone. Rows are appended to a buffer that grows by doubling and are found
    through the sorted ``keys``: an addition costs its own rows and an insertion into the key
    index, not a re-sort and copy of every row read so far (a moving view adds bricks every frame).
    """

    LOG = 16                                                  # additions :meth:`added_since` knows

    def __init__(self):
        self.keys = np.zeros(0, np.uint32)                    # sorted
        self._row_of = np.zeros(0, np.int64)                  # row of each key in the buffer
        self._buffer = np.zeros((0, OCCUPANCY_BINS), np.int64)
        self._n = 0                                           # rows used
        self.version = 0
        self._visible = None                                  # (mask, counts per buffer row)
        self._log: list[tuple[int, np.ndarray]] = []          # (version, keys added)

    def __len__(self) -> int:
        return len(self.keys)

    @property
    def rows(self) -> np.ndarray:
        """int64 (n, 64): the histogram of each of ``keys``, in their order."""
        return self._buffer[self._row_of]

    def add(self, keys, histograms) -> None:
        keys = np.asarray(keys, np.uint32)
        if not len(keys):
            return
        keys, last = np.unique(keys[::-1], return_index=True)   # the last of repeated keys
        rows = np.asarray(histograms, np.int64)[::-1][last]
        pos = np.searchsorted(self.keys, keys)
        known = np.zeros(len(keys), bool)
        if len(self.keys):
            known = self.keys[np.minimum(pos, len(self.keys) - 1)] == keys
        fresh = ~known
        at = np.empty(len(keys), np.int64)
        at[known] = self._row_of[pos[known]]                   # a re-read replaces its row
        at[fresh] = self._n + np.arange(int(fresh.sum()))
        self._grow(self._n + int(fresh.sum()))
        self._buffer[at] = rows
        self._n += int(fresh.sum())
        self.keys = np.insert(self.keys, pos[fresh], keys[fresh])
        self._row_of = np.insert(self._row_of, pos[fresh], at[fresh])
        if self._visible is not None:                          # the counts of these rows only
            self._visible[1][at] = rows[:, mask_bits(self._visible[0])].sum(axis=1)
        self.version += 1
        self._log = [*self._log[-(self.LOG - 1):], (self.version, keys)]

    def _grow(self, n: int) -> None:
        if n <= len(self._buffer):
            return
        size = max(n, 2 * len(self._buffer), 64)
        buffer = np.zeros((size, OCCUPANCY_BINS), np.int64)
        buffer[:self._n] = self._buffer[:self._n]
        self._buffer = buffer
        if self._visible is not None:
            counts = np.zeros(size)
            counts[:self._n] = self._visible[1][:self._n]
            self._visible = (self._visible[0], counts)

    def added_since(self, version: int) -> np.ndarray | None:
        """Sorted unique keys whose rows were added or replaced after ``version``; ``None`` when
        that is too long ago to tell (more than :attr:`LOG` additions)."""
        if version == self.version:
            return np.zeros(0, np.uint32)
        if version > self.version or not self._log or self._log[0][0] > version + 1:
            return None
        return np.unique(np.concatenate([k for v, k in self._log if v > version]))

    def visible(self, keys, mask: int) -> np.ndarray:
        """float64 (n,): own interior voxels of each node in bins ``mask`` shows; NaN where the
        node's brick has not been read."""
        keys = np.asarray(keys, np.uint32)
        if not len(self.keys):
            return np.full(len(keys), np.nan)
        if self._visible is None or self._visible[0] != mask:
            counts = np.zeros(len(self._buffer))
            counts[:self._n] = self._buffer[:self._n][:, mask_bits(mask)].sum(axis=1)
            self._visible = (mask, counts)
        at = np.minimum(np.searchsorted(self.keys, keys), len(self.keys) - 1)
        return np.where(self.keys[at] == keys, self._visible[1][self._row_of[at]], np.nan)
