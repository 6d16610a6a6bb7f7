"""s(z) (SPEC §1) and the fractional level of detail derived from it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lfsim.display_model import Display, level_of_detail, spatial_resolution
from lfsim.errors import LfsimError


def test_s_of_z_values():
    d = dataclasses.replace(Display.preset(), angular_accuracy_deg=0.8)   # s0 = 1.5 mm, Phi = 0.8 deg
    z = np.array([-0.5, -0.1, 0.0, 0.1, 0.5])
    s = d.spatial_resolution(z)
    assert s[2] == pytest.approx(0.0015)
    np.testing.assert_allclose(s, s[::-1])                          # same in front and behind
    # 2 tan(0.4 deg) = 0.0139630 m per metre of depth
    assert s[3] == pytest.approx(0.0015 + 0.1 * 0.0139630, rel=1e-5)
    # the resolution halves where 2 |z| tan(Phi/2) = s0
    z2 = 0.0015 / (2 * math.tan(math.radians(0.4)))
    assert d.spatial_resolution(z2) == pytest.approx(0.003)


def test_s_of_z_on_drjit_arrays(backend_name):
    from lfsim import backend
    m = backend.array_module()
    z = np.linspace(-1, 1, 11)
    got = spatial_resolution(m.Float(z), 0.0015, 0.8)
    assert type(got) is m.Float
    np.testing.assert_allclose(got.numpy(), spatial_resolution(z, 0.0015, 0.8), rtol=1e-6)


def test_level_of_detail():
    vox = 0.001
    s = np.array([0.0005, 0.001, 0.002, 0.004, 0.003, 1.0])
    lod = level_of_detail(s, vox)
    np.testing.assert_allclose(lod, [0.0, 0.0, 1.0, 2.0, math.log2(3), math.log2(1000)])
    np.testing.assert_allclose(level_of_detail(s, vox, max_level=3), np.minimum(lod, 3))


def test_level_of_detail_on_drjit_arrays(backend_name):
    from lfsim import backend
    m = backend.array_module()
    s = np.array([0.0005, 0.0015, 0.007, 0.05])
    got = level_of_detail(m.Float(s), 0.001, max_level=4)
    np.testing.assert_allclose(got.numpy(), level_of_detail(s, 0.001, max_level=4), atol=1e-6)


def test_level_of_detail_rejects_bad_voxel_size():
    with pytest.raises(LfsimError, match="voxel_size"):
        level_of_detail(0.002, 0.0)
