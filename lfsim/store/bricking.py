"""Cutting one work unit of a level into bricks: summary, 8-bit encoding, error (SPEC §5).

Per brick (interior plus apron, i.e. every voxel the renderer may read):

- value range ``vmin, vmax`` in source units;
- a 64-bin occupancy mask over the volume's global value range (bit ``b`` set iff a voxel falls in
  bin ``b``): with it the renderer decides whether a brick is empty under *any* transfer function
  without reading the brick;
- the seed's 8-bit linear encoding ``v ≈ offset + q * scale``: ``offset = vmin`` and
  ``scale = (vmax - vmin) / 255``; integer data with a range of at most 255 steps uses ``scale = 1``
  so that it is stored losslessly. A constant brick has ``scale = 0`` and needs no voxels stored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .layout import OctreeLayout

#: brick flags
EMPTY, CONSTANT, STORED = 1, 2, 4
OCCUPANCY_BINS = 64


@dataclass
class UnitBricks:
    """Result of one work unit: per-brick arrays of shape ``(nbz, nby, nbx)`` and the encoded voxels
    ``q`` of shape ``(nbz*P, nby*P, nbx*P)`` (brick ``(i, j, k)`` at ``[i*P:(i+1)*P, ...]``)."""

    offset: np.ndarray      # float32, source units
    scale: np.ndarray       # float32, source units per code
    vmin: np.ndarray        # float32, over interior + apron
    vmax: np.ndarray        # float32
    flags: np.ndarray       # uint8, EMPTY | CONSTANT | STORED
    occupancy: np.ndarray   # uint64, bit b: some voxel in bin b of the global range
    q: np.ndarray           # uint8 codes
    err_sq_sum: float       # sum of squared decoding errors over valid interior voxels
    err_count: int          # number of those voxels
    err_max: float          # max abs decoding error

    def fields(self) -> dict[str, np.ndarray]:
        return {k: getattr(self, k) for k in ("offset", "scale", "vmin", "vmax", "flags", "occupancy")}


def read_padded(read, level_shape, start, size) -> np.ndarray:
    """Read ``size`` voxels from ``start`` (may extend past the volume), clamping to the edge.

    ``read(z, y, x)`` returns the voxels of an in-volume region (slices).
    """
    lo = [max(0, s) for s in start]
    hi = [min(n, s + w) for s, w, n in zip(start, size, level_shape)]
    data = read(*(slice(a, b) for a, b in zip(lo, hi)))
    pad = [(a - s, s + w - b) for s, w, a, b in zip(start, size, lo, hi)]
    if any(p != (0, 0) for p in pad):
        data = np.pad(data, pad, mode="edge")
    return data


def _window_reduce(a: np.ndarray, ufunc, size: int, step: int) -> np.ndarray:
    """Reduce overlapping windows (``size`` long, every ``step``) along all three axes, separably."""
    for axis in (2, 1, 0):
        a = ufunc.reduce(sliding_window_view(a, size, axis=axis)[
            (slice(None),) * axis + (slice(None, None, step),)], axis=-1)
    return a


def encode_unit(region: np.ndarray, layout: OctreeLayout, valid: tuple[int, int, int],
                value_range: tuple[float, float], empty_below: float | None,
                integer: bool) -> UnitBricks:
    """Summarise and encode the bricks of one unit.

    Parameters
    ----------
    region : ``(nbz*B + 2a, nby*B + 2a, nbx*B + 2a)`` voxels of the unit with apron (any numeric
        dtype), edge-clamped past the volume border.
    valid : (z, y, x) number of interior voxels that lie inside the volume (for error statistics).
    value_range : global (min, max) of the volume, for the occupancy bins.
    empty_below : bricks whose max is below this are empty (not stored); ``None`` keeps all.
    integer : source is of an integer dtype (enables lossless scale 1).

    Ranges come from separable window reductions over the whole unit; the rest runs brick by
    brick so that each brick's arithmetic stays in cache. Empty bricks are skipped, and their
    occupancy is the conservative mask of the bins between their min and max.
    """
    B, a, P = layout.brick, layout.apron, layout.padded
    nb = tuple((n - 2 * a) // B for n in region.shape)
    vmin = _window_reduce(region, np.minimum, P, B).astype(np.float32)
    vmax = _window_reduce(region, np.maximum, P, B).astype(np.float32)

    span = vmax - vmin
    scale = span / np.float32(255)
    if integer:
        scale = np.where(span <= 255, np.float32(1), scale)
    scale = np.where(span > 0, scale, 0).astype(np.float32)
    empty = np.zeros(nb, bool) if empty_below is None else vmax < empty_below
    flags = np.where(empty, EMPTY, np.where(span > 0, STORED, CONSTANT)).astype(np.uint8)

    g0, g1 = value_range
    to_bin = OCCUPANCY_BINS / max(g1 - g0, 1e-30)
    lo = np.clip(((vmin - g0) * to_bin).astype(np.int64), 0, OCCUPANCY_BINS - 1)
    hi = np.clip(((vmax - g0) * to_bin).astype(np.int64), 0, OCCUPANCY_BINS - 1)
    ones = np.uint64(0xFFFFFFFFFFFFFFFF)
    occupancy = ((ones >> np.uint64(63) - (hi - lo).astype(np.uint64)) << lo.astype(np.uint64))

    q = np.zeros((nb[0] * P, nb[1] * P, nb[2] * P), np.uint8)
    sq, count, emax = 0.0, 0, 0.0
    inner = (slice(a, a + B),) * 3
    for z, y, x in zip(*np.nonzero(flags != EMPTY)):
        w = region[z * B:z * B + P, y * B:y * B + P, x * B:x * B + P].astype(np.float32)
        bins = np.clip((w - np.float32(g0)) * np.float32(to_bin), 0, OCCUPANCY_BINS - 1)
        hist = np.bincount(bins.astype(np.uint8).ravel(), minlength=OCCUPANCY_BINS)
        occupancy[z, y, x] = np.bitwise_or.reduce(np.left_shift(
            np.uint64(1), np.flatnonzero(hist).astype(np.uint64)))
        if flags[z, y, x] == STORED:
            codes = np.rint((w - vmin[z, y, x]) * (1 / scale[z, y, x]))
            np.clip(codes, 0, 255, out=codes)
            q[z * P:(z + 1) * P, y * P:(y + 1) * P, x * P:(x + 1) * P] = codes
            err = (codes[inner] * scale[z, y, x] + vmin[z, y, x]) - w[inner]
        else:
            err = np.zeros((B, B, B), np.float32)
        vz, vy, vx = (min(B, v - i * B) for v, i in zip(valid, (z, y, x)))
        err = err[:vz, :vy, :vx].ravel()
        sq += float(np.dot(err, err))
        count += err.size
        emax = max(emax, float(np.abs(err).max()))
    return UnitBricks(offset=vmin, scale=scale, vmin=vmin, vmax=vmax, flags=flags,
                      occupancy=occupancy, q=q, err_sq_sum=sq, err_count=count, err_max=emax)


def downsample2(data: np.ndarray) -> np.ndarray:
    """2× box-filtered down-sampling; an odd last voxel is replicated (clamp to edge)."""
    pad = [(0, n % 2) for n in data.shape]
    if any(p[1] for p in pad):
        data = np.pad(data, pad, mode="edge")
    d = data.astype(np.float32, copy=False)
    out = d[0::2] + d[1::2]
    out = out[:, 0::2] + out[:, 1::2]
    out = out[:, :, 0::2] + out[:, :, 1::2]
    out *= np.float32(0.125)
    return out
