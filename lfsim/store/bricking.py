"""Cutting one work unit of a level into bricks: summary, 8-bit encoding, error (SPEC §5).

Per brick (interior plus apron, i.e. every voxel the renderer may read):

- value range ``vmin, vmax`` in source units;
- a 64-bin occupancy mask over the volume's global value range (bit ``b`` set iff a voxel falls in
  bin ``b``): with it the renderer decides whether a brick is empty under *any* transfer function
  without reading the brick. On coarse levels the mask is the OR of the brick's own mask and its
  eight children's (``children=`` of :func:`encode_unit`), so a node is non-empty under a transfer
  function whenever any of its descendants is: a 2× box filter averages thin bright features
  away, and a coarse mask of the brick's own voxels alone would cull them together with the whole
  subtree;
- the ``EMPTY`` flag is likewise set only when no child is non-empty: the renderer never refines an
  empty node, so its children must not hold content;
- the seed's 8-bit linear encoding ``v ≈ offset + q * scale``: ``offset = vmin`` and
  ``scale = (vmax - vmin) / 255``; integer data with a range of at most 255 steps uses ``scale = 1``
  so that it is stored losslessly. A constant brick has ``scale = 0`` and needs no voxels stored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    """Reduce overlapping windows (``size`` long, every ``step``) along all three axes, separably.

    Outer axis first: each window then reduces whole planes elementwise, which NumPy does far
    faster than a strided sliding-window view, and the data shrinks by ``step`` at every axis.
    """
    for axis in (0, 1, 2):
        n = (a.shape[axis] - size) // step + 1
        parts = [ufunc.reduce(a[(slice(None),) * axis + (slice(i * step, i * step + size),)],
                              axis=axis, keepdims=True) for i in range(n)]
        a = np.concatenate(parts, axis=axis)
    return a


def encode_unit(region: np.ndarray, layout: OctreeLayout, valid: tuple[int, int, int],
                value_range: tuple[float, float], empty_below: float | None,
                integer: bool, children: tuple[np.ndarray, np.ndarray] | None = None) -> UnitBricks:
    """Summarise and encode the bricks of one unit.

    Parameters
    ----------
    region : ``(nbz*B + 2a, nby*B + 2a, nbx*B + 2a)`` voxels of the unit with apron (any numeric
        dtype), edge-clamped past the volume border.
    valid : (z, y, x) number of interior voxels that lie inside the volume (for error statistics).
    value_range : global (min, max) of the volume, for the occupancy bins.
    empty_below : bricks whose max is below this are empty (not stored); ``None`` keeps all.
    integer : source is of an integer dtype (enables lossless scale 1).
    children : for a coarse level, ``(occupancy, nonempty)`` of shape ``nb``: the OR of each brick's
        children's occupancy masks (uint64) and whether any child is not ``EMPTY`` (bool), from
        :func:`children_summary`. The brick's occupancy becomes its own OR theirs, and it is
        ``EMPTY`` only if its own voxels are below ``empty_below`` and no child is non-empty.
        ``vmin, vmax, offset, scale`` stay those of the brick's own voxels (they encode it).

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
    if children is not None:
        empty &= ~children[1]
    flags = np.where(empty, EMPTY, np.where(span > 0, STORED, CONSTANT)).astype(np.uint8)

    g0, g1 = value_range
    to_bin = OCCUPANCY_BINS / max(g1 - g0, 1e-30)
    lo = np.clip(((vmin - g0) * to_bin).astype(np.int64), 0, OCCUPANCY_BINS - 1)
    hi = np.clip(((vmax - g0) * to_bin).astype(np.int64), 0, OCCUPANCY_BINS - 1)
    ones = np.uint64(0xFFFFFFFFFFFFFFFF)
    occupancy = ((ones >> np.uint64(63) - (hi - lo).astype(np.uint64)) << lo.astype(np.uint64))

    lut = _bin_table(region.dtype, g0, to_bin)
    q = np.zeros((nb[0] * P, nb[1] * P, nb[2] * P), np.uint8)
    sq, count, emax = 0.0, 0, 0.0
    inner = (slice(a, a + B),) * 3
    for z, y, x in zip(*np.nonzero(flags != EMPTY)):
        window = (slice(z * B, z * B + P), slice(y * B, y * B + P), slice(x * B, x * B + P))
        hist = np.bincount(_bins(region[window], lut, g0, to_bin).ravel(), minlength=OCCUPANCY_BINS)
        occupancy[z, y, x] = np.bitwise_or.reduce(np.left_shift(
            np.uint64(1), np.flatnonzero(hist).astype(np.uint64)))
        if flags[z, y, x] != STORED:
            continue                                      # constant: decodes from offset exactly
        out = q[z * P:(z + 1) * P, y * P:(y + 1) * P, x * P:(x + 1) * P]
        if integer and scale[z, y, x] == 1:               # lossless: codes are value - min
            np.subtract(region[window], region.dtype.type(vmin[z, y, x]), out=out, casting="unsafe")
            continue
        w = region[window].astype(np.float32)
        codes = np.rint((w - vmin[z, y, x]) * (1 / scale[z, y, x]))
        np.clip(codes, 0, 255, out=codes)
        out[...] = codes
        err = (codes[inner] * scale[z, y, x] + vmin[z, y, x]) - w[inner]
        vz, vy, vx = (min(B, v - i * B) for v, i in zip(valid, (z, y, x)))
        err = err[:vz, :vy, :vx].ravel()
        sq += float(np.dot(err, err))
        emax = max(emax, float(np.abs(err).max()))
    count = int(sum(np.prod([min(B, v - i * B) for v, i in zip(valid, idx)])
                    for idx in zip(*np.nonzero(flags != EMPTY))))
    if children is not None:
        occupancy |= children[0]
    return UnitBricks(offset=vmin, scale=scale, vmin=vmin, vmax=vmax, flags=flags,
                      occupancy=occupancy, q=q, err_sq_sum=sq, err_count=count, err_max=emax)


def children_summary(occupancy: np.ndarray, flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per parent brick, the OR of its children's ``occupancy`` and whether any child's ``flags``
    is not ``EMPTY`` (the ``children=`` argument of :func:`encode_unit`).

    ``occupancy, flags`` : the children's per-brick arrays, shape ``2 * nb`` (child ``(2i + di,
    2j + dj, 2k + dk)`` of parent ``(i, j, k)``), absent children (past the finer grid) given as
    occupancy 0 and flags ``EMPTY``.
    """
    nb = [n // 2 for n in occupancy.shape]
    split = (nb[0], 2, nb[1], 2, nb[2], 2)
    occ = np.bitwise_or.reduce(occupancy.reshape(split), axis=(1, 3, 5))
    nonempty = (flags.reshape(split) != EMPTY).any(axis=(1, 3, 5))
    return occ.astype(np.uint64), nonempty


def _bin_table(dtype: np.dtype, g0: float, to_bin: float) -> np.ndarray | None:
    """Occupancy bin of every value of an 8/16-bit integer dtype (``None`` for other dtypes)."""
    if dtype.itemsize > 2 or dtype.kind not in "iu":
        return None
    info = np.iinfo(dtype)
    values = np.arange(info.min, info.max + 1, dtype=np.float64)
    return np.clip((values - g0) * to_bin, 0, OCCUPANCY_BINS - 1).astype(np.uint8)


def _bins(block: np.ndarray, lut: np.ndarray | None, g0: float, to_bin: float) -> np.ndarray:
    """Occupancy bin (uint8) of every voxel of ``block``."""
    if lut is not None:
        lo = np.iinfo(block.dtype).min
        return lut[block.astype(np.int32) - lo] if lo else lut[block]
    b = (block.astype(np.float32) - np.float32(g0)) * np.float32(to_bin)
    return np.clip(b, 0, OCCUPANCY_BINS - 1).astype(np.uint8)


def downsample2(data: np.ndarray) -> np.ndarray:
    """2× box-filtered down-sampling to float32; an odd last voxel is replicated (clamp to edge).

    8/16-bit integers are summed exactly in a wider integer type before the one division.
    """
    pad = [(0, n % 2) for n in data.shape]
    if any(p[1] for p in pad):
        data = np.pad(data, pad, mode="edge")
    acc = {1: np.uint16 if data.dtype.kind == "u" else np.int16, 2: np.int32}.get(data.dtype.itemsize)
    acc = acc if data.dtype.kind in "iu" and acc else np.float32
    out = np.add(data[0::2], data[1::2], dtype=acc)
    out = np.add(out[:, 0::2], out[:, 1::2], dtype=acc)
    out = np.add(out[:, :, 0::2], out[:, :, 1::2], dtype=acc)
    return np.multiply(out, np.float32(0.125), dtype=np.float32)
