"""The light-field display: screen, projectors, Eq. 1 rays, s(z), model placement (SPEC §1, §2).

Data flow: a :class:`Display` (configuration) gives its :class:`Projector` row; :func:`generate_rays`
turns projectors into a :class:`RayBatch` for the ray caster; :class:`Placement` puts the volume in
display metres; :func:`spatial_resolution` (horizontal), :func:`vertical_resolution` and
:func:`level_of_detail` tell the loader how fine to sample; :func:`rig_picture` draws the rig in 3-D
(:func:`rig_mesh` its geometry); :class:`MeshOverlay` loads a surface mesh (trimesh) drawn with the
volume by depth (:mod:`.meshes`).
"""

from .display import Display, available_presets
from .placement import Placement, index_to_model, transform_points
from .projectors import MirrorPlane, Projector, VirtualCentre, pixel_to_screen
from .rays import (RayBatch, eq1_origin, eq1_ray, generate_rays, reference_rays,
                   screen_point_h1)
from .resolution import level_of_detail, spatial_resolution, vertical_resolution
from .rig import rig_mesh, rig_picture

__all__ = [
    "Display", "available_presets", "Placement", "index_to_model", "transform_points",
    "Projector", "MirrorPlane", "VirtualCentre", "pixel_to_screen", "RayBatch", "eq1_origin",
    "eq1_ray", "generate_rays",
    "reference_rays", "screen_point_h1", "level_of_detail", "spatial_resolution",
    "vertical_resolution", "rig_mesh", "rig_picture", "MeshOverlay", "MeshSet", "load_mesh",
]

_LAZY = {"MeshOverlay", "MeshSet", "load_mesh"}      # .meshes loads Dr.Jit: only when asked for


def __getattr__(name):
    if name in _LAZY:
        from . import meshes

        return getattr(meshes, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
