"""Image-comparison metrics for predicted eye views: PSNR, SSIM, FLIP.

All take ``(H, W)`` or ``(H, W, C)`` arrays, the test image first and the reference second, and a
``data_range`` (default: the reference's peak, so linear radiance images need no scaling). SSIM is
scikit-image's (``channel_axis`` for colour, Gaussian-weighted as in Wang et al. 2004); FLIP is
NVIDIA's ``flip-evaluator`` (HDR mode on linear images), imported lazily, called as its
documentation orders the arguments: ``evaluate(reference, test, "HDR")``.

FLIP's spatial filters depend on how many image pixels one degree of visual angle covers
(``ppd``); :func:`pixels_per_degree` gives it for an eye image, so a 48-pixel-wide eye is not
judged as if it were a 4K monitor at arm's length (FLIP's default, 67 ppd).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import LfsimError


def _pair(test, reference) -> tuple[np.ndarray, np.ndarray]:
    t, r = np.asarray(test, dtype=np.float64), np.asarray(reference, dtype=np.float64)
    if t.shape != r.shape:
        raise LfsimError(f"images to compare differ in shape: {t.shape} vs {r.shape}")
    if t.ndim not in (2, 3) or t.size == 0:
        raise LfsimError(f"images must be (H, W) or (H, W, C) (got shape {t.shape})")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(r))):
        raise LfsimError("images to compare contain NaN or infinite values")
    return t, r


def _range(r: np.ndarray, data_range: float | None) -> float:
    peak = float(np.abs(r).max()) if data_range is None else float(data_range)
    if not peak > 0:
        raise LfsimError("data_range must be > 0 (the reference image is all zero; give one)")
    return peak


def psnr(test, reference, data_range: float | None = None) -> float:
    """Peak signal-to-noise ratio in dB, ``10 log10(range^2 / MSE)``; ``inf`` if identical."""
    t, r = _pair(test, reference)
    mse = float(np.mean((t - r) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(_range(r, data_range) ** 2 / mse)


def ssim(test, reference, data_range: float | None = None) -> float:
    """Mean structural similarity (scikit-image, Gaussian window sigma 1.5), in [-1, 1]."""
    from skimage.metrics import structural_similarity

    t, r = _pair(test, reference)
    if min(t.shape[:2]) < 7:
        raise LfsimError(f"SSIM needs images of at least 7x7 pixels (its window; got "
                         f"{t.shape[1]}x{t.shape[0]}, the screen's box in the eye image); use a "
                         "larger eye resolution or a narrower field of view")
    kw = {"channel_axis": -1} if t.ndim == 3 else {}
    return float(structural_similarity(t, r, data_range=_range(r, data_range),
                                       gaussian_weights=True, sigma=1.5,
                                       use_sample_covariance=False, **kw))


#: FLIP's own default: a 0.7 m wide 4K monitor seen from 0.7 m
FLIP_DEFAULT_PPD = 67.0


def pixels_per_degree(width_px: int, fov_deg: float) -> float:
    """Pixels per degree of visual angle at the centre of a pinhole image ``width_px`` wide with
    horizontal field of view ``fov_deg`` (degrees).

    The focal length is ``f = (W / 2) / tan(fov / 2)`` pixels; one degree at the image centre
    covers ``f tan(1 deg) ~ f pi / 180`` pixels. This is FLIP's ``ppd = d (r / w) pi / 180`` with
    the image plane as the monitor: at distance ``d = f`` a monitor ``w = 2 f tan(fov / 2)`` wide
    holds ``r = W`` pixels. (For an eye at distance ``d`` from a screen of width ``w`` that spans
    ``r`` of its pixels, the same number.)
    """
    if not (width_px >= 1 and 0 < fov_deg < 180):
        raise LfsimError(f"pixels per degree needs width >= 1 px and fov in (0, 180) deg "
                         f"(got {width_px!r}, {fov_deg!r})")
    return float(width_px / 2 / math.tan(math.radians(fov_deg) / 2) * math.pi / 180)


def flip_map(test, reference, data_range: float | None = None,
             ppd: float = FLIP_DEFAULT_PPD) -> np.ndarray:
    """Per-pixel HDR-FLIP error ``(H, W)`` of linear RGB ``(H, W, 3)`` images, both divided by
    ``data_range`` first (default the reference's peak); ``ppd`` is pixels per degree
    (:func:`pixels_per_degree` for an eye image)."""
    try:
        import flip_evaluator
    except ImportError:
        raise LfsimError("FLIP needs the flip-evaluator package: pip install flip-evaluator") from None
    t, r = _pair(test, reference)
    if t.ndim != 3 or t.shape[-1] != 3:
        raise LfsimError(f"FLIP compares RGB images (H, W, 3) (got shape {t.shape})")
    s = _range(r, data_range)
    if not (math.isfinite(ppd) and ppd > 0):
        raise LfsimError(f"FLIP needs pixels per degree > 0 (got {ppd!r})")
    err, _, _ = flip_evaluator.evaluate(np.clip(r / s, 0, None).astype(np.float32),
                                        np.clip(t / s, 0, None).astype(np.float32), "HDR",
                                        inputsRGB=False, applyMagma=False,
                                        parameters={"ppd": float(ppd)})
    return np.asarray(err, np.float32).reshape(t.shape[:2])


def flip(test, reference, data_range: float | None = None, ppd: float = FLIP_DEFAULT_PPD) -> float:
    """Mean HDR-FLIP error (0 identical, larger worse): the mean of :func:`flip_map`."""
    return float(flip_map(test, reference, data_range, ppd).mean())
