"""Perceived quality for CI: the nominal display passes, a mis-calibrated one fails the same check.

The case (``ci_case``, shared with test_zones.py): a real volume (neghip, 66^3), a display of 24
projectors of 128 x 72 px on a line 3 m behind the 1.6 x 0.9 m screen spanning 80 deg, with the
screen's lobe Phi = 1.2 x the projector pitch (so the white view has no gaps: the display is
usable), the virtual observer of the ``small`` preset (V = (0, 0.1, 1.5) m, h = 1) and an eye at V
of 96 x 54 px. Measured (LLVM, 2 cores): nominal PSNR 40.0 dB / SSIM 0.993; the central
projector's image shifted 4 px (10 cm): 32.3 dB / 0.973; 2 px: 34.7 dB / 0.983. The thresholds
(``DEFAULT_THRESHOLDS``: 35 dB, 0.98) leave 5 dB of margin for the nominal display and fail a
shift of 2 px or more. About 15 s (rendering the light field dominates).
"""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.errors import LfsimError
from lfsim.observer import EyeCamera
from lfsim.observer.ideal import ideal_views, screen_mask
from lfsim.observer.quality import (DEFAULT_THRESHOLDS, QualityThresholds, miscalibrate,
                                    perceived_views, quality_check)

from .._images import assert_images_close

CI_PROJECTORS = 24
CI_RESOLUTION = (128, 72)
CI_EYE = (96, 54)


def ci_display() -> Display:
    d = Display.preset("small").to_dict()
    d["screen"].update(fov_deg=80.0, angular_accuracy_deg=1.2 * 80.0 / CI_PROJECTORS)
    d["projectors"].update(count=CI_PROJECTORS, resolution=list(CI_RESOLUTION), distance=3.0)
    # pinned, not inherited from "small": the thresholds were calibrated on this exact layout
    d["projectors"].pop("spacing", None)
    d["observer"].update(height=0.1, distance=1.5)
    d["name"] = "ci24"
    return Display.from_dict(d, "ci24")


@pytest.fixture(scope="session")
def ci_case(backend_name, volumes_dir, tmp_path_factory):
    """``(display, images (N, ny, nx, 4), LightFieldRenderer)`` of neghip on the CI display."""
    from lfsim.display_model.lightfield import LightFieldRenderer
    from lfsim.renderer.tf.transfer_function import TransferFunction
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    out = tmp_path_factory.mktemp("ci") / "neghip"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out,
               BuildParams(brick=16, empty_below=None), progress=False)
    display = ci_display()
    lf = LightFieldRenderer(out, display, TransferFunction.preset("moderately_opaque"))
    images = lf.converge().images
    yield display, images, lf
    lf.close()


@pytest.fixture(scope="module")
def at_v(ci_case):
    display, images, lf = ci_case
    cam = EyeCamera(tuple(display.observer), resolution=CI_EYE)
    return cam, ideal_views(lf.renderer, [cam], display.screen_size)[0]


@pytest.mark.slow
def test_nominal_display_passes_and_miscalibrated_fails(ci_case, at_v):
    display, images, _ = ci_case
    cam, ideal = at_v
    assert ideal.max() > 0.3                                      # the volume is in view
    nominal = quality_check(perceived_views(display, images, [cam])[0], ideal)
    assert nominal.passed, nominal
    assert nominal.psnr > DEFAULT_THRESHOLDS.min_psnr + 3         # a margin, not a coin toss
    centre = CI_PROJECTORS // 2                                   # the one V sees mid-screen
    shifted = miscalibrate(images, display, centre, shift_px=(4, 0))
    bad = quality_check(perceived_views(display, shifted, [cam])[0], ideal)
    assert not bad.passed, bad
    assert bad.psnr < nominal.psnr - 5 and bad.ssim < nominal.ssim
    lifted = miscalibrate(images, display, centre, shift_px=(0, 4))
    assert not quality_check(perceived_views(display, lifted, [cam])[0], ideal).passed


@pytest.mark.slow
def test_gain_normalisation_keeps_the_fall_off_as_error(ci_case, at_v):
    """'gain' keeps the lobe's fall-off over the screen: worse than 'flat', still a real image."""
    display, images, _ = ci_case
    cam, ideal = at_v
    flat = quality_check(perceived_views(display, images, [cam])[0], ideal)
    gain = quality_check(perceived_views(display, images, [cam], normalise="gain")[0], ideal)
    # measured (LLVM): gain 34.0 dB, flat 39.7 dB. > 31 fails a blank view (14.8 dB), the gain
    # view at half or double brightness (20.2 / 16.0 dB) and mirrored (25.6 dB): a real image
    # with the right level, not just "something lit"
    assert 31 < gain.psnr < flat.psnr


def test_flat_normalisation_is_exact_for_uniform_images(backend_name):
    """Uniform projector images c: the perceived view is c wherever light reaches the eye."""
    display = ci_display()
    cam = EyeCamera(tuple(display.observer), resolution=(32, 18))
    c = np.array([0.2, 0.5, 0.9], np.float32)
    images = np.broadcast_to(c, (CI_PROJECTORS, 9, 16, 3))
    seen = perceived_views(display, images, [cam])[0]
    lit = seen.max(axis=-1) > 0
    assert np.array_equal(lit, screen_mask(cam, display.screen_size))   # no gaps on this display
    assert np.allclose(seen[lit], c, rtol=1e-5)


def test_miscalibrate_known_answers(small):
    rng = np.random.default_rng(1)
    images = rng.random((small.projector_count, 48, 64, 3)).astype(np.float32)
    same = miscalibrate(images, small, 3)
    assert_images_close(same, images, atol=1e-5, rtol=1e-5)
    moved = miscalibrate(images, small, 3, shift_px=(2, 1))
    # the image lands 2 px right and 1 px down; the rest of the light field is untouched
    assert_images_close(moved[3, 1:, 2:], images[3, :-1, :-2], atol=1e-6, rtol=1e-5)
    assert np.all(moved[3, 0] == 0) and np.all(moved[3, :, :2] == 0)
    assert np.array_equal(np.delete(moved, 3, 0), np.delete(images, 3, 0))
    flipped = miscalibrate(images, small, 0, rotation_deg=180)
    assert_images_close(flipped[0], images[0, ::-1, ::-1], atol=1e-5, rtol=1e-5)
    with pytest.raises(LfsimError, match="projector"):
        miscalibrate(images, small, 8)


def test_quality_check_thresholds():
    rng = np.random.default_rng(0)
    ref = rng.random((24, 32, 3))
    report = quality_check(ref + 0.001, ref, QualityThresholds(min_psnr=50, min_ssim=0.99))
    assert report.passed and report.psnr == pytest.approx(60, abs=0.1)
    strict = quality_check(ref + 0.001, ref, QualityThresholds(min_psnr=70, min_ssim=0.99))
    assert not strict.passed and "FAIL" in repr(strict)
    assert strict.to_dict()["thresholds"]["min_psnr"] == 70
    with pytest.raises(LfsimError):
        QualityThresholds(min_ssim=2.0)


def test_mitsuba_and_analytic_perceived_views_agree(mitsuba):
    from ._patterns import gradient_images

    display = ci_display()
    cam = EyeCamera(tuple(display.observer), resolution=(32, 18))
    images = gradient_images(display, (32, 18))
    a = perceived_views(display, images, [cam])[0]
    b = perceived_views(display, images, [cam], method="mitsuba")[0]
    assert a.max() > 0.5
    assert_images_close(b, a, atol=1e-2)
