"""``lfsim.store.bricking`` unit by unit (SPEC §5), each result against a value computed here.

- ``read_padded`` must equal ``numpy.pad(volume, ..., mode="edge")`` cut at the requested window
  (the docstring's rule: clamp to the edge), reading only in-volume slices;
- the brick grid of a unit is ``(n − 2·apron) / brick`` per axis, for every apron the layout
  allows (``apron = brick/2`` included, where ``n − 2//apron`` and ``n − (2 − apron)`` differ);
- occupancy bit ``b`` is set iff a voxel of the brick's window (interior + apron) falls in bin
  ``b = min(⌊(v − g0) · 64 / (g1 − g0)⌋, 63)``, the bins computed here in exact integer or float64
  arithmetic; an EMPTY brick, whose voxels are not binned, carries every bin from that of its min
  to that of its max (the module docstring's conservative mask), computed here as a Python int;
- a 32-bit integer source is binned like any other (no per-value table: it would have 2³² rows);
- a constant brick has ``scale = 0``, its value as ``offset`` and no codes (the module docstring);
- ``downsample2`` of signed 8-bit data is the 2×2×2 mean (edge-replicated), computed in float64;
- the error statistics are those of the decoded bricks, ``offset + q · scale`` on the valid interior
  voxels, against the source voxels, summed by NumPy here.
"""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.store.bricking import CONSTANT, EMPTY, OCCUPANCY_BINS, STORED, downsample2, encode_unit, read_padded
from lfsim.store.layout import OctreeLayout


def _layout(brick, apron):
    return OctreeLayout(shape=(64, 64, 64), brick=brick, apron=apron, unit=4)


def _bricks(nb):
    return [(z, y, x) for z in range(nb[0]) for y in range(nb[1]) for x in range(nb[2])]


def _window(lay, z, y, x):
    """Slices of brick (z, y, x)'s interior + apron in the unit's region."""
    B, P = lay.brick, lay.padded
    return slice(z * B, z * B + P), slice(y * B, y * B + P), slice(x * B, x * B + P)


def _mask(bins) -> int:
    return sum(1 << int(b) for b in set(bins))


# -- read_padded ---------------------------------------------------------------------------------
@pytest.mark.parametrize("start, size", [
    ((0, 0, 0), (5, 6, 7)),             # the whole volume
    ((1, 2, 3), (3, 2, 4)),             # inside, end short of the border
    ((3, 0, 1), (4, 4, 4)),             # past the far z edge
    ((-2, -3, -1), (4, 5, 3)),          # before the near edges
    ((-2, 4, 5), (9, 4, 4)),            # past both z edges, far y and x
])
def test_read_padded_is_the_edge_clamped_window(start, size):
    vol = np.arange(5 * 6 * 7, dtype=np.float32).reshape(5, 6, 7) ** 1.5
    calls = []

    def read(*sl):
        calls.append(sl)
        for s, n in zip(sl, vol.shape):
            assert 0 <= s.start <= s.stop <= n, f"read outside the volume: {sl}"
        return vol[sl]

    m = max(size)                                   # ≥ any overhang of these windows
    want = np.pad(vol, m, mode="edge")[tuple(slice(s + m, s + m + w) for s, w in zip(start, size))]
    got = read_padded(read, vol.shape, start, size)
    assert got.shape == tuple(size)
    np.testing.assert_array_equal(got, want)
    assert len(calls) == 1


# -- brick grid ------------------------------------------------------------------------------------
@pytest.mark.parametrize("brick, apron", [(4, 1), (4, 2), (8, 3), (8, 4)])
def test_brick_grid_and_ranges_for_every_apron(brick, apron):
    lay = _layout(brick, apron)
    nb = (2, 3, 2)
    rng = np.random.default_rng(brick * 10 + apron)
    region = rng.uniform(-1, 1, tuple(n * brick + 2 * apron for n in nb)).astype(np.float32)
    enc = encode_unit(region, lay, tuple(n * brick for n in nb), (-1.0, 1.0), None, False)
    for name in ("offset", "scale", "vmin", "vmax", "flags", "occupancy"):
        assert getattr(enc, name).shape == nb, name
    assert enc.q.shape == tuple(n * lay.padded for n in nb)
    for z, y, x in _bricks(nb):
        w = region[_window(lay, z, y, x)]
        assert enc.vmin[z, y, x] == w.min() and enc.vmax[z, y, x] == w.max()
    assert enc.err_count == np.prod(nb) * brick ** 3


# -- occupancy -------------------------------------------------------------------------------------
G0, G1 = 10.0, 138.0            # 64 bins of width 2: the bin of an integer v is (v − 10) // 2


def test_empty_brick_occupancy_spans_its_min_to_max_bins():
    """Every brick is EMPTY (the threshold lies above the volume's max); each brick's mask is the
    run of bins from its window's min to its max, whatever voxels lie between."""
    lay = _layout(4, 1)
    # brick k's window is x columns 4k .. 4k+5: ranges [10, 24], [20, 44], [40, 138], [138, 138]
    cols = np.array([10, 12, 11, 13, 20, 24, 30, 28, 40, 44, 50, 60] + [138] * 6, np.float32)
    region = np.broadcast_to(cols, (6, 6, 18)).copy()
    region[2, 3, 1] = 16                    # interior values between the ends change nothing
    enc = encode_unit(region, lay, (4, 4, 16), (G0, G1), G1 + 1, False)
    assert (enc.flags == EMPTY).all()
    assert not enc.q.any()
    want_runs = [(0, 7), (5, 17), (15, 63), (63, 63)]       # (138 − 10) / 2 = 64 → the last bin
    for k, (lo, hi) in enumerate(want_runs):
        w = region[_window(lay, 0, 0, k)]
        assert tuple(min(int(v - G0) // 2, 63) for v in (w.min(), w.max())) == (lo, hi)
        assert int(enc.occupancy[0, 0, k]) == _mask(range(lo, hi + 1)), f"brick {k}"


def test_stored_brick_occupancy_marks_the_bin_of_each_voxel_float():
    """Float source, global range not starting at 0: a voxel at the centre of bin k sets bit k;
    the global min and max set bits 0 and 63."""
    lay = _layout(4, 1)
    nb = (2, 2, 2)
    g0, g1 = -10.0, 22.0                      # bin width 0.5
    rng = np.random.default_rng(3)
    k = rng.integers(0, OCCUPANCY_BINS, (10, 10, 10))
    region = (g0 + (k + 0.5) * (g1 - g0) / OCCUPANCY_BINS).astype(np.float32)
    region[1, 1, 1], region[8, 8, 8] = g0, g1
    k[1, 1, 1], k[8, 8, 8] = 0, OCCUPANCY_BINS - 1
    enc = encode_unit(region, lay, (8, 8, 8), (g0, g1), None, False)
    assert (enc.flags == STORED).all()
    for z, y, x in _bricks(nb):
        assert int(enc.occupancy[z, y, x]) == _mask(k[_window(lay, z, y, x)].ravel()), (z, y, x)


@pytest.mark.parametrize("dtype, g0, g1", [(np.uint8, 0, 255), (np.uint8, 7, 250),
                                           (np.int16, -32768, 32767), (np.uint16, 100, 60000)])
def test_stored_brick_occupancy_marks_the_bin_of_each_voxel_integer(dtype, g0, g1):
    """Integer source (binned through a table of every value of the dtype): bins in exact integer
    arithmetic, ``(v − g0) · 64 // (g1 − g0)``; the dtype's extreme values, where present, must
    be binned too."""
    lay = _layout(4, 1)
    nb = (2, 2, 2)
    rng = np.random.default_rng(g1)
    region = rng.integers(g0, g1, (10, 10, 10), endpoint=True)
    region[1, 1, 1], region[8, 8, 8] = g0, g1
    region = region.astype(dtype)
    enc = encode_unit(region, lay, (8, 8, 8), (float(g0), float(g1)), None, True)
    v = region.astype(np.int64)
    bins = np.minimum((v - g0) * OCCUPANCY_BINS // (g1 - g0), OCCUPANCY_BINS - 1)
    for z, y, x in _bricks(nb):
        assert int(enc.occupancy[z, y, x]) == _mask(bins[_window(lay, z, y, x)].ravel()), (z, y, x)
    # and the codes decode to the voxels (lossless when a brick spans at most 255 steps)
    for z, y, x in _bricks(nb):
        w = region[_window(lay, z, y, x)].astype(np.float64)
        P = lay.padded
        q = enc.q[z * P:(z + 1) * P, y * P:(y + 1) * P, x * P:(x + 1) * P].astype(np.float64)
        decoded = enc.offset[z, y, x] + q * enc.scale[z, y, x]
        tol = 0 if w.max() - w.min() <= 255 else 0.5 * enc.scale[z, y, x] * (1 + 1e-5)
        assert np.abs(decoded - w).max() <= tol


# -- error statistics --------------------------------------------------------------------------------
@pytest.mark.parametrize("apron", [1, 2])
def test_error_statistics_are_those_of_the_decoded_valid_interior(apron):
    """Sum of squares, count and max of ``decoded − source`` over the interior voxels inside the
    volume (``valid``) of every non-EMPTY brick; the EMPTY slab z = 0 and the clamped voxels past
    ``valid`` do not count."""
    B, a = 4, apron
    lay = _layout(B, a)
    nb = (2, 2, 2)
    rng = np.random.default_rng(11 + a)
    region = rng.uniform(1.0, 2.0, tuple(n * B + 2 * a for n in nb)).astype(np.float32)
    region[:B + 2 * a] = rng.uniform(0.0, 0.5, region[:B + 2 * a].shape)  # z = 0 bricks: below 0.5
    valid = (8, 7, 5)
    enc = encode_unit(region, lay, valid, (0.0, 2.0), 0.5, False)
    assert (enc.flags[0] == EMPTY).all() and (enc.flags[1] == STORED).all()

    P = lay.padded
    errs = []
    for z, y, x in _bricks(nb):
        if enc.flags[z, y, x] == EMPTY:
            continue
        interior = tuple(slice(i * B + a, min(i * B + a + B, v + a)) for i, v in zip((z, y, x), valid))
        q = enc.q[z * P + a:z * P + a + B, y * P + a:y * P + a + B, x * P + a:x * P + a + B]
        decoded = enc.offset[z, y, x] + q.astype(np.float32) * enc.scale[z, y, x]
        src = region[interior]
        errs.append((decoded[:src.shape[0], :src.shape[1], :src.shape[2]] - src).astype(np.float64).ravel())
    err = np.concatenate(errs)
    assert enc.err_count == err.size == 4 * (4 + 3) * (4 + 1)   # z: 4; y: 4 + 3; x: 4 + 1
    np.testing.assert_allclose(enc.err_sq_sum, np.sum(err ** 2), rtol=1e-4)
    np.testing.assert_allclose(enc.err_max, np.abs(err).max(), rtol=1e-5)
    assert 0 < enc.err_max <= 0.5 * enc.scale.max() * (1 + 1e-5)


# -- further cases: 32-bit integers, constant bricks, signed 8-bit down-sampling ----------------------
def test_32bit_integer_occupancy_is_binned_exactly():
    """int32 voxels (beyond any per-value table) at fractions 0.1 … 0.9 of their bin: bit k set iff
    a voxel lies in bin k; the global min and max give bins 0 and 63."""
    lay = _layout(4, 1)
    g0, g1 = -1_000_000, 3_000_000                    # bins 62 500 wide
    rng = np.random.default_rng(32)
    k = rng.integers(0, OCCUPANCY_BINS, (10, 10, 10))
    region = np.rint(g0 + (k + rng.uniform(0.1, 0.9, k.shape)) * 62_500).astype(np.int32)
    region[1, 1, 1], region[8, 8, 8] = g0, g1
    k[1, 1, 1], k[8, 8, 8] = 0, OCCUPANCY_BINS - 1
    enc = encode_unit(region, lay, (8, 8, 8), (float(g0), float(g1)), None, True)
    for z, y, x in _bricks((2, 2, 2)):
        assert int(enc.occupancy[z, y, x]) == _mask(k[_window(lay, z, y, x)].ravel()), (z, y, x)


@pytest.mark.parametrize("dtype, value", [(np.uint8, 37), (np.int16, -5), (np.float32, 2.75)])
def test_constant_bricks_have_scale_zero_and_no_codes(dtype, value):
    lay = _layout(4, 1)
    region = np.full((10, 10, 10), value, dtype)
    integer = np.dtype(dtype).kind in "iu"
    enc = encode_unit(region, lay, (8, 8, 8), (float(value) - 1, float(value) + 1), None, integer)
    assert (enc.flags == CONSTANT).all()
    assert (enc.scale == 0).all() and (enc.offset == np.float32(value)).all()
    assert not enc.q.any()
    assert enc.err_sq_sum == 0 and enc.err_max == 0 and enc.err_count == 8 ** 3


def test_downsample2_of_signed_8bit_is_the_box_mean():
    rng = np.random.default_rng(8)
    data = rng.integers(-128, 128, (5, 4, 7)).astype(np.int8)       # odd z and x: edge voxel repeated
    p = np.pad(data.astype(np.float64), [(0, n % 2) for n in data.shape], mode="edge")
    want = p.reshape(3, 2, 2, 2, 4, 2).mean(axis=(1, 3, 5))
    got = downsample2(data)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, want.astype(np.float32))
