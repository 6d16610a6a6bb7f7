"""``Diffuser.horizontal_reach`` against its docstring, from the profile written out here.

Found by mutation testing (``benchmarks/mutation.py``): the reach (the slope offset the analytic
predictor, ``lfsim.observer.analytic``, gathers projectors within) was never checked, so
swapping the box and Gaussian cases or ``w / 2`` → ``w ** 2`` passed every test.

With ``w = 2 tan(FWHM / 2)`` the lobe's FWHM in slope units (module docstring):

- box: uniform on ``|δ| ≤ w / 2``, so the reach is exactly ``tan(FWHM / 2)``;
- Gaussian: ``p(δ) / p(0) = 2^(−(2δ / w)²)`` (half at ``δ = w / 2``); the docstring promises
  ``< 1e-9`` of the peak beyond the reach, and the reach should not be needlessly wide: at 90 %
  of it the profile is still above ``1e-9`` of the peak.
"""

from __future__ import annotations

import math

import pytest

from lfsim.observer.diffuser import Diffuser


def _gaussian_ratio(delta: float, fwhm_slope: float) -> float:
    return 2.0 ** (-((2.0 * delta / fwhm_slope) ** 2))


@pytest.mark.parametrize("fwhm_deg", [0.8, 6.0, 40.0])
def test_box_reach_is_half_the_slope_width(fwhm_deg):
    d = Diffuser(horizontal_fwhm_deg=fwhm_deg, profile="box")
    assert d.horizontal_reach == pytest.approx(math.tan(math.radians(fwhm_deg) / 2), rel=1e-12)


@pytest.mark.parametrize("fwhm_deg", [0.8, 6.0, 40.0])
def test_gaussian_reach_is_where_the_profile_falls_below_1e_9(fwhm_deg):
    d = Diffuser(horizontal_fwhm_deg=fwhm_deg)
    w = 2.0 * math.tan(math.radians(fwhm_deg) / 2)
    assert _gaussian_ratio(d.horizontal_reach, w) < 1e-9
    assert _gaussian_ratio(0.9 * d.horizontal_reach, w) > 1e-9
