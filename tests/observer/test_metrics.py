"""PSNR / SSIM / FLIP on images with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer.metrics import flip, psnr, ssim


def test_psnr_known_value():
    ref = np.zeros((8, 8, 3))
    ref[0, 0] = 2.0
    test = ref + 0.02                      # MSE 4e-4, range 2 -> 10 log10(4 / 4e-4) = 40 dB
    assert psnr(test, ref) == pytest.approx(40.0)
    assert psnr(ref, ref) == float("inf")
    assert psnr(test, ref, data_range=0.2) == pytest.approx(20.0)


def test_ssim_and_flip_order_degradations():
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:64, 0:64] / 64.0
    ref = np.stack([x, y, 0.5 * (x + y)], -1)
    mild = ref + rng.normal(0, 0.01, ref.shape)
    bad = ref + rng.normal(0, 0.1, ref.shape)
    assert ssim(ref, ref) == pytest.approx(1.0)
    assert 1.0 > ssim(mild, ref) > ssim(bad, ref)
    assert flip(ref, ref) == pytest.approx(0.0, abs=1e-6)
    assert 0 < flip(np.clip(mild, 0, None), ref) < flip(np.clip(bad, 0, None), ref)


def test_metric_input_checks():
    with pytest.raises(LfsimError, match="shape"):
        psnr(np.zeros((4, 4)), np.zeros((4, 5)))
    with pytest.raises(LfsimError, match="NaN"):
        ssim(np.full((8, 8), np.nan), np.zeros((8, 8)))
    with pytest.raises(LfsimError, match="data_range"):
        psnr(np.ones((4, 4)), np.zeros((4, 4)))
