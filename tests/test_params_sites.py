"""Every configuration site validated through lfsim._params: a bool where a number belongs and an
unknown key are both rejected, with the key named (issue 12: ``RenderSettings(step=True)`` was
accepted as 1 while ``ClipPlane(thickness=True)`` was rejected)."""

from __future__ import annotations

import pytest

from lfsim.display_model import Display
from lfsim.display_model.placement import Placement
from lfsim.errors import LfsimError
from lfsim.observer.diffuser import Diffuser
from lfsim.renderer.enhancers import from_config
from lfsim.renderer.enhancers.clip_plane import ClipPlane
from lfsim.renderer.enhancers.multilevel_shading import MultilevelShading
from lfsim.renderer.kernel.raycaster import RenderSettings
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.working_set import WorkingSetSettings


def _display(section, key, value):
    d = Display.preset("small").to_dict()
    d[section][key] = value
    return d


_TF = {"extinction": [[0.0, 0.0], [1.0, 5.0]], "color": [[0.0, 1, 1, 1], [1.0, 1, 1, 1]]}
_PLACEMENT = Placement().to_dict()

BOOL_FOR_NUMBER = {
    "RenderSettings": (lambda: RenderSettings(step=True), r"render settings: step=True must be a "
                                                          r"finite number in \(0, 4\] voxels"),
    "RenderSettings.bool": (lambda: RenderSettings(multilevel=1),
                            "render settings: multilevel=1 must be true or false"),
    "WorkingSetSettings": (lambda: WorkingSetSettings(loader_batch=True),
                           "working set: loader_batch=True must be an integer >= 1"),
    "ClipPlane": (lambda: ClipPlane(thickness=True),
                  "clip_plane: thickness=True must be a finite number >= 0 metres"),
    "MultilevelShading": (lambda: MultilevelShading(gain=True),
                          "multilevel_shading: gain=True must be a finite number > 0"),
    "Display": (lambda: Display.from_dict(_display("screen", "width", True)),
                "screen.width=True must be a finite number > 0"),
    "Placement": (lambda: Placement.from_dict({**_PLACEMENT, "scale": True}, "p.json"),
                  "p.json: scale=True must be a finite number > 0"),
    "TransferFunction": (lambda: TransferFunction.from_dict(
        {**_TF, "extinction": [[0.0, True], [1.0, 5.0]]}),
        "extinction control point 0 must be numbers"),
    "Diffuser": (lambda: Diffuser(horizontal_fwhm_deg=True),
                 r"diffuser: horizontal_fwhm_deg=True must be a finite number in \(0, 180\)"),
}

UNKNOWN_KEY = {
    "RenderSettings": (lambda: RenderSettings.from_dict({"stpe": 0.5}),
                       "render settings: unknown key stpe; accepted: .*step"),
    "enhancer": (lambda: from_config({"type": "clip_plane", "thicknes": 0.1}),
                 "enhancer 'clip_plane': unknown key thicknes; accepted: .*thickness"),
    "Display": (lambda: Display.from_dict(_display("screen", "widht", 1.0)),
                r"unknown key screen\.widht; accepted: .*screen\.width"),
    "Display.section": (lambda: Display.from_dict({**Display.preset("small").to_dict(),
                                                   "screens": {}}),
                        "unknown key screens; accepted: .*screen"),
    "Placement": (lambda: Placement.from_dict({**_PLACEMENT, "scael": 1.0}, "p.json"),
                  "p.json: unknown key scael; accepted: orientation, position, rotation_deg, scale"),
    "TransferFunction": (lambda: TransferFunction.from_dict({**_TF, "colour": []}),
                         "transfer function 'custom': unknown key colour; accepted: .*color"),
}


@pytest.mark.parametrize("site", BOOL_FOR_NUMBER)
def test_a_bool_is_not_a_number(site):
    make, message = BOOL_FOR_NUMBER[site]
    with pytest.raises(LfsimError, match=message):
        make()


@pytest.mark.parametrize("site", UNKNOWN_KEY)
def test_an_unknown_key_is_named_with_the_accepted_ones(site):
    make, message = UNKNOWN_KEY[site]
    with pytest.raises(LfsimError, match=message):
        make()


@pytest.mark.parametrize("plugin, props, message", [
    ("holographic_diffuser", {"horizontal_fwhm": 1.0, "vertcal_fwhm": 30.0},
     "holographic_diffuser: unknown property vertcal_fwhm; accepted: .*vertical_fwhm"),
    ("all_projectors", {"shadow_ray": True},
     "all_projectors: unknown property shadow_ray; accepted: .*shadow_rays"),
])
def test_mitsuba_plugins_name_unknown_properties(mitsuba, plugin, props, message):
    from lfsim.observer import diffuser, integrator
    diffuser.register()
    integrator.register()
    with pytest.raises(Exception, match=message):
        mitsuba.load_dict({"type": plugin, **props})


def test_more_settings_reject_a_bool_for_a_number():
    from lfsim.display_model.overlays import Sphere
    from lfsim.observer.quality import QualityThresholds
    from lfsim.renderer.kernel.mimda import MImDA

    with pytest.raises(LfsimError, match=r"MImDA: gamma=True must be a finite number in \[0, 1\)"):
        MImDA(gamma=True)
    with pytest.raises(LfsimError, match="quality thresholds: min_ssim=True must be a finite"):
        QualityThresholds(min_ssim=True)
    with pytest.raises(LfsimError, match="quality thresholds: max_flip=-1 must be a finite number"):
        QualityThresholds(max_flip=-1)
    with pytest.raises(LfsimError, match=r"Sphere\.alpha=True must be a finite number in \(0, 1\]"):
        Sphere(radius=0.01, alpha=True)
    with pytest.raises(LfsimError, match=r"Sphere\.radius=True must be a finite number > 0 m"):
        Sphere(radius=True)
