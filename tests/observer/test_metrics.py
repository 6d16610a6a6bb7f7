"""PSNR / SSIM / FLIP against independent values: the formula, scikit-image with a data range the
test computes, and NVIDIA's flip-evaluator called directly with its documented argument order."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer.metrics import flip, flip_map, pixels_per_degree, psnr, ssim


def _scene(seed=0, shape=(40, 56)):
    """A smooth colour image with some structure (values up to ~2: HDR, peak not 1)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:shape[0], 0:shape[1]] / shape[1]
    img = np.stack([x, y, 0.5 * (x + y)], -1) + 0.3 * np.sin(9 * x)[..., None] ** 2
    img[10:20, 15:30] += rng.random(3)                       # a bright block
    return (2.0 * img / img.max()).astype(np.float64)


def test_psnr_is_the_formula():
    ref = _scene()
    rng = np.random.default_rng(1)
    test = ref + rng.normal(0, 0.03, ref.shape)
    mse = np.mean((test - ref) ** 2)
    assert psnr(test, ref) == pytest.approx(10 * math.log10(ref.max() ** 2 / mse), rel=1e-12)
    assert psnr(test, ref, data_range=0.5) == pytest.approx(10 * math.log10(0.25 / mse), rel=1e-12)
    assert psnr(ref, ref) == float("inf")
    # the range is the reference's: a half-bright test image does not set it
    half = 0.5 * ref
    assert psnr(half, ref) == pytest.approx(
        10 * math.log10(ref.max() ** 2 / np.mean((half - ref) ** 2)), rel=1e-12)


def test_ssim_matches_skimage_with_the_reference_range():
    from skimage.metrics import structural_similarity

    ref = _scene()
    half = 0.5 * ref                                         # test peak != reference peak
    data_range = float(ref.max() - 0.0)                      # images are >= 0: range = ref peak
    want = structural_similarity(half, ref, data_range=data_range, channel_axis=-1,
                                 gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert ssim(half, ref) == pytest.approx(want, abs=1e-12)
    # taking the range from the test image instead would score differently: the test can tell
    wrong = structural_similarity(half, ref, data_range=float(half.max()), channel_axis=-1,
                                  gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
    assert abs(want - wrong) > 0.01
    assert ssim(ref, ref) == pytest.approx(1.0)


def test_flip_matches_the_reference_implementation_and_its_argument_order():
    import flip_evaluator

    ref = _scene()
    half = 0.5 * ref
    s = float(ref.max())
    # documented order: evaluate(reference, test, ...); images scaled by the reference's peak
    _, want, _ = flip_evaluator.evaluate((ref / s).astype(np.float32),
                                         (half / s).astype(np.float32), "HDR", inputsRGB=False,
                                         applyMagma=False, parameters={"ppd": 10.0})
    _, swapped, _ = flip_evaluator.evaluate((half / s).astype(np.float32),
                                            (ref / s).astype(np.float32), "HDR", inputsRGB=False,
                                            applyMagma=False, parameters={"ppd": 10.0})
    assert abs(want - swapped) > 0.01                        # asymmetric: a swap is visible
    assert flip(half, ref, ppd=10.0) == pytest.approx(want, abs=1e-5)
    assert flip_map(half, ref, ppd=10.0).shape == ref.shape[:2]
    # and ppd matters: the same pair at FLIP's default 67 ppd scores otherwise
    assert abs(flip(half, ref, ppd=67.0) - want) > 1e-3
    assert flip(ref, ref) == pytest.approx(0.0, abs=1e-6)


def test_pixels_per_degree_is_flips_viewing_condition_formula():
    """An eye at distance d from a screen of width w, centred, with a horizontal field of view
    that spans W pixels: the screen covers r = W (w / 2d) / tan(fov / 2) of them, and FLIP's own
    viewing-condition parameter ``vc = [d, r, w]`` gives ppd = d r / w pi / 180."""
    import flip_evaluator

    d, w, W, fov = 2.0, 1.6, 48, 46.0
    r = W * (w / (2 * d)) / math.tan(math.radians(fov) / 2)
    img = np.full((4, 4, 3), 0.5, np.float32)
    _, _, params = flip_evaluator.evaluate(img, img, "HDR", inputsRGB=False, applyMagma=False,
                                           parameters={"vc": [d, r, w]})
    assert pixels_per_degree(W, fov) == pytest.approx(params["ppd"], rel=1e-6)   # FLIP: float32
    assert pixels_per_degree(W, fov) == pytest.approx(d * r / w * math.pi / 180, rel=1e-12)
    with pytest.raises(LfsimError, match="pixels per degree"):
        pixels_per_degree(48, 180.0)


def test_metric_input_checks():
    with pytest.raises(LfsimError, match="shape"):
        psnr(np.zeros((4, 4)), np.zeros((4, 5)))
    with pytest.raises(LfsimError, match="NaN"):
        ssim(np.full((8, 8), np.nan), np.zeros((8, 8)))
    with pytest.raises(LfsimError, match="data_range"):
        psnr(np.ones((4, 4)), np.zeros((4, 4)))
    with pytest.raises(LfsimError, match="pixels per degree"):
        flip(np.ones((4, 4, 3)), np.ones((4, 4, 3)), ppd=0.0)
    with pytest.raises(LfsimError, match="at least 7x7"):
        ssim(np.ones((6, 9, 3)), np.ones((6, 9, 3)))
