"""The screen enforces the display's field of view (SPEC §1): a screen point emits only within
+-FOV/2 of its normal, in the analytic and the Mitsuba path alike; beyond, the eye sees the dark
screen (plus the room's ambient reflection where configured)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.observer import EyeCamera, predict_view
from lfsim.observer.scene import build_scene, render_eye_view


def _eye(angle_deg: float, dist: float = 2.0):
    a = math.radians(angle_deg)
    return (dist * math.sin(a), 0.0, dist * math.cos(a))


def _emission_angle(cam, d):
    """Horizontal angle (deg) between the screen normal and the direction from each eye pixel's
    screen point towards the eye, and whether the pixel sees the screen."""
    dirs = cam.ray_directions(d.screen_size)
    eye = np.asarray(cam.position)
    x = eye + dirs * (-eye[2] / dirs[..., 2])[..., None]
    on = (np.abs(x[..., 0]) <= d.screen_width / 2) & (np.abs(x[..., 1]) <= d.screen_height / 2)
    return np.degrees(np.arctan2(eye[0] - x[..., 0], eye[2])), on


def _white(d, res=(4, 2)):
    return np.ones((d.projector_count, res[1], res[0], 3), np.float32)


@pytest.mark.parametrize("preset", ["holovizio72", "unsplit72"])
@pytest.mark.parametrize("angle", [30.0, 40.0, 45.0])
def test_eyes_beyond_the_fov_see_the_dark_screen(backend_name, angle, preset):
    """(unsplit72's row sends beams up to ~34 deg from every screen point: there only the screen's
    cut-off darkens the part beyond 25 deg.)"""
    d = Display.preset(preset)
    cam = EyeCamera(_eye(angle), resolution=(160, 90))
    view = predict_view(d, _white(d), cam)[..., 1]
    alpha, on = _emission_angle(cam, d)
    beyond, within = on & (alpha > 25.0), on & (alpha < 25.0 - 2 * d.angular_accuracy_deg)
    assert beyond.any()
    assert np.all(view[beyond] == 0)                      # exactly dark, not a lobe tail
    if within.any():                                      # 30 and 40 deg: part of the screen lit
        assert view[within].min() > 0.1 * predict_view(d, _white(d), EyeCamera(
            (0.0, 0.0, 2.0), resolution=(16, 9)))[..., 1].max()
    # the room: beyond the FOV only the screen's ambient reflection remains
    lit = predict_view(d, _white(d), cam, ambient=0.5, ambient_reflectance=0.1)[..., 1]
    np.testing.assert_allclose(lit[beyond], 0.05, rtol=1e-6)


def test_lit_fraction_falls_with_the_angle(backend_name):
    """The lit part of the screen is the part that sees the eye within +-25 deg (from the
    geometry, here), for the split and the unsplit row alike."""
    for d in (Display.preset(), Display.preset("unsplit72")):
        _lit_part_is_the_fov_part(d)


def _lit_part_is_the_fov_part(d):
    for angle in (30.0, 40.0, 45.0):
        cam = EyeCamera(_eye(angle), resolution=(160, 90))
        view = predict_view(d, _white(d), cam)[..., 1]
        alpha, on = _emission_angle(cam, d)
        lit = (view[on] > 0).mean()
        assert lit == pytest.approx((alpha[on] <= 25.0).mean(), abs=0.03), angle


@pytest.mark.parametrize("angle", [30.0, 45.0])
def test_mitsuba_enforces_the_fov_too(mitsuba, angle):
    d = Display.preset()
    cam = EyeCamera(_eye(angle), resolution=(48, 27))
    imgs = _white(d)
    m = render_eye_view(build_scene(d, imgs, cam))[..., 1]
    a = predict_view(d, imgs, cam)[..., 1]
    alpha, on = _emission_angle(cam, d)
    beyond = on & (alpha > 25.0)
    assert beyond.any() and np.all(m[beyond] == 0)
    assert np.allclose(m, a, rtol=2e-3, atol=1e-4 * a.max() + 1e-9)
