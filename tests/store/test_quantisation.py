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
