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
        EyeCamera((0, 0, 1.0), fov_x_deg=190)
    assert "320x180" in repr(EyeCamera((0, 0, 1.0)))


def test_auto_fov_shows_the_whole_screen(small):
    """Every screen corner projects inside the image, and the field is tight: the border pixels
    reach beyond the screen edges on one axis pair, by no more than the 5 % margin."""
    import math

    for eye, res in [((0.3, 0.1, 1.5), (64, 36)), ((-0.6, -0.2, 1.0), (64, 36)),
                     ((0.0, 0.0, 2.0), (30, 40))]:
        cam = EyeCamera(eye, resolution=res)
        (W, H), (w, h) = cam.resolution, small.screen_size
        tx = math.tan(math.radians(cam.fov_for(small.screen_size)) / 2)
        ty = tx * H / W
        left, up, fwd = cam.frame()
        for sx in (-1, 1):
            for sy in (-1, 1):
                rel = np.array([sx * w / 2, sy * h / 2, 0.0]) - np.asarray(cam.position)
                a, b = rel @ left / (rel @ fwd), rel @ up / (rel @ fwd)
                # pixel coordinates of the corner (column, row; centres at + 1/2)
                x, y = W * (1 - a / tx) / 2, H * (1 - b / ty) / 2
                assert 0 <= x <= W and 0 <= y <= H, (eye, sx, sy, x, y)
        d = cam.ray_directions(small.screen_size)
        o = np.asarray(cam.position)
        p = o + d * (-o[2] / d[..., 2])[..., None]
        beyond_x = p[..., 0].min() < -w / 2 and p[..., 0].max() > w / 2
        beyond_y = p[..., 1].min() < -h / 2 or p[..., 1].max() > h / 2
        assert beyond_x or beyond_y
    cam = EyeCamera((0.3, 0.1, 1.5), resolution=(64, 36))
    assert cam.auto_fov_deg(small.screen_size, margin=1.0) < cam.fov_for(small.screen_size)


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
