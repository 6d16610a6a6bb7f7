"""Perceived quality: the predicted view of an eye against the ideal view, and a pass/fail check.

Calibrating the predicted view
------------------------------
The predictors return radiance ``L = sum_E img_E * lobe`` (1/sr per unit irradiance), while the
ideal view is in the units of the projector images. :func:`perceived_views` brings the first into
the units of the second by dividing by the eye's *white view*, the prediction for all-ones
projector images (``normalise='flat'``, default): the per-pixel flat field a photometric
calibration of the display would give. It removes the smooth fall-off of the diffuser's lobe over
the screen and the ripple between projectors, so the metrics measure what the display draws where
(view blending, parallax, mis-registration) and where nothing reaches the eye (white view below
``DARK`` of its peak: shown black). ``normalise='gain'`` divides by one number, the median of the
white view over the screen, and keeps fall-off and ripple as error.

The check
---------
:func:`quality_check` passes when PSNR >= ``min_psnr`` and SSIM >= ``min_ssim`` (and, if given,
FLIP <= ``max_flip``). The defaults, :data:`DEFAULT_THRESHOLDS` (35 dB, 0.98), were set from the CI
case of ``tests/observer/test_perceived_quality.py`` (24 projectors of 128 x 72 px, Phi = 1.2 x the
projector pitch, neghip, eye at the virtual observer): the nominal display measures about 40 dB /
0.993; with its central projector's image shifted by 2 px 34.7 dB / 0.983 (fails), by 4 px
(10 cm) 32.3 dB / 0.973. A 5 deg roll of that projector about the screen centre still passes
(36.6 dB): the eye at V sees it only in a band near the centre of the roll.

Mis-calibration
---------------
:func:`miscalibrate` models a projector whose image lands displaced on the screen (a knocked lens
shift, or a roll about the screen centre) while the light field was rendered for the nominal
display. That is the physical case: the hardware moved and the renderer does not know. It is
applied to the images (the light that actually reaches each screen point) and the prediction keeps
the nominal centres of projection (a lens shift moves the image, not the pupil). The reverse, a
light field rendered for a perturbed display shown by nominal hardware (a wrong calibration file),
gives the same mis-registration with the opposite sign.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from .._params import number
from ..errors import LfsimError
from .analytic import ProjectorImages
from .eye import EyeCamera
from .ideal import screen_mask
from .metrics import FLIP_DEFAULT_PPD, flip, pixels_per_degree, psnr, ssim

#: white-view level (fraction of its peak) below which no projector reaches the eye: shown black
DARK = 1e-3
NORMALISE = ("flat", "gain")
METHODS = ("analytic", "mitsuba")


# -- predicted view in image units ---------------------------------------------------------------
def perceived_views(display, images, cameras: Sequence[EyeCamera], *, method: str = "analytic",
                    normalise: str = "flat", diffuser=None, spp: int = 1) -> np.ndarray:
    """The predicted view of each eye in the units of the projector images, ``(K, H, W, 3)``.

    ``images`` are the projector images (``(N, n_y, n_x[, C])``, RGB or premultiplied RGBA over
    black: alpha is dropped), or a :class:`~.analytic.ProjectorImages` already on the device
    (e.g. :meth:`~lfsim.display_model.LightFieldFrame.projector_images`: no read-back, no
    upload); ``method`` picks the analytic predictor or the Mitsuba scene (``spp`` samples per
    pixel); ``normalise`` is explained in the module docstring. Pixels whose ray misses the
    screen are 0.
    """
    if method not in METHODS:
        raise LfsimError(f"method must be one of {', '.join(METHODS)} (got {method!r})")
    if normalise not in NORMALISE:
        raise LfsimError(f"normalise must be one of {', '.join(NORMALISE)} (got {normalise!r})")
    cams = list(cameras)
    if isinstance(images, ProjectorImages):       # already on the device (LightFieldFrame)
        if method == "analytic":
            rgb, white = images, images.white()
        else:                                     # Mitsuba builds its emitters from arrays
            rgb = images.numpy()
            white = np.ones_like(rgb)
    else:
        a = np.asarray(images)
        rgb = a[..., :3] if a.ndim == 4 and a.shape[-1] == 4 else a
        # white at the images' own resolution: Mitsuba's projector emitter takes its aspect
        white = np.ones(np.shape(rgb)[:3] + (3,), np.float32)
    pred = _predict(display, rgb, cams, method, diffuser, spp)
    ref = _predict(display, white, cams, method, diffuser, spp)[..., 1]
    out = np.zeros_like(pred)
    for k, cam in enumerate(cams):
        mask = screen_mask(cam, display.screen_size)
        w = ref[k]
        if normalise == "flat":
            lit = mask & (w > DARK * max(float(w.max()), 1e-30))
            out[k][lit] = pred[k][lit] / w[lit, None]
        elif mask.any() and np.median(w[mask]) > 0:
            out[k][mask] = pred[k][mask] / np.median(w[mask])
    return out


def _predict(display, rgb, cams, method, diffuser, spp) -> np.ndarray:
    if method == "analytic":
        from .analytic import predict_views
        return predict_views(display, rgb, cams, diffuser=diffuser)
    from .scene import build_scene, render_eye_view
    return np.stack([render_eye_view(build_scene(display, rgb, c, diffuser=diffuser, spp=spp),
                                     spp=spp) for c in cams])


def compare_views(predicted, ideal, *, mask=None, with_flip: bool = True,
                  data_range: float | None = None, ppd: float = FLIP_DEFAULT_PPD) -> dict:
    """PSNR (dB), SSIM and (optionally) mean FLIP of ``predicted`` against ``ideal``, both
    ``(H, W, 3)``; ``data_range`` defaults to the ideal's peak (see :mod:`.metrics`), ``ppd`` is
    FLIP's pixels per degree. For an eye image use :func:`eye_metrics`, which sets both the mask
    and ``ppd`` from the camera.

    ``mask`` (``(H, W)`` bool, e.g. :func:`.ideal.screen_mask`) crops both to its bounding box
    first, so the black surround of a distant screen does not inflate the scores: eyes at
    different distances with one field of view are then compared on what the screen shows.
    """
    if mask is not None:
        rows, cols = np.flatnonzero(np.any(mask, axis=1)), np.flatnonzero(np.any(mask, axis=0))
        if rows.size == 0:
            raise LfsimError("the eye does not see the screen (empty mask); aim it at the screen")
        box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        predicted, ideal = np.asarray(predicted)[box], np.asarray(ideal)[box]
    out = {"psnr": psnr(predicted, ideal, data_range), "ssim": ssim(predicted, ideal, data_range)}
    if with_flip:
        out["flip"] = flip(predicted, ideal, data_range, ppd)
    return out


def eye_ppd(camera: EyeCamera, screen_size: tuple[float, float]) -> float:
    """Pixels per degree of ``camera``'s image (its width and field of view on this screen; an
    automatic field of view depends on the eye's distance), :func:`.metrics.pixels_per_degree`."""
    return pixels_per_degree(camera.resolution[0], camera.fov_for(screen_size))


def eye_metrics(predicted, ideal, camera: EyeCamera, screen_size: tuple[float, float], *,
                with_flip: bool = True) -> dict:
    """The metrics of one eye as every caller reports them (``lfsim observe``, zone maps,
    :func:`quality_check` with a camera, the demo): :func:`compare_views` over the bounding box of
    the eye's :func:`.ideal.screen_mask`, FLIP at the eye's own :func:`eye_ppd`. Returns
    ``{'psnr', 'ssim'[, 'flip'], 'flip_ppd', 'resolution'}``."""
    ppd = eye_ppd(camera, screen_size)
    out = compare_views(predicted, ideal, mask=screen_mask(camera, screen_size),
                        with_flip=with_flip, ppd=ppd)
    return {**out, "flip_ppd": ppd, "resolution": list(camera.resolution)}


# -- mis-calibration -----------------------------------------------------------------------------
def miscalibrate(images, display, projector: int, shift_px: tuple[float, float] = (0.0, 0.0),
                 rotation_deg: float = 0.0) -> np.ndarray:
    """The light that reaches the screen when projector ``projector``'s image lands displaced.

    Parameters
    ----------
    images : array, (N, n_y, n_x[, C])
        Projector images rendered for the nominal display.
    display : Display
        The nominal display (its screen size gives the pixel pitch on the screen).
    projector : int
        Index of the displaced projector.
    shift_px : (dx, dy)
        Shift of its image on the screen in its own pixels, ``+x`` right, ``+y`` down (rows).
    rotation_deg : float
        Roll of its image about the screen centre, degrees, counter-clockwise seen by the viewer.

    Returns
    -------
    ndarray
        A copy of ``images`` with that projector's image resampled onto the nominal pixel grid
        (bilinear, edges clamped within the image's footprint, as the predictor reads it); screen
        points its displaced image does not cover receive no light (0).
    """
    from scipy.ndimage import map_coordinates

    stack = np.array(images, dtype=np.float32, copy=True)
    n = display.projector_count
    if not (isinstance(projector, (int, np.integer)) and 0 <= projector < n):
        raise LfsimError(f"projector must be an index in [0, {n - 1}] (got {projector!r})")
    if not (len(shift_px) == 2 and all(math.isfinite(float(s)) for s in shift_px)
            and math.isfinite(float(rotation_deg))):
        raise LfsimError("shift_px must be two finite numbers and rotation_deg a finite number")
    ny, nx = stack.shape[1:3]
    (w, h), c = display.screen_size, math.radians(float(rotation_deg))
    # nominal screen point of each pixel -> point of the displaced image that lands there
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = -w / 2 + (ii + 0.5) * (w / nx) - shift_px[0] * (w / nx)
    y = h / 2 - (jj + 0.5) * (h / ny) + shift_px[1] * (h / ny)
    xs, ys = math.cos(c) * x + math.sin(c) * y, -math.sin(c) * x + math.cos(c) * y
    src_i, src_j = (xs + w / 2) * (nx / w) - 0.5, (h / 2 - ys) * (ny / h) - 0.5
    # round off float noise so a zero shift is the identity; a pixel covers +-1/2 around its centre
    src_i, src_j = np.round(src_i, 6), np.round(src_j, 6)
    covered = (np.abs(src_i - (nx - 1) / 2) <= nx / 2) & (np.abs(src_j - (ny - 1) / 2) <= ny / 2)
    img = stack[projector]
    planes = img[..., None] if img.ndim == 2 else img
    moved = np.stack([map_coordinates(planes[..., ch], [src_j, src_i], order=1, mode="nearest")
                      for ch in range(planes.shape[-1])], axis=-1)
    stack[projector] = np.where(covered[..., None], moved, 0.0).reshape(img.shape)
    return stack


# -- the check -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class QualityThresholds:
    """Pass when ``psnr >= min_psnr`` (dB) and ``ssim >= min_ssim`` and, unless None,
    ``flip <= max_flip``."""

    min_psnr: float = 35.0
    min_ssim: float = 0.98
    max_flip: float | None = None

    def __post_init__(self) -> None:
        number(self.min_psnr, "quality thresholds: min_psnr", unit="dB")
        number(self.min_ssim, "quality thresholds: min_ssim", lo=-1, hi=1)
        if self.max_flip is not None:
            number(self.max_flip, "quality thresholds: max_flip", lo=0, unit="(or None)")


DEFAULT_THRESHOLDS = QualityThresholds()


@dataclass(frozen=True)
class QualityReport:
    """Outcome of :func:`quality_check`: the metrics and the thresholds they were held to."""

    passed: bool
    psnr: float
    ssim: float
    flip: float | None
    thresholds: QualityThresholds

    def to_dict(self) -> dict:
        return {"passed": self.passed, "psnr": self.psnr, "ssim": self.ssim, "flip": self.flip,
                "thresholds": asdict(self.thresholds)}

    def __repr__(self) -> str:
        t = self.thresholds
        fl = "" if self.flip is None else f", FLIP {self.flip:.4f}"
        return (f"QualityReport({'PASS' if self.passed else 'FAIL'}: PSNR {self.psnr:.2f} dB "
                f"(>= {t.min_psnr:g}), SSIM {self.ssim:.4f} (>= {t.min_ssim:g}){fl})")


def quality_check(predicted, ideal, thresholds: QualityThresholds = DEFAULT_THRESHOLDS, *,
                  with_flip: bool = False, camera: EyeCamera | None = None,
                  screen_size: tuple[float, float] | None = None) -> QualityReport:
    """Hold the perceived view ``predicted`` (:func:`perceived_views`) to ``thresholds`` against
    the ideal view (:func:`.ideal.ideal_views`), both ``(H, W, 3)``.

    With the eye's ``camera`` and the display's ``screen_size`` the metrics are exactly those
    ``lfsim observe`` reports (:func:`eye_metrics`: screen-mask box, FLIP at the eye's ppd).
    Without them the whole images are compared (FLIP at 67 ppd), as the default thresholds were
    calibrated (see the module docstring).
    """
    flip_too = with_flip or thresholds.max_flip is not None
    if (camera is None) != (screen_size is None):
        raise LfsimError("quality_check: give both camera and screen_size (or neither)")
    m = (compare_views(predicted, ideal, with_flip=flip_too) if camera is None
         else eye_metrics(predicted, ideal, camera, screen_size, with_flip=flip_too))
    ok = m["psnr"] >= thresholds.min_psnr and m["ssim"] >= thresholds.min_ssim
    if thresholds.max_flip is not None:
        ok = ok and m["flip"] <= thresholds.max_flip
    return QualityReport(bool(ok), float(m["psnr"]), float(m["ssim"]),
                         None if "flip" not in m else float(m["flip"]), thresholds)
