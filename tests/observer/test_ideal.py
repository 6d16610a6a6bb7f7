"""The ideal view: the eye's own rays, the screen aperture, and pixel alignment with the
predicted view (a tiny bright cube lands on the same pixel in both at h = 1)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer import EyeCamera, predict_views
from lfsim.observer.ideal import eye_rays, ideal_views, screen_mask
from lfsim.observer.quality import perceived_views

from .test_perceived_quality import ci_display


def test_screen_mask_matches_the_predictor_aperture(backend_name, small):
    """Pixels whose ray meets the screen rectangle are exactly those the predictor lights
    (white images on a display whose lobe leaves no gaps)."""
    display = ci_display()
    for eye, covered in [((0.0, 0.1, 1.5), True), ((-0.3, 0.1, 2.0), True),
                         ((0.5, -0.2, 0.9), False)]:
        cam = EyeCamera(eye, resolution=(40, 24), fov_x_deg=75.0)
        white = predict_views(display, np.ones((display.projector_count, 2, 2, 3)), [cam])[0]
        lit, mask = white[..., 0] > 0, screen_mask(cam, display.screen_size)
        assert 0.2 < mask.mean() < 1.0                      # both inside and outside pixels
        assert not np.any(lit & ~mask)                      # no light from outside the screen
        # from the side, part of the screen is beyond the projector row's reach
        assert np.array_equal(lit, mask) == covered


def test_eye_rays_are_the_cameras_rays(backend_name):
    from lfsim import backend

    m = backend.array_module()
    cams = [EyeCamera((x, 0.1, 1.5), resolution=(8, 5), fov_x_deg=60.0) for x in (-0.2, 0.3)]
    rays, views = eye_rays(cams, (1.6, 0.9), m)
    d = np.stack([np.asarray(rays.direction[a]) for a in range(3)], -1)
    o = np.stack([np.asarray(rays.origin[a]) for a in range(3)], -1)
    ref = np.concatenate([c.ray_directions((1.6, 0.9)).reshape(-1, 3) for c in cams])
    assert np.allclose(d, ref, atol=1e-6)
    assert np.allclose(o[:40], cams[0].position) and np.allclose(o[40:], cams[1].position)
    assert [v.origin for v in views] == [c.position for c in cams]
    assert rays.footprint.slope == pytest.approx(2 * np.tan(np.radians(30)) / 8)
    with pytest.raises(LfsimError, match="share resolution and fov"):
        eye_rays([cams[0], EyeCamera((0, 0, 2), resolution=(8, 5))], (1.6, 0.9), m)


# -- pixel alignment with a tiny bright cube --------------------------------------------------
@pytest.fixture(scope="module")
def cube_store(backend_name, tmp_path_factory):
    """A 32^3 volume, zero but for a 3-voxel cube off-centre and in front of the screen plane."""
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    root = tmp_path_factory.mktemp("cube")
    vol = np.zeros((32, 32, 32), np.uint8)
    vol[25:28, 19:22, 8:11] = 255                     # (z, y, x): left, above centre, near the eye
    np.save(root / "cube.npy", vol)
    preprocess(NpySource(root / "cube.npy"), root / "store", BuildParams(brick=16, empty_below=1),
               progress=False)
    return root / "store"


def _centroid(img):
    v = img.sum(axis=-1)
    w = np.where(v >= 0.5 * v.max(), v, 0.0)
    jj, ii = np.indices(v.shape)
    return np.array([(ii * w).sum(), (jj * w).sum()]) / w.sum()


@pytest.mark.parametrize("h, aligned", [(1.0, True), (0.0, False)])
def test_bright_cube_lands_on_the_same_pixel(cube_store, h, aligned):
    """At h = 1 every eye at V's height and distance sees the cube where the ideal view has it
    (within a third of a pixel); at h = 0 (one perspective from V) an eye 0.4 m to the side does
    not: the check can fail."""
    from lfsim.display_model.lightfield import LightFieldRenderer
    from lfsim.renderer.tf.transfer_function import TransferFunction

    display = dataclasses.replace(ci_display(), h=h)
    with LightFieldRenderer(cube_store, display, TransferFunction.preset("moderately_opaque"),
                            resolution=(160, 90)) as lf:
        images = lf.converge().images
        eyes = [tuple(display.observer), tuple(display.observer + [0.4, 0.0, 0.0])]
        cams = [EyeCamera(e, resolution=(96, 54), fov_x_deg=70.0) for e in eyes]
        ideal = ideal_views(lf.renderer, cams, display.screen_size)
    seen = perceived_views(display, images, cams)
    assert ideal.max() > 0.5 and seen.max() > 0.5
    err = [np.abs(_centroid(s) - _centroid(i)).max() for s, i in zip(seen, ideal)]
    assert err[0] < 0.34                                  # at V itself both agree for any h
    assert (err[1] < 0.34) == aligned, err
    if not aligned:
        assert err[1] > 1.0
