"""s(z) (SPEC §1) and the fractional level of detail derived from it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lfsim.display_model import Display, level_of_detail, spatial_resolution, vertical_resolution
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


# -- the vertical resolution of a horizontal-parallax-only display --------------------------------
@pytest.mark.parametrize("h", [0.0, 0.5, 1.0])
def test_vertical_resolution_is_the_row_spacing_of_eq1_rays(h):
    """Independent check from SPEC §2 Eq. 1 (written out here, not the package's rays): two
    screen points one row apart in one projector column, their Eq. 1 origins ``O`` and rays
    ``O → P``, and the rays' vertical separation where they cross the plane at depth ``z``."""
    d = Display.preset()
    pitch = d.screen_height / d.projector_resolution[1]            # 1.5 mm
    v = np.array([0.1, 0.05, d.observer_distance])                 # V off-centre
    for e in (np.array([-0.9, 0.0, -3.4]), np.array([0.4, 0.0, -3.4])):
        for px, py in ((0.3, 0.2), (-0.7, -0.4)):
            p1, p2 = np.array([px, py, 0.0]), np.array([px, py + pitch, 0.0])

            def origin(p, e=e):
                ox = (1 - h) * v[0] + h * (e[0] + (p[0] - e[0]) / (p[2] - e[2]) * (v[2] - e[2]))
                return np.array([ox, v[1], v[2]])
            for z in (-0.6, -0.2, 0.0, 0.3, 0.6):
                at = [o + (p - o) * (z - o[2]) / (p[2] - o[2]) for o, p in
                      ((origin(p1), p1), (origin(p2), p2))]
                dy = at[1][1] - at[0][1]
                assert dy == pytest.approx(vertical_resolution(z, pitch, v[2]), rel=1e-9)
    # it does not grow like s(z): 1.95 mm against s(z) = 9.9 mm (Φ = 0.8°) at 0.6 m behind
    assert vertical_resolution(-0.6, pitch, 2.0) == pytest.approx(0.0015 * 2.6 / 2.0)
    assert spatial_resolution(-0.6, 0.0015, 0.8) > 5 * vertical_resolution(-0.6, pitch, 2.0)


def test_vertical_resolution_on_drjit_arrays_and_bad_input(backend_name):
    from lfsim import backend
    m = backend.array_module()
    z = np.linspace(-1, 3, 9)
    got = vertical_resolution(m.Float(z), 0.0015, 2.0)
    np.testing.assert_allclose(got.numpy(), vertical_resolution(z, 0.0015, 2.0), atol=1e-9)
    assert vertical_resolution(2.5, 0.0015, 2.0) == 0.0           # behind the observer
    with pytest.raises(LfsimError, match="viewing distance"):
        vertical_resolution(0.0, 0.0015, 0.0)


def test_level_of_detail_target_and_bias():
    """voxels_per_pixel = 2^k is lod_bias = −k; both clamp at level 0."""
    s = np.array([0.001, 0.004, 0.016])
    np.testing.assert_allclose(level_of_detail(s, 0.001, voxels_per_pixel=2.0), [0.0, 1.0, 3.0])
    np.testing.assert_allclose(level_of_detail(s, 0.001, lod_bias=-1.0), [0.0, 1.0, 3.0])
    np.testing.assert_allclose(level_of_detail(s, 0.001, lod_bias=0.5), [0.5, 2.5, 4.5])
    with pytest.raises(LfsimError, match="voxels_per_pixel"):
        level_of_detail(s, 0.001, voxels_per_pixel=0.0)


def test_anisotropic_footprint_takes_the_smaller_size_and_its_box_minimum():
    """Footprint.size is min(s(z), vertical); Footprint.smallest over a box equals a brute-force
    minimum over the box's depths."""
    from lfsim.display_model.lightfield import display_footprint
    d = Display.preset()
    iso, hpo = display_footprint(d), display_footprint(d, "anisotropic")
    assert hpo.vertical == pytest.approx((0.0015, 2.0))
    z = np.linspace(-0.8, 0.8, 33)
    s_h = d.spatial_resolution(z)
    np.testing.assert_allclose(iso.size(0.0, z), s_h)
    np.testing.assert_allclose(hpo.size(0.0, z), np.minimum(s_h, vertical_resolution(z, 0.0015, 2.0)))
    rng = np.random.default_rng(3)
    lo = rng.uniform(-0.8, 0.8, 50)
    hi = lo + rng.uniform(0.0, 0.5, 50)
    for fp in (iso, hpo):
        brute = [fp.size(0.0, np.append(np.linspace(a, b, 2001), np.clip(0.0, a, b))).min()
                 for a, b in zip(lo, hi)]
        np.testing.assert_allclose(fp.smallest(np.zeros(50), lo, hi), brute, rtol=1e-9)
    with pytest.raises(LfsimError, match="level of detail"):
        display_footprint(d, "vertical")
