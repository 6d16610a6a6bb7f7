"""ZoomedSource: tricubic against a per-voxel oracle, seamless regions, detail that keeps empty
space empty."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from lfsim.errors import LfsimError
from lfsim.volume.raw import ArraySource
from lfsim.volume.zoom import ZoomedSource, _detail_gain


def _keys(d):
    """Cubic convolution kernel, a = -0.5, at distance d (in base voxels)."""
    d, a = abs(d), -0.5
    if d <= 1:
        return (a + 2) * d**3 - (a + 3) * d**2 + 1
    return a * d**3 - 5 * a * d**2 + 8 * a * d - 4 * a if d < 2 else 0.0


def _reference(base, k, region):
    """Tricubic zoom of ``region`` (z, y, x slices of the output), one voxel at a time, float64."""
    out = np.zeros(tuple(s.stop - s.start for s in region))
    for idx in np.ndindex(out.shape):
        taps, weights = [], []
        for o, n in zip((s.start + i for s, i in zip(region, idx)), base.shape):
            u = (o + 0.5) / k - 0.5
            i0 = int(np.floor(u))
            taps.append(np.clip(np.arange(i0 - 1, i0 + 3), 0, n - 1))
            weights.append([_keys(u - j) for j in range(i0 - 1, i0 + 3)])
        out[idx] = np.einsum("i,j,k,ijk", *weights, base[np.ix_(*taps)].astype(np.float64))
    return out


def _random_regions(shape, count, rng):
    """Random regions, half of them touching a border."""
    regions = []
    for r in range(count):
        region = []
        for n in shape:
            a, b = sorted(rng.integers(0, n + 1, 2))
            b = max(b, a + 1)
            if r % 2:
                a, b = (0, b) if rng.random() < 0.5 else (a, n)
            region.append(slice(int(a), int(min(b, n))))
        regions.append(tuple(region))
    return regions


@pytest.fixture(scope="module")
def embryo_crop(real_volume):
    """A 24³ uint8 crop across the embryo's edge (both tissue and empty space)."""
    return np.ascontiguousarray(real_volume("embryo")[16:40, 104:128, 96:120])


# -- exact answers ---------------------------------------------------------------------------
def test_factor_one_without_detail_is_the_base(embryo_crop):
    zoom = ZoomedSource(ArraySource(embryo_crop), 1, detail=0)
    assert np.array_equal(zoom.read(slice(0, 24), slice(0, 24), slice(0, 24)), embryo_crop)


def test_geometry_and_description(embryo_crop):
    base = ArraySource(embryo_crop, spacing=(1.0, 2.0, 4.0), name="embryo")
    zoom = ZoomedSource(base, 4, detail=0.2, seed=3)
    assert zoom.shape == (96, 96, 96) and zoom.dtype == np.uint8
    assert zoom.spacing == (0.25, 0.5, 1.0) and zoom.name == "embryo_zoom4"
    assert zoom.describe()["factor"] == 4 and "seed=3" in repr(zoom)


@pytest.mark.parametrize("bad", [dict(factor=0), dict(factor=2.5), dict(detail=-1.0),
                                 dict(detail=float("nan")), dict(tile=4)])
def test_bad_parameters_raise(bad):
    kwargs = {"factor": 2, **bad}
    with pytest.raises(LfsimError):
        ZoomedSource(ArraySource(np.zeros((4, 4, 4), np.uint8)), kwargs.pop("factor"), **kwargs)


# -- tricubic against the per-voxel oracle ------------------------------------------------------
@pytest.mark.parametrize("k", [2, 3, 4])
def test_tricubic_matches_reference_on_random_volume(k):
    base = np.random.default_rng(k).normal(size=(7, 6, 5)).astype(np.float32)
    zoom = ZoomedSource(ArraySource(base), k, detail=0)
    region = tuple(slice(0, n) for n in zoom.shape)
    np.testing.assert_allclose(zoom._render(*region, final=False), _reference(base, k, region),
                               rtol=0, atol=2e-5)


def test_tricubic_matches_reference_on_real_volume(embryo_crop):
    zoom = ZoomedSource(ArraySource(embryo_crop), 4, detail=0)
    for region in _random_regions(zoom.shape, 6, np.random.default_rng(1)):
        region = tuple(slice(s.start, min(s.stop, s.start + 9)) for s in region)  # oracle is slow
        ref = _reference(embryo_crop, 4, region)
        np.testing.assert_allclose(zoom._render(*region, final=False), ref, rtol=0, atol=1e-3)
        # the integer output is the oracle clipped to the base range and rounded
        final = np.rint(np.clip(ref, embryo_crop.min(), embryo_crop.max()))
        assert np.abs(zoom.read(*region).astype(np.float64) - final).max() <= 1


# -- seamless, deterministic -------------------------------------------------------------------
@pytest.mark.parametrize("k, dtype, tile", [(4, "uint8", 64), (3, "int16", 16), (2, "float32", 8)])
def test_regions_are_sub_blocks_of_a_larger_read(embryo_crop, k, dtype, tile):
    base = embryo_crop.astype(dtype) - (300 if dtype == "int16" else 0)  # int16: min < 0
    zoom = ZoomedSource(ArraySource(base), k, detail=0.3, seed=7, tile=tile)
    whole = zoom.read(*(slice(0, n) for n in zoom.shape))
    for region in _random_regions(zoom.shape, 8, np.random.default_rng(k)):
        assert np.array_equal(zoom.read(*region), whole[region]), region


def test_same_seed_same_data_other_seed_differs(embryo_crop):
    region = (slice(30, 70), slice(20, 90), slice(0, 50))
    a = ZoomedSource(ArraySource(embryo_crop), 4, detail=0.2, seed=1).read(*region)
    b = ZoomedSource(ArraySource(embryo_crop), 4, detail=0.2, seed=1).read(*region)
    c = ZoomedSource(ArraySource(embryo_crop), 4, detail=0.2, seed=2).read(*region)
    assert np.array_equal(a, b) and np.count_nonzero(a != c) > a.size // 20


# -- detail ------------------------------------------------------------------------------------
def test_empty_space_stays_empty(embryo_crop):
    """An output voxel whose 5³ base neighbourhood is all zero is exactly zero, with detail on."""
    k = 4
    zoom = ZoomedSource(ArraySource(embryo_crop), k, detail=0.5)
    out = zoom.read(*(slice(0, n) for n in zoom.shape))
    empty = ndimage.maximum_filter(embryo_crop, size=5, mode="nearest") == 0
    empty = empty.repeat(k, 0).repeat(k, 1).repeat(k, 2)
    assert 0.1 < empty.mean() < 0.9  # the crop has both
    assert not out[empty].any()
    assert out[~empty].any()


def test_minimum_stays_minimum_for_signed_data():
    """CT-like: air at -1024 stays exactly -1024; tissue gets detail; range is kept."""
    base = np.full((12, 12, 12), -1024, np.int16)
    base[6:, :, :] = np.random.default_rng(0).integers(-200, 1500, (6, 12, 12))
    zoom = ZoomedSource(ArraySource(base), 4, detail=0.3)
    out = zoom.read(*(slice(0, n) for n in zoom.shape))
    assert out.dtype == np.int16
    assert np.all(out[: 4 * 4] == -1024)  # base z < 4 is more than 2 voxels from tissue
    assert out.min() >= base.min() and out.max() <= base.max()
    assert zoom.stats().vmin == base.min() and zoom.stats().vmax == base.max()


def test_detail_changes_the_volume_within_its_range(embryo_crop):
    region = tuple(slice(0, 96) for _ in range(3))
    plain = ZoomedSource(ArraySource(embryo_crop), 4, detail=0).read(*region).astype(np.float64)
    noisy = ZoomedSource(ArraySource(embryo_crop), 4, detail=0.2).read(*region)
    rel = (noisy - plain)[plain > 50] / plain[plain > 50]
    assert 0.1 < rel.std() < 0.3  # about ±20 % RMS where the value is well above the minimum
    assert noisy.min() >= embryo_crop.min() and noisy.max() <= embryo_crop.max()


@pytest.mark.parametrize("k", [1, 4, 16])
def test_detail_tile_is_band_limited_and_unit_rms(k):
    tile = 32
    noise = (_detail_gain(tile, k, 0.5, seed=0)[:, :tile, :tile].astype(np.float64) - 1) / 0.5
    power = np.abs(np.fft.fftn(noise)) ** 2
    f = np.sqrt(sum(g**2 for g in np.meshgrid(*[np.fft.fftfreq(tile)] * 3, indexing="ij")))
    lo = min(0.5 / k, 0.25)
    assert np.sqrt(np.mean(noise**2)) == pytest.approx(1, rel=1e-5)
    assert power[(f < lo - 1e-9) | (f > 0.5 + 1e-9)].sum() < 1e-8 * power.sum()
