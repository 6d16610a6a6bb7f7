"""Input checks of ``lfsim.display_model.resolution`` that the value tests leave open.

Found by mutation testing (``benchmarks/mutation.py``): a check written ``x != 0`` instead of
``x > 0`` passed every test, because only zero was tried. Each parameter documented as "> 0"
is tried here at zero, below zero and at NaN: each must raise ``LfsimError`` naming it, and a
positive value must not.
"""

from __future__ import annotations

import math

import pytest

from lfsim.display_model import level_of_detail, vertical_resolution
from lfsim.errors import LfsimError

NOT_POSITIVE = [0.0, -0.0015, -2.0, math.nan]


@pytest.mark.parametrize("bad", NOT_POSITIVE)
def test_vertical_resolution_rejects_a_pitch_or_distance_not_above_zero(bad):
    with pytest.raises(LfsimError, match="viewing distance"):
        vertical_resolution(0.1, bad, 2.0)
    with pytest.raises(LfsimError, match="viewing distance"):
        vertical_resolution(0.1, 0.0015, bad)
    assert vertical_resolution(0.1, 0.0015, 2.0) == pytest.approx(0.0015 * 1.9 / 2.0)


@pytest.mark.parametrize("bad", NOT_POSITIVE)
def test_level_of_detail_rejects_a_voxel_size_or_target_not_above_zero(bad):
    with pytest.raises(LfsimError, match="voxel_size"):
        level_of_detail(0.004, bad)
    with pytest.raises(LfsimError, match="voxels_per_pixel"):
        level_of_detail(0.004, 0.001, voxels_per_pixel=bad)
    assert level_of_detail(0.004, 0.001, voxels_per_pixel=0.5) == pytest.approx(3.0)
