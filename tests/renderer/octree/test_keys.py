"""The node-key bit layout (``level << 27 | z << 18 | y << 9 | x``), on NumPy and Dr.Jit arrays."""

from __future__ import annotations

import drjit as dr
import numpy as np

from lfsim.renderer.octree import keys
from lfsim.renderer.octree.keys import pack_keys, unpack_keys

# (level, z, y, x) and their keys, written out bit by bit:
#   3 → 00011 (bits 31..27), 5 → 000000101 (26..18), 7 → 000000111 (17..9), 9 → 000001001 (8..0)
HAND = [((3, 5, 7, 9), 0b00011_000000101_000000111_000001001),
        ((0, 0, 0, 1), 0x1),
        ((0, 0, 1, 0), 0x200),
        ((0, 1, 0, 0), 0x40000),
        ((1, 0, 0, 0), 0x8000000),
        ((30, 511, 511, 511), 0xF7FFFFFF)]


def test_the_layout_constants_tile_32_bits():
    assert (keys.X_SHIFT, keys.Y_SHIFT, keys.Z_SHIFT, keys.LEVEL_SHIFT) == (0, 9, 18, 27)
    assert keys.COORD_MASK == 0x1FF and keys.MAX_CELLS == 512 and keys.MAX_LEVELS == 32


def test_numpy_pack_matches_hand_computed_keys_and_unpacks_back():
    for (level, z, y, x), key in HAND:
        packed = pack_keys(level, z, y, x)
        assert packed.dtype == np.uint32 and int(packed) == key
        assert tuple(int(v) for v in unpack_keys(np.uint32(key))) == (level, z, y, x)
    cols = np.array([c for c, _ in HAND]).T
    np.testing.assert_array_equal(pack_keys(*cols), [k for _, k in HAND])
    for got, want in zip(unpack_keys([k for _, k in HAND]), cols):
        assert got.dtype == np.uint32
        np.testing.assert_array_equal(got, want)


def test_drjit_pack_and_unpack_agree_with_the_hand_computed_keys(backend_name):
    from lfsim import backend

    m = backend.array_module()
    cols = np.array([c for c, _ in HAND], np.uint32).T
    packed = pack_keys(*(m.UInt32(c) for c in cols))
    assert type(packed) is m.UInt32
    np.testing.assert_array_equal(np.asarray(packed), [k for _, k in HAND])
    parts = unpack_keys(m.UInt32(np.array([k for _, k in HAND], np.uint32)))
    assert all(type(p) is m.UInt32 for p in parts)
    for got, want in zip(parts, cols):
        np.testing.assert_array_equal(np.asarray(got), want)
    # a scalar level beside arrays broadcasts, in the arrays' type
    mixed = pack_keys(3, m.UInt32(5, 6), m.UInt32(7), 9)
    assert type(mixed) is m.UInt32 and dr.width(mixed) == 2
    np.testing.assert_array_equal(np.asarray(mixed), [HAND[0][1], HAND[0][1] + (1 << 18)])
