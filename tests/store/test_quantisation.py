"""The 8-bit brick encoding (SPEC §5) against its formula, for bricks whose range the test fixes.

The expected values are computed here from the synthetic data and the SPEC, not from the store's
``offset``/``scale``: a brick whose voxels (apron included) span exactly ``[a, b]`` must encode
``v`` as the code ``q = round((v − a) · 255 / (b − a))`` and decode to ``a + q (b − a) / 255``; the
codes 0 and 255 both occur, and the decoding error is at most half a step, ``(b − a) / 510``.
A store with a different step (``span / 254``: codes stop at 254, steps 0.4 % larger) or offset
fails every one of these. Stores are built with the public ``preprocess`` / ``BrickStore``.
"""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.store.bricking import EMPTY, STORED
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import ArraySource

A, B = -3.5, 1234.75          # the range every brick of the float volume spans exactly
BRICK, SHAPE = 8, (16, 16, 16)
# float32 arithmetic on values of magnitude ≤ |B|: a few ulps of 1234.75 (1.2e-4 each)
FLOAT_TOL = 8 * np.spacing(np.float32(B))


def _volume(dtype, lo, hi, seed):
    """Uniform values in [lo, hi] with both ends present in the interior of every brick, so every
    brick's window (interior + apron) spans exactly [lo, hi]."""
    rng = np.random.default_rng(seed)
    v = rng.uniform(lo, hi, SHAPE)
    if np.dtype(dtype).kind in "iu":
        v = np.rint(v)
    for z in range(0, SHAPE[0], BRICK):
        for y in range(0, SHAPE[1], BRICK):
            for x in range(0, SHAPE[2], BRICK):
                v[z + 2, y + 3, x + 4], v[z + 5, y + 4, x + 3] = lo, hi
    return v.astype(dtype)


def _level0(tmp_path, vol, name):
    """Build a store of ``vol``; return (store, decoded level 0, raw codes of every level-0 brick)."""
    preprocess(ArraySource(vol, name=name), tmp_path / f"{name}.lfs", BuildParams(brick=BRICK))
    store = BrickStore(tmp_path / f"{name}.lfs")
    grid = np.argwhere(np.ones(store.layout.grid(0), bool))
    return store, store.assemble_level(0).astype(np.float64), store.read_bricks(0, grid)


@pytest.fixture(scope="module")
def float_store(tmp_path_factory):
    vol = _volume(np.float32, A, B, seed=5)
    return (vol, *_level0(tmp_path_factory.mktemp("q"), vol, "float_range"))


def test_decoded_values_follow_the_formula(float_store):
    vol, _, decoded, _ = float_store
    v = vol.astype(np.float64)
    t = (v - A) * 255 / (B - A)
    q = np.rint(t)
    want = A + q * (B - A) / 255
    tie = np.abs(t - np.floor(t) - 0.5) < 1e-3        # float32 and float64 may round these apart
    assert tie.mean() < 0.01
    np.testing.assert_allclose(decoded[~tie], want[~tie], rtol=0, atol=FLOAT_TOL)
    assert np.abs(decoded[tie] - want[tie]).max() <= (B - A) / 255 + FLOAT_TOL


def test_error_is_at_most_half_a_step_of_span_over_255(float_store):
    vol, _, decoded, _ = float_store
    err = np.abs(decoded - vol.astype(np.float64))
    half_step = (B - A) / 510
    assert err.max() <= half_step + FLOAT_TOL
    # uniform data fills the error range: a step of span/254 would push the max past half_step
    assert err.max() > 0.99 * half_step


def test_codes_span_0_to_255(float_store):
    _, _, _, codes = float_store
    for brick in codes:                                # every brick spans [A, B] exactly
        assert brick.min() == 0 and brick.max() == 255
        assert len(np.unique(brick)) > 200            # the codes between are used too


def test_range_ends_decode_exactly(float_store):
    vol, _, decoded, _ = float_store
    np.testing.assert_allclose(decoded[vol == np.float32(A)], A, atol=FLOAT_TOL)
    np.testing.assert_allclose(decoded[vol == np.float32(B)], B, atol=FLOAT_TOL)


def test_integer_data_follows_the_same_formula(tmp_path):
    """int16 with a span of 3000 (> 255 steps): lossy, same formula with integer ends."""
    lo, hi = -1000, 2000
    vol = _volume(np.int16, lo, hi, seed=6)
    _, decoded, codes = _level0(tmp_path, vol, "int_range")
    q = np.rint((vol.astype(np.float64) - lo) * 255 / (hi - lo))
    t = (vol.astype(np.float64) - lo) * 255 / (hi - lo)
    ok = np.abs(t - np.floor(t) - 0.5) > 1e-3
    np.testing.assert_allclose(decoded[ok], (lo + q * (hi - lo) / 255)[ok], atol=1e-3)
    assert np.abs(decoded - vol).max() <= (hi - lo) / 510 + 1e-3
    assert all(b.max() == 255 and b.min() == 0 for b in codes)


def test_small_integer_range_is_lossless(tmp_path):
    """uint16 spanning 200 steps (≤ 255): scale 1, codes v − min, decoded exactly."""
    vol = _volume(np.uint16, 1000, 1200, seed=7)
    _, decoded, codes = _level0(tmp_path, vol, "lossless")
    np.testing.assert_array_equal(decoded, vol.astype(np.float64))
    assert all(b.max() == 200 and b.min() == 0 for b in codes)


# -- the per-brick summary the renderer's culling reads, and the build's error statistics ------
def _windows(vol, B, a, grid):
    """Each brick's window (interior + apron, edge-clamped past the volume), by brick index."""
    full = np.pad(vol, [(a, g * B - n + a) for g, n in zip(grid, vol.shape)], mode="edge")
    P = B + 2 * a
    return {(z, y, x): full[z * B:z * B + P, y * B:y * B + P, x * B:x * B + P]
            for z, y, x in np.ndindex(*grid)}


@pytest.fixture(scope="module")
def signed_store(tmp_path_factory):
    """int16 with negative values (the 16-bit lookup-table path with a non-zero minimum), a shape
    that is no multiple of the brick, and a low corner below ``empty_below`` (EMPTY bricks)."""
    rng = np.random.default_rng(8)
    vol = rng.integers(-1000, 2000, (20, 22, 27)).astype(np.int16)
    vol[:12, :12, :12] = rng.integers(-1000, -900, (12, 12, 12))
    out = tmp_path_factory.mktemp("q") / "signed.lfs"
    preprocess(ArraySource(vol, name="signed"), out, BuildParams(brick=BRICK, empty_below=-800.0))
    return vol, BrickStore(out)


def test_occupancy_and_flags_against_the_voxels(signed_store):
    """Bit b of a brick's occupancy is set iff a voxel of its window falls in bin b of the global
    range (64 equal bins, ends clamped); an EMPTY brick (window max below ``empty_below``) gets
    the bins from its min to its max."""
    vol, store = signed_store
    g0, g1 = float(vol.min()), float(vol.max())
    assert tuple(store.value_range) == (g0, g1)
    lay, lv = store.layout, store.index[0]
    n_empty = 0
    for (z, y, x), w in _windows(vol, lay.brick, lay.apron, lay.grid(0)).items():
        bins = np.clip(((w.astype(np.float64) - g0) * 64 / (g1 - g0)).astype(int), 0, 63)
        if w.max() < -800:
            n_empty += 1
            assert lv.flags[z, y, x] == EMPTY
            want = sum(1 << b for b in range(bins.min(), bins.max() + 1))
        else:
            assert lv.flags[z, y, x] == STORED
            want = sum(1 << int(b) for b in np.unique(bins))
        assert int(lv.occupancy[z, y, x]) == want, (z, y, x)
    assert n_empty >= 1


def test_error_statistics_are_those_of_the_decoded_level(signed_store):
    """The manifest's rms and max error of level 0 are those of the decoded bricks against the
    source, over the voxels inside the volume of every non-empty brick."""
    vol, store = signed_store
    decoded = store.assemble_level(0).astype(np.float64)
    kept = ~np.isnan(decoded)
    err = decoded[kept] - vol[kept]
    q = store.manifest["levels"][0]["quantization_error"]
    assert q["max_abs"] == pytest.approx(np.abs(err).max(), rel=1e-5)
    assert q["rms"] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-5)
    assert 0 < q["rms"] < q["max_abs"] <= 2999 / 510 + 1e-3
