"""The one camera interface (:mod:`lfsim.camera`): both cameras' rays against a pinhole built here
from first principles, the FOV axis measured on the generated rays, project ∘ generate = identity,
and the deprecated ``fov_deg`` keyword (vertical on PinholeCamera, horizontal on EyeCamera).

The independent construction: a pinhole at ``o`` looking at ``t`` with world up ``+y`` has
``forward = (t - o)/|t - o|``, ``right = forward × up`` normalised, ``up' = right × forward``.
An image plane at distance 1 spans ``[-tan(fov_x/2), tan(fov_x/2)]`` across its W columns, so the
centre of column ``i`` sits at ``x = tan(fov_x/2) (2 (i + 1/2) / W - 1)`` (row ``j`` from the top
at ``y = tan(fov_y/2) (1 - 2 (j + 1/2) / H)``); the ray is ``x right + y up' + forward``,
normalised.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from lfsim.camera import Camera, project_points
from lfsim.errors import LfsimError
from lfsim.observer import EyeCamera
from lfsim.renderer import PinholeCamera

SCREEN = (0.8, 0.45)


def pinhole_by_hand(o, t, fov_x_deg, W, H) -> np.ndarray:
    """``(H, W, 3)`` unit rays of an ideal pinhole (module docstring), no lfsim code."""
    o, t = np.asarray(o, float), np.asarray(t, float)
    f = (t - o) / np.linalg.norm(t - o)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    tx = math.tan(math.radians(fov_x_deg) / 2)
    ty = tx * H / W                                        # square pixels
    out = np.empty((H, W, 3))
    for j in range(H):
        for i in range(W):
            x = tx * (2 * (i + 0.5) / W - 1)
            y = ty * (1 - 2 * (j + 0.5) / H)
            d = x * r + y * u + f
            out[j, i] = d / np.linalg.norm(d)
    return out


def cameras(fov_x_deg, W, H, o=(0.2, 0.1, 1.5), t=(0.05, -0.02, 0.0)):
    """Both camera types with the same pose and horizontal FOV."""
    return [PinholeCamera(o, t, (0, 1, 0), width=W, height=H, fov_x_deg=fov_x_deg),
            EyeCamera(o, resolution=(W, H), fov_x_deg=fov_x_deg, target=t)]


def device_directions(cam, m) -> np.ndarray:
    rays = cam.generate_rays(m)
    W, H = cam.resolution
    return np.stack([np.asarray(rays.direction[a]) for a in range(3)], -1).reshape(H, W, 3)


@pytest.mark.parametrize("cam", cameras(47.0, 13, 7), ids=["pinhole", "eye"])
def test_rays_match_a_pinhole_built_by_hand(cam, m):
    assert isinstance(cam, Camera)
    ref = pinhole_by_hand(cam.position, cam.target, 47.0, 13, 7)
    assert np.abs(cam.directions_numpy() - ref).max() < 1e-12
    assert np.abs(device_directions(cam, m) - ref).max() < 2e-6          # float32 on the device
    rays = cam.generate_rays(m)
    assert np.allclose(np.stack([np.asarray(rays.origin[a]) for a in range(3)], -1),
                       cam.position, atol=1e-6)
    assert rays.width == 13
    # the footprint: one pixel's width per metre of ray, 2 tan(fov_x/2) / W
    assert rays.footprint.slope == pytest.approx(2 * math.tan(math.radians(47.0) / 2) / 13)


@pytest.mark.parametrize("kind", ["pinhole", "eye"])
def test_fov_x_is_the_angle_between_the_left_and_right_image_edges(kind, m):
    """fov_x_deg = 60 at 16:9: the image's left and right edges lie at ±30° from the axis,
    measured on the rays (an edge is half a pixel beyond the outermost pixel centres), and the
    top and bottom edges at ±atan(tan 30° · 9/16)."""
    W, H = 32, 18
    cam = dict(zip(["pinhole", "eye"], cameras(60.0, W, H, o=(0, 0, 2), t=(0, 0, 0))))[kind]
    d = device_directions(cam, m).astype(np.float64)
    # direction tangents along right and up, camera axis along -z here
    ax, ay = d[..., 0] / -d[..., 2], d[..., 1] / -d[..., 2]
    pitch = (ax[0, 1:] - ax[0, :-1]).mean()                  # equal steps on the image plane
    left, right = ax[0, 0] - pitch / 2, ax[0, -1] + pitch / 2
    assert math.degrees(math.atan(right)) == pytest.approx(30.0, abs=1e-4)
    assert math.degrees(math.atan(left)) == pytest.approx(-30.0, abs=1e-4)
    top = ay[0, 0] + pitch / 2
    assert top == pytest.approx(math.tan(math.radians(30)) * 9 / 16, rel=1e-5)
    assert cam.fov_x_deg == pytest.approx(60.0)
    assert cam.fov_y_deg == pytest.approx(2 * math.degrees(math.atan(math.tan(math.radians(30))
                                                                       * 9 / 16)))


@pytest.mark.parametrize("cam", cameras(70.0, 11, 6), ids=["pinhole", "eye"])
def test_project_inverts_generate_on_pixel_centres(cam):
    W, H = cam.resolution
    points = np.asarray(cam.position) + 2.5 * cam.directions_numpy()
    uv = cam.project(points)
    j, i = np.mgrid[0:H, 0:W]
    assert np.abs(uv - np.stack([i + 0.5, j + 0.5], -1)).max() < 1e-9
    # behind the camera: not projected
    behind = np.asarray(cam.position) - cam.basis()[2]
    assert np.isnan(project_points(cam, behind)).all()


def test_the_deprecated_fov_keyword_names_its_axis_and_gives_the_same_rays(m):
    with pytest.warns(DeprecationWarning, match="vertical"):
        old_p = PinholeCamera(fov_deg=40.0, width=16, height=9)
    new_p = PinholeCamera(fov_y_deg=40.0, width=16, height=9)
    with pytest.warns(DeprecationWarning, match="horizontal"):
        old_e = EyeCamera((0.1, 0.0, 1.8), resolution=(16, 9), fov_deg=40.0)
    new_e = EyeCamera((0.1, 0.0, 1.8), resolution=(16, 9), fov_x_deg=40.0)
    for old, new in ((old_p, new_p), (old_e, new_e)):
        assert old == new
        assert np.array_equal(device_directions(old, m), device_directions(new, m))
        assert np.array_equal(old.directions_numpy(), new.directions_numpy())
    # the same number means a different axis on the two: that is why the names changed
    assert new_p.fov_y_deg == new_e.fov_x_deg == 40.0
    assert new_p.fov_x_deg > 40.0 > new_e.fov_y_deg
    with warnings.catch_warnings():
        warnings.simplefilter("error")                       # the new names never warn
        PinholeCamera(fov_x_deg=50.0), EyeCamera((0, 0, 2), fov_y_deg=20.0)


def test_bad_fov_keywords_are_one_line_errors(m):
    with pytest.raises(LfsimError, match="exactly one"):
        PinholeCamera(fov_x_deg=40.0, fov_y_deg=30.0)
    with pytest.raises(LfsimError, match=r"\(0, 180\)"):
        PinholeCamera(fov_y_deg=180.0)
    with pytest.raises(LfsimError, match="fov_x_deg only"):
        EyeCamera((0, 0, 2), fov_x_deg=40.0, fov_deg=40.0)
    auto = EyeCamera((0, 0, 2))                               # automatic FOV: resolve first
    with pytest.raises(LfsimError, match="resolved"):
        auto.generate_rays(m)
    fixed = auto.resolved(SCREEN)
    assert fixed.fov_x_deg == pytest.approx(auto.auto_fov_deg(SCREEN))
    assert np.array_equal(fixed.directions_numpy(), auto.ray_directions(SCREEN))
