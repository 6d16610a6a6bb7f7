"""The analytic predictor: exact answers, a slow NumPy oracle, symmetry, agreement with Mitsuba."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.errors import LfsimError
from lfsim.observer import Diffuser, EyeCamera, predict_views, psnr
from lfsim.observer.analytic import predict_view, reference_pixel
from lfsim.observer.scene import build_scene, render_eye_view

from ._patterns import gradient_images


def _screen_points(cam, display):
    d = cam.ray_directions(display.screen_size)
    o = np.asarray(cam.position)
    return o + d * (-o[2] / d[..., 2])[..., None]


def _check_against_oracle(display, images, cam, n=60):
    img = predict_view(display, images, cam)
    x = _screen_points(cam, display)
    H, W = img.shape[:2]
    rng = np.random.default_rng(0)
    for py, px in zip(rng.integers(0, H, n), rng.integers(0, W, n)):
        p = x[py, px]
        if abs(p[0]) > 0.8 or abs(p[1]) > 0.45:
            assert np.all(img[py, px] == 0)
            continue
        ref = reference_pixel(display, images, cam.position, p)
        assert np.allclose(img[py, px], ref, rtol=2e-3, atol=1e-6 * max(ref.max(), 1e-3))


def test_matches_slow_oracle(backend_name, small, small_images):
    """Window search + bilinear gathers vs a NumPy sum over all projectors, pixel by pixel."""
    _check_against_oracle(small, small_images, EyeCamera((-0.2, 0.15, 1.3), resolution=(40, 24)))


def test_matches_slow_oracle_on_the_split_display(backend_name):
    """The virtual-row search vs the oracle's fold of every screen point into every projector."""
    d = Display.preset()
    imgs = gradient_images(d, resolution=(100, 12))
    for eye in [(0.05, 0.1, 2.0), (-0.3, -0.1, 2.8)]:
        _check_against_oracle(d, imgs, EyeCamera(eye, resolution=(64, 36)), n=40)


@pytest.mark.parametrize("k", [0, 3, 7])
def test_eye_in_line_with_a_beam_sees_that_projectors_pixel(mitsuba, small, small_images, k):
    """Eye on the continuation of projector k's beam through pixel (i, j): with a box lobe
    narrower than the projector pitch it sees exactly img_k[j, i] * tau / (w_h w_v) sec^4."""
    i, j = 20, 30
    p = small.projectors[k]
    x = p.pixel_to_screen(i, j)
    beam = p.beam(i, j)
    eye = x + beam * (1.5 / beam[2])
    diff = Diffuser(horizontal_fwhm_deg=2.0, vertical_fwhm_deg=60.0, profile="box",
                    transmittance=0.8)
    cam = EyeCamera(tuple(eye), resolution=(5, 5), fov_x_deg=1.0, target=tuple(x))
    # box widths in slope units, from the degrees by hand: 2 tan(1 deg), 2 tan(30 deg)
    w_h, w_v = 2 * np.tan(np.pi / 180), 2 * np.tan(np.pi / 6)
    d_out = eye - x
    sec2 = 1 + (d_out[0] ** 2 + d_out[1] ** 2) / d_out[2] ** 2
    expect = small_images[k, j, i] * 0.8 / (w_h * w_v) * sec2 ** 2
    a = predict_view(small, small_images, cam, diffuser=diff)[2, 2]
    m = render_eye_view(build_scene(small, small_images, cam, diffuser=diff))[2, 2]
    assert np.allclose(a, expect, rtol=1e-4)
    assert np.allclose(m, expect, rtol=1e-3)
    # a neighbour's pixel colour (blue channel = projector id) is not in it
    assert np.isclose(a[2] / a[0], small_images[k, j, i, 2] / small_images[k, j, i, 0], rtol=1e-4)


def test_single_projector_reproduces_its_image(backend_name):
    """One projector, a box lobe wide enough that the eye sees the whole screen through it: the
    view divided by the (known) lobe value is the projector image resampled at the screen points."""
    d = Display.from_dict({"name": "one", "screen": {"width": 1.6, "height": 0.9,
                           "pixel_size": 0.0015, "fov_deg": 50.0, "angular_accuracy_deg": 0.8},
                           "projectors": {"count": 1, "resolution": [32, 18], "distance": 2.0},
                           "observer": {"height": 0.0, "distance": 2.0}})
    imgs = gradient_images(d)
    diff = Diffuser(horizontal_fwhm_deg=150.0, vertical_fwhm_deg=150.0, profile="box")
    cam = EyeCamera((0.0, 0.0, 2.0), resolution=(64, 36), fov_x_deg=40.0)
    view = predict_view(d, imgs, cam, diffuser=diff)
    x = _screen_points(cam, d)
    on = (np.abs(x[..., 0]) < 0.8) & (np.abs(x[..., 1]) < 0.45)
    eye = np.asarray(cam.position)
    d_out = eye - x
    sec2 = 1 + (d_out[..., 0] ** 2 + d_out[..., 1] ** 2) / d_out[..., 2] ** 2
    w_h = w_v = 2 * np.tan(75.0 * np.pi / 180)                      # 150 deg box, by hand
    recovered = view / (sec2[..., None] ** 2 / (w_h * w_v))
    i, j = d.projectors[0].screen_to_pixel(x)
    # nearest-texel reference where the screen point is at a texel centre's neighbourhood:
    # the ramps are linear in (i, j), so bilinear lookup is exact inside the image
    inner = on & (i > 0) & (i < 31) & (j > 0) & (j < 17)
    assert np.allclose(recovered[inner][:, 0], ((i + 0.5) / 32)[inner], atol=1e-4)
    assert np.allclose(recovered[inner][:, 1], ((j + 0.5) / 18)[inner], atol=1e-4)
    assert np.all(view[~on] == 0)


def test_symmetric_layout_gives_mirror_images(mitsuba, small, small_images):
    """Mirror the eye (x -> -x) and the light field (projector k <-> N-1-k, columns flipped):
    the view is the mirror image, for both predictors."""
    mirrored = small_images[::-1, :, ::-1].copy()
    a_cam = EyeCamera((0.23, 0.1, 1.4), resolution=(32, 18))
    b_cam = EyeCamera((-0.23, 0.1, 1.4), resolution=(32, 18))
    a, b = predict_views(small, small_images, [a_cam, a_cam])[0], predict_view(small, mirrored, b_cam)
    peak = a.max()
    assert np.abs(a - b[:, ::-1]).max() < 1e-4 * peak
    ma = render_eye_view(build_scene(small, small_images, a_cam))
    mb = render_eye_view(build_scene(small, mirrored, b_cam))
    assert np.abs(ma - mb[:, ::-1]).max() < 2e-3 * peak


def test_agrees_with_mitsuba_small_batched(mitsuba, small, small_images):
    cams = [EyeCamera(e, resolution=(64, 36)) for e in
            [(0.0, 0.1, 1.5), (0.4, -0.2, 1.2), (-0.7, 0.3, 2.5)]]
    batch = predict_views(small, small_images, cams)
    for cam, a in zip(cams, batch):
        m = render_eye_view(build_scene(small, small_images, cam))
        assert psnr(a, m) >= 40.0
        assert np.array_equal(a, predict_view(small, small_images, cam))   # batching is exact


@pytest.mark.slow
def test_agrees_with_mitsuba_on_the_default_display(mitsuba):
    d = Display.preset("holovizio72")
    imgs = gradient_images(d, resolution=(200, 150))
    cam = EyeCamera((0.1, 0.05, 2.0), resolution=(96, 54))
    a = predict_view(d, imgs, cam)
    m = render_eye_view(build_scene(d, imgs, cam))
    assert psnr(a, m) >= 40.0


def test_rejects_pupil_and_mixed_resolutions(backend_name, small, small_images):
    with pytest.raises(LfsimError, match="pinhole"):
        predict_views(small, small_images, [EyeCamera((0, 0, 1.0), pupil_diameter=0.004)])
    with pytest.raises(LfsimError, match="resolution"):
        predict_views(small, small_images, [EyeCamera((0, 0, 1.0), resolution=(8, 8)),
                                            EyeCamera((0, 0, 1.0), resolution=(4, 4))])


def test_prepared_images_give_the_same_view(backend_name, small, small_images):
    from lfsim.observer import prepare_images
    cam = EyeCamera((0.1, 0.0, 1.5), resolution=(16, 9))
    up = prepare_images(small_images, small)
    assert "8 x 64x48" in repr(up)
    assert np.array_equal(predict_view(small, up, cam), predict_view(small, small_images, cam))


def _lobe_fwhm_deg(display, diffuser, k=35, z=2.0, span_deg=2.5, step_deg=0.005):
    """Sweep an eye across projector ``k``'s beam through the screen centre (only that projector
    lit, white) and measure the angular FWHM (deg) of the radiance the eye sees there."""
    n = display.projector_count
    ny, nx = 2, 4
    imgs = np.zeros((n, ny, nx, 3), np.float32)
    imgs[k] = 1.0
    x = np.zeros(3)
    theta0 = np.degrees(np.arctan((0.0 - display.projectors[k].position[0])
                                  / (0.0 - display.projectors[k].position[2])))
    angles = theta0 + np.arange(-span_deg, span_deg + step_deg / 2, step_deg)
    cams = [EyeCamera((z * np.tan(np.radians(t)), 0.0, z), resolution=(1, 1), fov_x_deg=0.01,
                      target=tuple(x)) for t in angles]
    L = predict_views(display, imgs, cams, diffuser=diffuser)[:, 0, 0, 0]
    half = L.max() / 2
    above = np.nonzero(L >= half)[0]
    lo, hi = above[0], above[-1]
    # linear interpolation of the two half-maximum crossings
    t_lo = np.interp(half, [L[lo - 1], L[lo]], [angles[lo - 1], angles[lo]])
    t_hi = np.interp(half, [L[hi + 1], L[hi]], [angles[hi + 1], angles[hi]])
    return t_hi - t_lo


def test_physical_lobe_fwhm_is_phi(backend_name):
    """The lobe measured in degrees from rendered radiance is Phi (0.8 deg, the seed's), within
    2 %; a diffuser twice as wide in slope units measures ~1.6 deg and fails the same check."""
    d = Display.preset()
    phi = 0.8
    fwhm = _lobe_fwhm_deg(d, Diffuser.for_display(d))
    assert fwhm == pytest.approx(phi, rel=0.02)
    wide = Diffuser.for_display(d, horizontal_fwhm_deg=np.degrees(2 * np.arctan(2 * np.tan(
        np.radians(phi) / 2))))
    fwhm_wide = _lobe_fwhm_deg(d, wide)
    assert fwhm_wide == pytest.approx(2 * phi, rel=0.02)
    assert fwhm_wide != pytest.approx(phi, rel=0.02)
