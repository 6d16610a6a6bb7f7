"""Which bricks are empty under a transfer function, without reading them (SPEC §5 "Visibility
feedback": the loader refines only nodes that are non-empty under the current transfer function).

Every brick of a store carries a 64-bit occupancy mask: bit ``b`` is set iff one of its voxels
(apron included) falls in bin ``b`` of 64 equal bins over the store's global ``value_range``
``[g0, g1]`` (values at ``g1`` fall in bin 63). The transfer function's mask has bit ``b`` set iff
the extinction ``τ`` is > 0 *anywhere* on bin ``b``'s interval, so a bin that the transfer function
covers only partly still counts. A brick is empty under the transfer function iff
``occupancy & tf_mask == 0``.

Two details make the test conservative for what the ray caster really samples:

- The caster reads 8-bit codes, ``offset + code · scale``; rounding moves a value by at most
  ``scale / 2 = (vmax - vmin) / 510 ≤ 64 / 510`` of a bin, so every bin interval is widened by
  ``margin`` (default 1/4 of a bin) on both sides.
- ``τ`` is piecewise linear in ``u``, so its maximum on an interval is at the interval's ends or at
  a control point inside it: checking those is exact (no sampling).

Not covered: a trilinear sample between voxels of bins ``a`` and ``c`` may fall in an unoccupied bin
``b`` between them, so a transfer-function band narrower than a material transition may be skipped
in a brick that holds no voxel of it (the seed's test has the same property).
"""

from __future__ import annotations

import numpy as np

from ...store.bricking import EMPTY, OCCUPANCY_BINS
from ...errors import LfsimError
from .transfer_function import TransferFunction, validate_value_range

DEFAULT_MARGIN = 0.25


def tf_mask(tf: TransferFunction, store_range, tf_range=None, *, margin: float = DEFAULT_MARGIN) -> int:
    """64-bit mask of the occupancy bins where ``tf`` has any extinction > 0.

    Parameters
    ----------
    tf : the transfer function.
    store_range : ``(g0, g1)`` source units: the store's ``value_range`` (the occupancy bins).
    tf_range : ``(lo, hi)`` source units mapped to the transfer function's ``u = 0, 1``; default
        ``store_range`` (how the ray caster binds it).
    margin : widening of every bin on both sides, in bins (see the module docstring).

    Returns
    -------
    int in ``[0, 2**64)``.
    """
    g0, g1 = validate_value_range(store_range, "store value_range")
    lo, hi = validate_value_range(store_range if tf_range is None else tf_range,
                                  "transfer-function value_range")
    if not 0 <= margin < 1:
        raise LfsimError(f"tf_mask margin {margin} must be in [0, 1) bins")
    width = (g1 - g0) / OCCUPANCY_BINS
    b = np.arange(OCCUPANCY_BINS)
    a_src = g0 + (b - margin) * width
    b_src = g0 + (b + 1 + margin) * width
    a_src[0], b_src[-1] = -np.inf, np.inf          # clamped values land in the end bins
    to_u = 1.0 / (hi - lo)
    ua, ub = (a_src - lo) * to_u, (b_src - lo) * to_u
    tau = tf.evaluate("extinction", np.clip(np.stack([ua, ub]), -1.0, 2.0)).max(axis=0)
    pts = np.asarray(tf.extinction, np.float64)
    inside = (pts[None, :, 0] >= ua[:, None]) & (pts[None, :, 0] <= ub[:, None])
    tau = np.maximum(tau, np.where(inside, pts[None, :, 1], 0.0).max(axis=1))
    bits = np.flatnonzero(tau > 0)
    return int(np.bitwise_or.reduce(np.left_shift(np.uint64(1), bits.astype(np.uint64)),
                                    initial=np.uint64(0)))


def tf_empty(occupancy: np.ndarray, flags: np.ndarray, mask: int) -> np.ndarray:
    """Boolean array: bricks that are empty (``EMPTY`` flag) or TF-empty (no occupied bin where
    the transfer function is non-zero). ``occupancy`` uint64 and ``flags`` of equal shape."""
    return ((np.asarray(occupancy, np.uint64) & np.uint64(mask)) == 0) | \
        ((np.asarray(flags) & EMPTY) != 0)
