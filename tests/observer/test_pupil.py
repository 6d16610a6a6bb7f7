"""The thin-lens eye built from pinholes: the circle of confusion of a point off the focus plane
against ``A |1/f - 1/d|`` computed here, the pinhole limit, the interocular pair and the acuity
image size."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer.eye import Eye, EyeCamera, EyePair, eye_views, pupil_disc

SCREEN = (1.6, 0.9)


def splat_points(cameras, points):
    """An independent pinhole renderer of bright points: each point ``(3,)`` m lands, with unit
    weight split bilinearly, at its perspective projection into every camera, ``(K, H, W, 1)``."""
    out = []
    for cam in cameras:
        left, up, fwd = cam.frame()
        (W, H) = cam.resolution
        tx = math.tan(math.radians(cam.fov_for(SCREEN)) / 2)
        ty = tx * H / W
        img = np.zeros((H, W, 1))
        for q in np.atleast_2d(points):
            rel = np.asarray(q) - np.asarray(cam.position)
            a, b = rel @ left / (rel @ fwd), rel @ up / (rel @ fwd)
            x, y = W * (1 - a / tx) / 2 - 0.5, H * (1 - b / ty) / 2 - 0.5
            i, j = int(np.floor(x)), int(np.floor(y))
            fx, fy = x - i, y - j
            for di, dj, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                              (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
                img[j + dj, i + di, 0] += w
        out.append(img)
    return np.stack(out)


def moments(img):
    """Centroid ``(x, y)`` and standard deviations along x and y (pixels) of a 2-D blob."""
    w = img[..., 0]
    jj, ii = np.indices(w.shape)
    cx, cy = (ii * w).sum() / w.sum(), (jj * w).sum() / w.sum()
    sx = math.sqrt((((ii - cx) ** 2) * w).sum() / w.sum())
    sy = math.sqrt((((jj - cy) ** 2) * w).sum() / w.sum())
    return np.array([cx, cy]), sx, sy


@pytest.mark.parametrize("eye_z, focus, point, pupil, fov", [
    (1.0, 0.5, (0.0, 0.0, 0.0), 0.004, 4.0),        # focused in front, point on the screen
    (1.0, "screen", (0.0, 0.0, 0.4), 0.004, 4.0),   # focused on the screen, point in front
    (1.0, -0.3, (0.0, 0.0, 0.3), 0.006, 4.0),       # focused behind, point in front
    (1.0, 0.5, (0.35, -0.2, 0.0), 0.02, 70.0),      # far off the axis, wide field
])
def test_circle_of_confusion(eye_z, focus, point, pupil, fov):
    """A point at axial distance d blurs into a uniform disc of angular diameter
    c = A |1/f - 1/d| (tangent units): its standard deviation along each image axis is c/4
    (a uniform disc of radius R has variance R^2 / 4 per axis), centred on the point's pinhole
    image, with nothing outside the disc."""
    W = 240 if fov < 10 else 400
    eye = Eye((0.0, 0.0, eye_z), resolution=(W, W), fov_x_deg=fov, pupil_diameter=pupil,
              focus=focus, samples=64)
    z_f = 0.0 if focus == "screen" else focus
    f, d = eye_z - z_f, eye_z - point[2]                           # axial distances (on axis)
    c_px = pupil * abs(1 / f - 1 / d) * W / (2 * math.tan(math.radians(fov) / 2))
    assert c_px > 5.0                                               # a blur worth measuring
    img = eye.view(lambda cams: splat_points(cams, point), SCREEN)
    centre, sx, sy = moments(img)
    pin_centre, _, _ = moments(splat_points([eye.camera], point)[0])
    assert np.abs(centre - pin_centre).max() < 0.05 * c_px
    # the disc's variance, plus at most 1/4 px^2 each from the bilinear splat and the bilinear
    # translation of the pinhole images
    for s in (sx, sy):
        assert -0.03 * (c_px / 4) ** 2 < s ** 2 - (c_px / 4) ** 2 < 0.5, (s, c_px / 4)
    jj, ii = np.nonzero(img[..., 0] > 1e-9)
    # the disc, widened by the two bilinear footprints
    assert np.hypot(ii - centre[0], jj - centre[1]).max() < c_px / 2 + 3.0
    assert img.sum() == pytest.approx(1.0, rel=1e-6)                # blur moves light, keeps it
    assert eye.circle_of_confusion(d) * W / (2 * math.tan(math.radians(fov) / 2)) \
        == pytest.approx(c_px)


def test_in_focus_points_stay_sharp():
    """Points on the focus plane, at the centre and near the image edge, stay within a pixel."""
    eye = Eye((0.1, 0.05, 1.2), resolution=(200, 120), fov_x_deg=60.0, pupil_diameter=0.008,
              focus="screen")
    left, up, fwd = eye.camera.frame()
    f = eye.focus_distance()
    for a, b in ((0.0, 0.0), (0.5, -0.25)):                        # tangents along left, up
        q = np.asarray(eye.position) + f * (fwd + a * left + b * up)
        c_pin, _, _ = moments(splat_points([eye.camera], q)[0])
        c_eye, sx, sy = moments(eye.view(lambda cams, q=q: splat_points(cams, q), SCREEN))
        assert np.abs(c_eye - c_pin).max() < 0.05 and max(sx, sy) < 0.6


def test_pinhole_limit_and_batches():
    eye = Eye((0.2, 0.0, 1.5), resolution=(32, 18), pupil_diameter=0.0)
    assert eye.cameras(SCREEN) == [eye.camera]
    point = (0.05, 0.02, 0.1)
    assert np.array_equal(eye.view(lambda c: splat_points(c, point), SCREEN),
                          splat_points([eye.camera], point)[0].astype(np.float32))
    a = Eye((0.0, 0.0, 1.5), resolution=(32, 18), fov_x_deg=50.0)
    b = Eye((0.3, 0.0, 2.0), resolution=(32, 18), fov_x_deg=50.0)
    both = eye_views([a, b], lambda c: splat_points(c, point), SCREEN)
    assert np.allclose(both[1], b.view(lambda c: splat_points(c, point), SCREEN), atol=1e-6)
    with pytest.raises(LfsimError, match="one per camera"):
        a.view(lambda c: splat_points(c[:1], point), SCREEN)


def test_pupil_disc_is_equal_area():
    p = pupil_disc(400)
    r = np.hypot(p[:, 0], p[:, 1])
    assert r.max() < 1.0
    assert np.mean(p[:, 0] ** 2) == pytest.approx(0.25, rel=0.02)  # uniform disc: R^2 / 4
    for rho in (0.3, 0.6, 0.9):                                     # area fraction inside rho
        assert np.mean(r < rho) == pytest.approx(rho ** 2, abs=0.01)


def test_eye_pair():
    pair = EyePair((0.2, 0.1, 1.6), eye={"resolution": (32, 18)})
    left, right = pair.eyes(SCREEN)
    l, r = np.asarray(left.position), np.asarray(right.position)
    assert np.linalg.norm(l - r) == pytest.approx(0.063)
    assert np.allclose((l + r) / 2, (0.2, 0.1, 1.6))
    assert l[0] < r[0] and l[1] == r[1] == 0.1                      # horizontal, left is -x
    # the interocular axis is perpendicular to the line of sight to the target
    assert abs(np.dot(l - r, np.asarray(left.target) - (l + r) / 2)) < 1e-12
    assert left.fov_x_deg == right.fov_x_deg is not None and left.target == right.target
    # one FOV, wide enough for both eyes
    for e in (left, right):
        assert left.fov_x_deg >= e.camera.auto_fov_deg(SCREEN) - 1e-9
    with pytest.raises(LfsimError):
        EyePair((0, 0, 1.5), ipd=0.0)


def test_acuity_image_size():
    """One arcminute per pixel at the image centre, and the whole screen in the image."""
    cam = EyeCamera.at_acuity((0.0, 0.0, 2.0), SCREEN)
    W, H = cam.resolution
    d = cam.ray_directions(SCREEN)
    centre = d[H // 2, W // 2]
    for a, b in ((d[H // 2, W // 2 - 1], centre), (d[H // 2 - 1, W // 2], centre)):
        assert math.degrees(math.acos(np.clip(a @ b, -1, 1))) * 60 == pytest.approx(1.0, rel=2e-3)
    assert (W, H) == (2888, 1625)                                   # stated in the docstring
    # the screen fills the image but for the margin: 2 tan(half-angle) / 1 arcmin pixels
    theta = math.radians(1 / 60)
    assert W == math.ceil(2 * 1.05 * 0.8 / 2.0 / theta - 1e-9)
    eye = Eye.at_acuity((0.0, 0.0, 2.0), SCREEN, fov_x_deg=10.0)
    assert eye.resolution[0] == math.ceil(2 * math.tan(math.radians(5)) / theta - 1e-9)
    with pytest.raises(LfsimError):
        EyeCamera.at_acuity((0, 0, 2.0), SCREEN, arcmin_per_pixel=0.0)


def test_bad_eyes_are_rejected():
    for kw in ({"pupil_diameter": -0.001}, {"samples": 0}, {"focus": "near"},
               {"focus": 2.0}, {"focus": float("nan")}):
        with pytest.raises(LfsimError):
            Eye((0.0, 0.0, 1.5), **kw)


def test_with_the_analytic_predictor(backend_name):
    """The eye over a real per-pinhole predictor: a bright square drawn by every projector on the
    screen, the eye (1.5 m away) focused 1 m in front of it (f = 0.5 m). Blur is a convolution,
    so variances add: the eye's image has the pinhole's variance plus the disc's (c/4)^2 per
    axis, c = A |1/f - 1/d| (9.2 px here)."""
    from lfsim.observer import predict_views

    from .test_perceived_quality import ci_display

    display = ci_display()
    n, (nx, ny) = display.projector_count, (128, 72)
    images = np.zeros((n, ny, nx, 3), np.float32)
    images[:, 34:38, 62:66] = 1.0                                   # 5 cm square at the centre
    W, fov = 120, 4.0
    eye = Eye((0.0, 0.0, 1.5), resolution=(W, W), fov_x_deg=fov, focus=1.0, samples=48)
    c_px = 0.004 * abs(1 / 0.5 - 1 / 1.5) * W / (2 * math.tan(math.radians(fov) / 2))
    render = lambda cams: predict_views(display, images, cams)[..., :1]
    _, px, py = moments(render([eye.camera])[0])
    centre, sx, sy = moments(eye.view(render, SCREEN))
    assert abs(centre[0] - (W - 1) / 2) < 0.5 and abs(centre[1] - (W - 1) / 2) < 0.5
    for s, p in ((sx, px), (sy, py)):
        assert -0.05 * (c_px / 4) ** 2 < s ** 2 - p ** 2 - (c_px / 4) ** 2 < 0.35, (s, p, c_px)
    sharp = Eye.from_camera(eye.camera, focus="screen", samples=48).view(render, SCREEN)
    assert moments(sharp)[1] == pytest.approx(px, abs=0.1)         # in focus: no blur
