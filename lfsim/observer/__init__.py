"""The observer: what an eye at a given position sees on the display (SPEC §1).

Data flow: projector images + a :class:`~lfsim.display_model.Display` + a :class:`Diffuser`
-> either a Mitsuba scene rendered with the all-projector integrator (:func:`render_eye_view`), or
the analytic predictor in plain Dr.Jit (:func:`predict_views`). Both give linear radiance images
``(H, W, C)`` seen by a pinhole eye (:class:`EyeCamera`) looking at the screen centre.
"""

from .diffuser import Diffuser, lobe, slope_density
from .eye import EyeCamera, check_eye_positions
from .analytic import ProjectorImages, predict_view, predict_views, prepare_images
from .metrics import flip, psnr, ssim

__all__ = ["Diffuser", "lobe", "slope_density", "EyeCamera", "check_eye_positions",
           "predict_view", "predict_views", "prepare_images", "ProjectorImages", "psnr", "ssim", "flip", "build_scene", "render_eye_view"]


def __getattr__(name):
    # the Mitsuba side loads lazily so importing the analytic predictor stays light
    if name in ("build_scene", "render_eye_view"):
        from . import scene
        return getattr(scene, name)
    raise AttributeError(name)
