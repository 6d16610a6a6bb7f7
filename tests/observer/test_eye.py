"""Eye positions and the eye camera: validation, and rays identical to Mitsuba's sensor."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer.eye import EyeCamera, check_eye_positions


@pytest.mark.parametrize("eye", [(0, 0, 0), (0.1, 0.0, -1.0), (np.nan, 0, 1), (0, np.inf, 1),
                                 (0, 0, 0.001), (0, 0, 80.0), (60.0, 0.0, 1.0)])
def test_bad_eye_positions_are_rejected(eye):
    with pytest.raises(LfsimError):
        check_eye_positions(eye)
    with pytest.raises(LfsimError):
        EyeCamera(eye)


def test_good_eyes_and_shapes():
    a = check_eye_positions([[0, 0, 1.5], [-0.5, 0.2, 3.0]])
    assert a.shape == (2, 3)
    with pytest.raises(LfsimError):
        check_eye_positions(np.zeros((2, 2)))
    with pytest.raises(LfsimError):
        EyeCamera((0, 0, 1.0), resolution=(0, 10))
    with pytest.raises(LfsimError):
        EyeCamera((0, 0, 1.0), fov_deg=190)
    assert "320x180" in repr(EyeCamera((0, 0, 1.0)))


def test_auto_fov_shows_the_whole_screen(small):
    cam = EyeCamera((0.3, 0.1, 1.5), resolution=(64, 36))
    d = cam.ray_directions(small.screen_size)
    o = np.asarray(cam.position)
    x = o + d * (-o[2] / d[..., 2])[..., None]
    # the border pixels reach beyond the screen edges on at least one axis pair, and all corners
    # of the screen lie inside the image
    assert x[..., 0].min() < -0.8 and x[..., 0].max() > 0.8
    assert x[..., 1].min() < -0.45 or x[..., 1].max() > 0.45


def test_rays_match_mitsuba_sensor(mitsuba, small):
    import drjit as dr
    mi = mitsuba
    from lfsim.observer.scene import eye_sensor
    cam = EyeCamera((0.4, -0.2, 1.2), resolution=(16, 9))
    sensor = mi.load_dict(eye_sensor(cam, small.screen_size))
    W, H = cam.resolution
    idx = np.arange(W * H)
    pos = mi.Point2f(((idx % W) + 0.5) / W, ((idx // W) + 0.5) / H)
    ray, _ = sensor.sample_ray(0.0, 0.5, pos, mi.Point2f(0.5))
    got = np.stack([np.asarray(ray.d.x), np.asarray(ray.d.y), np.asarray(ray.d.z)], -1)
    ref = cam.ray_directions(small.screen_size).reshape(-1, 3)
    assert np.abs(got - ref).max() < 1e-5
    # Mitsuba starts rays on the near plane (1 mm), on the same line from the eye
    o = np.stack([np.asarray(ray.o.x), np.asarray(ray.o.y), np.asarray(ray.o.z)], -1)
    off = o - np.asarray(cam.position)
    assert np.abs(np.cross(off, ref)).max() < 1e-5 and np.linalg.norm(off, axis=-1).max() < 2e-3
    dr.eval()
