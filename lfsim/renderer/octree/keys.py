"""The octree node key: one uint32 naming a node by its level and brick-grid cell (the one place
that knows the bit layout).

::

    bit   31 ... 27 | 26 ... 18 | 17 ... 9 | 8 ... 0
          level     | z         | y        | x

``key = level << 27 | z << 18 | y << 9 | x``: ``(z, y, x)`` is the node's cell in the brick grid of
its own level (level 0 the finest; the root is ``(levels - 1, 0, 0, 0)``). So 9 bits per axis (at
most 512 bricks along an axis at level 0) and 5 bits of level (32 levels). Keys sort by level
first, then ``z``, ``y``, ``x``; ``0xFFFFFFFF`` (level 31, every coordinate 511) is never a real
node and serves as the ``NONE`` sentinel of :mod:`.spatial_index`.

:func:`pack_keys` and :func:`unpack_keys` work on NumPy arrays (or Python ints) and on Dr.Jit
``UInt32`` arrays alike; the Dr.Jit forms take their array type from their inputs (inside kernels,
e.g. the walker's node boxes).
"""

from __future__ import annotations

import drjit as dr
import numpy as np

COORD_BITS = 9                                    # bits per brick-grid coordinate
X_SHIFT, Y_SHIFT, Z_SHIFT, LEVEL_SHIFT = 0, COORD_BITS, 2 * COORD_BITS, 3 * COORD_BITS
COORD_MASK = (1 << COORD_BITS) - 1                # one coordinate field, shifted down
MAX_CELLS = 1 << COORD_BITS                       # bricks along an axis a key can name
MAX_LEVELS = 1 << (32 - LEVEL_SHIFT)              # levels a key can name


def pack_keys(level, z, y, x):
    """Packed keys of nodes ``(level, z, y, x)`` (arrays of equal shape, or scalars).

    NumPy (or Python) inputs give a NumPy ``uint32`` array; if any input is a Dr.Jit array, the
    result is that backend's ``UInt32``. Coordinates must be below :data:`MAX_CELLS` and levels
    below :data:`MAX_LEVELS` (not checked: this runs per tree depth).
    """
    parts = (level, z, y, x)
    like = next((p for p in parts if dr.is_array_v(p)), None)
    if like is None:
        level, z, y, x = (np.asarray(p, np.uint32) for p in parts)
    else:
        level, z, y, x = (dr.uint32_array_t(type(like))(p) for p in parts)
    return (level << LEVEL_SHIFT) | (z << Z_SHIFT) | (y << Y_SHIFT) | x


def unpack_keys(keys) -> tuple:
    """``(level, z, y, x)`` of packed keys: NumPy ``uint32`` arrays, or Dr.Jit ``UInt32`` arrays
    of the backend of ``keys``."""
    if dr.is_array_v(keys):
        mask = COORD_MASK
    else:
        keys, mask = np.asarray(keys, np.uint32), np.uint32(COORD_MASK)
    return (keys >> LEVEL_SHIFT, (keys >> Z_SHIFT) & mask, (keys >> Y_SHIFT) & mask, keys & mask)
