"""The light-field display: screen, projectors, Eq. 1 rays, s(z), model placement (SPEC §1, §2).

Data flow: a :class:`Display` (configuration) gives its :class:`Projector` row; :func:`generate_rays`
turns projectors into a :class:`RayBatch` for the ray caster; :class:`Placement` puts the volume in
display metres; :func:`spatial_resolution` (horizontal), :func:`vertical_resolution` and
:func:`level_of_detail` tell the loader how fine to sample; :func:`rig_picture` draws the rig in 3-D
(:func:`rig_mesh` its geometry); :class:`MeshOverlay` loads a surface mesh (trimesh) drawn with the
volume by depth (:mod:`.meshes`); a :class:`Scene` (:mod:`.scene`) reads a scene file: TF,
compositor, renderer switches, enhancer chain and overlays of a render.

Rendering (these names load Dr.Jit, so they are imported on first use): a
:class:`LightFieldRenderer` renders the projector images of a :class:`Display` for a brick store
(:func:`render_lightfield` for a still; :func:`default_placement`, :func:`parse_views`);
:class:`Overlay` / :func:`cursor` add glyphs traced by Mitsuba. Files: :func:`write_lightfield`
/ :func:`read_lightfield` (multi-part EXR with a :class:`RenderRecord`, read back by
:func:`read_render_record`), :func:`contact_sheet`, :func:`to_srgb8` and :func:`save_png`.
"""

from .contact_sheet import contact_sheet, save_png, to_srgb8
from .display import Display, available_presets
from .exr import read_lightfield, read_render_record, write_lightfield
from .placement import Placement, index_to_model, transform_points
from .projectors import MirrorPlane, Projector, VirtualCentre, pixel_to_screen
from .provenance import RenderRecord
from .rays import (RayBatch, eq1_origin, eq1_ray, generate_rays, reference_rays,
                   screen_point_h1)
from .resolution import level_of_detail, spatial_resolution, vertical_resolution
from .rig import rig_mesh, rig_picture
from .scene import Scene

__all__ = [
    "Display", "available_presets", "Placement", "index_to_model", "transform_points",
    "Projector", "MirrorPlane", "VirtualCentre", "pixel_to_screen", "RayBatch", "eq1_origin",
    "eq1_ray", "generate_rays",
    "reference_rays", "screen_point_h1", "level_of_detail", "spatial_resolution",
    "vertical_resolution", "rig_mesh", "rig_picture", "MeshOverlay", "MeshSet", "load_mesh",
    "compose", "mesh_set", "meshes_from_record", "parse_mesh_spec",
    "LightFieldRenderer", "default_placement", "parse_views", "render_lightfield",
    "Overlay", "cursor", "RenderRecord", "read_lightfield", "read_render_record",
    "write_lightfield", "contact_sheet", "save_png", "to_srgb8", "Scene",
]

# modules that load Dr.Jit (or Mitsuba): imported only when one of their names is asked for
_LAZY = {"MeshOverlay": "meshes", "MeshSet": "meshes", "load_mesh": "meshes", "compose": "meshes",
         "mesh_set": "meshes", "meshes_from_record": "meshes", "parse_mesh_spec": "meshes",
         "LightFieldRenderer": "lightfield", "default_placement": "lightfield",
         "parse_views": "lightfield", "render_lightfield": "lightfield",
         "Overlay": "overlays", "cursor": "overlays"}


def __getattr__(name):
    if name in _LAZY:
        from importlib import import_module

        return getattr(import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
