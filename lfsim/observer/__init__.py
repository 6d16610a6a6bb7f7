"""The observer: what an eye at a given position sees on the display (SPEC §1).

Data flow: projector images + a :class:`~lfsim.display_model.Display` + a :class:`Diffuser`
-> either a Mitsuba scene rendered with the all-projector integrator (:func:`render_eye_view`), or
the analytic predictor in plain Dr.Jit (:func:`predict_views`). Both give linear radiance images
``(H, W, C)`` seen by a pinhole eye (:class:`EyeCamera`) looking at the screen centre.

Then the comparison: :func:`ideal_views` (the volume seen directly from the eye, what a perfect
display shows), :func:`perceived_views` (the prediction in image units), :func:`compare_views` /
:func:`quality_check` (PSNR, SSIM, FLIP and a pass/fail check), :func:`write_error_maps` and
:func:`viewing_zone_map` (metrics over a grid of eye positions); :func:`error_breakdown` (the
error split into geometric, spatial, angular and coverage parts). The eye model: :class:`Eye`
(thin-lens pupil over any per-pinhole predictor), :class:`EyePair`, :meth:`EyeCamera.at_acuity`.
"""

from .diffuser import Diffuser, lobe, slope_density
from .eye import Eye, EyeCamera, EyePair, check_eye_positions, eye_views
from .analytic import ProjectorImages, predict_radiance, predict_view, predict_views, prepare_images
from .metrics import flip, psnr, ssim
from .ideal import eye_rays, ideal_views, screen_mask
from .quality import (QualityReport, QualityThresholds, compare_views, eye_metrics, eye_ppd,
                      miscalibrate, perceived_views, quality_check)
from .error_maps import difference_map, flip_map, write_error_maps
from .zones import ZoneMap, plot_zone_map, viewing_zone_map
from .breakdown import ErrorBreakdown, error_breakdown

__all__ = ["Diffuser", "lobe", "slope_density", "EyeCamera", "check_eye_positions",
           "predict_view", "predict_views", "predict_radiance", "prepare_images", "ProjectorImages", "psnr", "ssim",
           "flip", "build_scene", "render_eye_view",
           "eye_rays", "ideal_views", "screen_mask", "QualityReport", "QualityThresholds",
           "compare_views", "miscalibrate", "perceived_views", "quality_check", "difference_map",
           "flip_map", "write_error_maps", "ZoneMap", "plot_zone_map", "viewing_zone_map",
           "Eye", "EyePair", "eye_views", "ErrorBreakdown", "error_breakdown", "eye_metrics",
           "eye_ppd", "eye_radiance"]


def __getattr__(name):
    # the Mitsuba side loads lazily so importing the analytic predictor stays light
    if name in ("build_scene", "render_eye_view", "eye_radiance"):
        from . import scene
        return getattr(scene, name)
    raise AttributeError(name)
