"""The Mitsuba scene: off-axis projectors land where the display model says; the all-projector
integrator agrees with Mitsuba's stock ``direct`` integrator; ambient light; the pupil."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.errors import LfsimError
from lfsim.observer import Diffuser, EyeCamera
from lfsim.observer.analytic import predict_view
from lfsim.observer.metrics import psnr
from lfsim.observer.scene import build_scene, physical_frame, render_eye_view

from ._patterns import gradient_images


def _emitter_hits(mi, scene, display, k, i, j):
    """(uv, irradiance) the k-th (physical) projector emitter delivers at pixel (i, j)'s unfolded
    point, taken to the hardware's frame (reflected across the mirror for a folded projector)."""
    import drjit as dr
    p = display.projectors[k]
    u = p.unfolded_point(i, j).reshape(-1, 3)
    pts = (physical_frame(p) @ np.c_[u, np.ones(len(u))].T).T[:, :3]
    si = dr.zeros(mi.SurfaceInteraction3f, len(pts))
    si.p = mi.Point3f(pts.T.astype(np.float32))
    em = scene.emitters()[k]
    ds, spec = em.sample_direction(si, mi.Point2f(0.5))
    uv = np.stack([np.asarray(ds.uv.x), np.asarray(ds.uv.y)], -1)
    irr = np.stack([np.asarray(c) for c in (spec.x, spec.y, spec.z)], -1) * np.abs(
        np.asarray(ds.d.z))[:, None]
    return uv, irr


@pytest.mark.parametrize("preset,mirrors", [
    ("small", False), ("small", True), pytest.param("holovizio72", False, marks=pytest.mark.slow),
    pytest.param("unsplit72", False, marks=pytest.mark.slow)])
def test_projector_pixels_land_on_pixel_to_screen(mitsuba, preset, mirrors):
    """Each projector's pixel (i, j) is met at its unfolded point (in the hardware's frame), with
    the pixel's value as irradiance (the sheared off-axis frustum of scene.py)."""
    d = Display.preset(preset)
    if mirrors:
        cfg = d.to_dict()
        cfg["projectors"].update(mirrors=True, spacing=0.3)
        d = Display.from_dict(cfg)
        assert any(p.mirrored for p in d.projectors)
    nx, ny = d.projector_resolution
    imgs = gradient_images(d)
    scene = build_scene(d, imgs, EyeCamera((0.0, 0.0, 1.5), resolution=(4, 4)))
    i = np.array([0, nx // 3, nx - 1, 5])
    j = np.array([0, ny // 2, ny - 1, ny - 3])
    for k in sorted({0, d.projector_count // 2, d.projector_count - 1}):
        uv, irr = _emitter_hits(mitsuba, scene, d, k, i, j)
        assert np.abs(uv - np.stack([(i + 0.5) / nx, (j + 0.5) / ny], -1)).max() < 2e-6
        assert np.allclose(irr, imgs[k][j, i], rtol=3e-4, atol=1e-6)


def test_all_projectors_matches_stock_direct(mitsuba, small, small_images):
    """Same scene, stock 'direct' at 512 spp (one random projector per sample) vs ours at 1 spp:
    per-pixel z-scores within 5 sigma and the image means within 1 %."""
    cam = EyeCamera((0.15, 0.1, 1.5), resolution=(24, 14))
    scene = build_scene(small, small_images, cam)
    ours = render_eye_view(scene)
    direct = mitsuba.load_dict({"type": "direct"})
    s = render_eye_view(scene, integrator=direct, spp=512, per_sample=True, seed=3)
    mean, sem = s.mean(axis=2), s.std(axis=2) / np.sqrt(s.shape[2]) + 1e-6
    z = (ours - mean) / sem
    assert np.mean(np.abs(z) < 5) > 0.999, np.abs(z).max()
    assert ours.mean() == pytest.approx(mean.mean(), rel=0.01)
    assert ours.max() > 1.0                          # something is lit


def test_ambient_light(mitsuba, small, small_images):
    cam = EyeCamera((0.0, 0.1, 1.5), resolution=(32, 18), fov_x_deg=80.0)
    dark = render_eye_view(build_scene(small, small_images, cam))
    lit = render_eye_view(build_scene(small, small_images, cam, ambient=0.5,
                                      ambient_reflectance=0.1))
    d = cam.ray_directions(small.screen_size)
    x = np.asarray(cam.position) + d * (-cam.position[2] / d[..., 2])[..., None]
    on_screen = (np.abs(x[..., 0]) < 0.8) & (np.abs(x[..., 1]) < 0.45)
    assert 0 < on_screen.mean() < 1
    assert np.allclose(lit[~on_screen], 0.5)                                # the room
    assert np.allclose(lit[on_screen], dark[on_screen] + 0.05, rtol=1e-5)   # rho * L_a
    with pytest.raises(LfsimError):
        build_scene(small, small_images, cam, ambient=-1.0)


def test_pupil_averages_nearby_pinholes(mitsuba, small):
    """A 4 mm pupil on a flat white light field looks like the pinhole view (within 3 %); the
    lobe is widened to 10 deg so the small display's 8 projectors blend into a flat field."""
    white = np.ones((small.projector_count, 8, 8), np.float32)
    wide = Diffuser(horizontal_fwhm_deg=10.0)
    pin = EyeCamera((0.0, 0.0, 1.5), resolution=(24, 14), fov_x_deg=20.0)
    eye = EyeCamera((0.0, 0.0, 1.5), resolution=(24, 14), fov_x_deg=20.0, pupil_diameter=0.004)
    a = render_eye_view(build_scene(small, white, pin, diffuser=wide))
    b = render_eye_view(build_scene(small, white, eye, diffuser=wide, spp=64), spp=64)
    assert np.abs(b / a - 1).max() < 0.03


def test_bad_images_are_rejected(mitsuba, small):
    cam = EyeCamera((0.0, 0.0, 1.5), resolution=(4, 4))
    with pytest.raises(LfsimError, match="8 projectors"):
        build_scene(small, np.zeros((3, 4, 4)), cam)
    with pytest.raises(LfsimError, match="finite"):
        build_scene(small, np.full((8, 4, 4), np.nan), cam)


# -- side mirrors: Mitsuba's ray tracing against the unfolded analytic model ----------------------
def _split(resolution=(100, 12)):
    d = Display.preset()
    return d, gradient_images(d, resolution=resolution)


@pytest.mark.parametrize("preset", ["holovizio72", "unsplit72"])
def test_mirrors_traced_by_mitsuba_agree_with_the_unfolded_model(mitsuba, preset):
    """Projectors at their physical positions, mirrors as geometry, paths traced by Mitsuba vs the
    analytic virtual row: >= 40 dB on the default display (images reduced to 100x12)."""
    d = Display.preset(preset)
    imgs = gradient_images(d, resolution=(100, 12))
    for eye in [(0.1, 0.05, 2.0), (-0.45, -0.1, 2.6)]:
        cam = EyeCamera(eye, resolution=(96, 54))
        a = predict_view(d, imgs, cam)
        m = render_eye_view(build_scene(d, imgs, cam))
        assert psnr(a, m) >= 40.0, (preset, eye, psnr(a, m))
        assert m.mean() > 0.5 * a.max() / 10                  # lit, not two dark images


def test_hardware_sits_between_the_mirrors(mitsuba):
    d, imgs = _split((8, 2))
    scene = build_scene(d, imgs, EyeCamera((0.0, 0.0, 2.0), resolution=(4, 4)))
    left, right = d.mirror_planes
    import drjit as dr
    si = dr.zeros(mitsuba.SurfaceInteraction3f, 1)
    for k in (0, 35, 71):
        ds, _ = scene.emitters()[k].sample_direction(si, mitsuba.Point2f(0.5))
        np.testing.assert_allclose(np.asarray(ds.p).ravel(), d.projectors[k].physical_position,
                                   atol=1e-6)
        assert left.x < d.projectors[k].physical_position[0] < right.x
    assert "mirrors at x = [-0.8, 0.8]" in str(scene.integrator())


def test_reflected_light_needs_the_mirror_geometry(mitsuba):
    """The integrator accepts a path through a mirror only where Mitsuba's ray really hits that
    mirror: told the planes are at +-0.7 m (where there is no geometry), the reflected parts of the
    images are lost and only the direct ones remain, about half the light."""
    d, imgs = _split()
    cam = EyeCamera((0.0, 0.0, 2.0), resolution=(48, 27))
    full = render_eye_view(build_scene(d, imgs, cam))
    wrong = {"type": "all_projectors", "mirrors": "-0.7, 0.7"}
    direct = render_eye_view(build_scene(d, imgs, cam, integrator=wrong))
    assert 0.3 < direct.sum() / full.sum() < 0.7
    none = render_eye_view(build_scene(d, imgs, cam, integrator={"type": "all_projectors"}))
    assert np.allclose(none, direct, rtol=1e-5, atol=1e-6)
    with pytest.raises(Exception, match="mirrors must be"):
        build_scene(d, imgs, cam, integrator={"type": "all_projectors", "mirrors": "left"})
