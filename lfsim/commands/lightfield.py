"""``lfsim lightfield``: every projector image of the display from one render process.

Writes the light field as one multi-part EXR (one part per projector, its pose and the display in
the part header, :func:`lfsim.display_model.exr.write_lightfield`), optionally a PNG contact sheet
and a JSON of per-view and total stats. A model placed outside every projector's view is not an
error: a warning on stderr, empty images, exit 0.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from ..errors import LfsimError
from ._args import (add_mesh_option, add_overrides, add_placement_options, add_renderer_options,
                    add_scene_option, check_light_field_numbers, check_output, display_from_args,
                    display_help, overrides, progress, renamed, scene_from_args, size, spelled,
                    tf_help, triple)

# a CPU light field at most this many pixels per projector by default (--projector-size says)
CPU_PIXELS = 200 * 150


def add_parser(sub) -> None:
    p = sub.add_parser("lightfield", help="render all projector images of a light-field display",
                       description="Ray-cast an out-of-core store for every projector of a "
                       "display (Eq. 1 rays, one shared working set) until the working set "
                       "converges (or for --frames frames).")
    p.add_argument("store")
    p.add_argument("--display", required=True, help=display_help())
    p.add_argument("-o", "--output", required=True,
                   help="multi-part EXR to write (VIEWS.exr; its folder must exist)")
    p.add_argument("--h", type=float, default=None, dest="h",
                   help="Eq. 1 multi-view factor in [0, 1] (default: the display's)")
    p.add_argument("--phi", type=float, default=None,
                   help="angular accuracy Φ in degrees (default: the display's)")
    renamed(p, "--display-fov", "--fov", type=float, default=None, metavar="DEG",
            help="horizontal field of view of the display (its emission cone), degrees "
            "(default: the display's)")
    p.add_argument("--views", default=None, help="projectors to render, e.g. 0-7,12 (default all)")
    renamed(p, "--projector-size", "--size", type=size, default=None,
            help="pixels per projector image (default: the display's projector resolution on "
            f"CUDA; on the CPU scaled down to at most {CPU_PIXELS} pixels, e.g. 200x150 for "
            "800x600: 72 full-size views take minutes and gigabytes there)")
    p.add_argument("--tf", default=None, help=tf_help("moderately_opaque"))
    add_scene_option(p)
    add_overrides(p, "display", "tf", "scene")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--sheet", help="also write a PNG contact sheet of all views")
    p.add_argument("--sheet-downsample", type=int, default=1, help="average NxN pixels on the sheet")
    p.add_argument("--stats", help="write per-view and total stats to this JSON file")
    p.add_argument("--half", action="store_true", help="store half floats in the EXR")
    add_placement_options(p)
    g = p.add_argument_group("overlay")
    g.add_argument("--cursor", type=triple(float), default=None,
                   help="draw a 3D cursor at X,Y,Z (display metres)")
    g.add_argument("--cursor-size", type=float, default=0.06, help="cursor arm length, metres")
    g.add_argument("--overlay-depth", action="store_true",
                   help="the overlay's depth clips the volume (default: it shines through)")
    add_mesh_option(g, "in every view")
    add_renderer_options(p, "finest-level voxels per s(z) (level-of-detail target)")
    p.set_defaults(run=run)


def load_display(spec: str, *, h=None, phi=None, fov=None):
    """Deprecated (use ``Display.load``): a display with the --h/--phi/--fov flags applied."""
    import warnings

    from ..display_model import Display

    warnings.warn("lfsim.commands.lightfield.load_display is deprecated; use "
                  "lfsim.display_model.Display.load", DeprecationWarning, stacklevel=2)
    return _with_flags(Display.load(spec), h=h, phi=phi, fov=fov, fov_flag="--fov")


def _with_flags(display, *, h=None, phi=None, fov=None, fov_flag="--display-fov"):
    """``display`` with the command line's --h/--phi/--fov replacing its values (validated)."""
    for flag, name, value in (("--h", "h", h), ("--phi", "angular_accuracy_deg", phi),
                              (fov_flag, "fov_deg", fov)):
        if value is not None:
            try:
                display = dataclasses.replace(display, **{name: value})
            except LfsimError as e:
                raise LfsimError(f"{flag} {value:g}: {e}") from None
    return display


def _check(args) -> None:
    check_light_field_numbers(args, {"--cache-mb": args.cache_mb,
                                     "--voxels-per-pixel": args.voxels_per_pixel,
                                     "--step": args.step, "--cursor-size": args.cursor_size})
    if args.sheet_downsample < 1:
        raise LfsimError(f"--sheet-downsample {args.sheet_downsample} must be >= 1")
    if args.overlay_depth and args.cursor is None and args.scene is None:
        raise LfsimError("--overlay-depth needs an overlay; add --cursor X,Y,Z")


def projector_size(given, display, backend_name: str) -> tuple[int, int]:
    """Pixels per projector image: ``given``, else the display's on CUDA, else (CPU) the display's
    scaled by one factor ``k = sqrt(CPU_PIXELS / (W H))`` (rounded, at least 1) when it has more
    than :data:`CPU_PIXELS` pixels; a note on stderr says so."""
    import math

    if given is not None:
        return tuple(given)
    w, h = display.projector_resolution
    if backend_name == "cuda" or w * h <= CPU_PIXELS:
        return (w, h)
    k = math.sqrt(CPU_PIXELS / (w * h))
    small = (max(1, round(w * k)), max(1, round(h * k)))
    print(f"lfsim: note: on the CPU each projector image is {small[0]}x{small[1]} (the display's "
          f"{w}x{h} scaled down); pass --projector-size {w}x{h} for full size", file=sys.stderr)
    return small


def resolve_placement(store, display, position=None, rotation=None, scale=None):
    """The placement the command line asks for: ``Placement.fit`` to the workspace (with the
    given rotation), then the given position and scale replace the fitted ones. ``None`` keeps
    the default (position at the screen centre, no rotation, fitted scale). The volume is first
    turned by the store's own orientation (a patient-frame head upright, facing the viewers:
    :func:`~lfsim.display_model.lightfield.store_orientation`); the placement states it, so the
    render record does too and ``lfsim observe`` rebuilds the same view."""
    from ..display_model import Placement
    from ..display_model.lightfield import store_orientation

    rotation = (0.0, 0.0, 0.0) if rotation is None else rotation
    fit = Placement.fit(display, tuple(store.layout.shape),
                        tuple(store.manifest["source"]["spacing_xyz"]), rotation_deg=rotation,
                        orientation=store_orientation(store))
    return Placement(fit.position if position is None else position, fit.rotation_deg,
                     fit.scale if scale is None else scale, fit.orientation)


def run(args) -> None:
    from .. import backend
    from ..display_model.contact_sheet import contact_sheet, save_png
    from ..display_model.exr import write_lightfield
    from ..display_model.lightfield import LightFieldRenderer, parse_views
    from ..display_model.meshes import parse_mesh_spec
    from ..display_model.provenance import RenderRecord
    from ..renderer.kernel.raycaster import RenderSettings
    from ..renderer.octree.working_set import WorkingSetSettings
    from ..store.format import write_json_atomic
    from ..store.reader import BrickStore

    _check(args)
    for flag, path, suffixes in (("-o", args.output, (".exr",)), ("--sheet", args.sheet, (".png",)),
                                 ("--stats", args.stats, (".json",))):
        check_output(flag, path, suffixes)                  # fail before rendering, not after
    display = _with_flags(display_from_args(args), h=args.h, phi=args.phi, fov=args.display_fov,
                          fov_flag=spelled(args, "--display-fov"))
    views = None if args.views is None else parse_views(args.views, display.projector_count)
    scene = scene_from_args(args)                             # flags over the scene's keys
    if args.overlay_depth and scene.cursor is None:
        raise LfsimError("--overlay-depth needs an overlay; add --cursor X,Y,Z or a scene [cursor]")
    tf = scene.transfer_function(overrides(args, "tf"))
    resolution = projector_size(args.projector_size, display, backend.current())
    meshes = scene.mesh_overlays() + [parse_mesh_spec(spec) for spec in args.mesh]   # checked now
    store = BrickStore(args.store)
    placement = resolve_placement(store, display, args.position, args.rotation, args.model_size)
    settings = scene.render_settings(RenderSettings(step=args.step, traversal=args.traversal))
    ws = WorkingSetSettings(cache_bytes=int(args.cache_mb * 2**20),
                            voxels_per_pixel=args.voxels_per_pixel)
    with LightFieldRenderer(store, display, tf, placement=placement, views=views,
                            resolution=resolution, settings=settings, working_set=ws,
                            culling=not args.no_culling, enhancers=scene.chain(),
                            compositor=scene.compositor_object(settings.early_termination),
                            overlay=scene.overlay(), overlay_depth=scene.overlay_depth,
                            meshes=meshes) as r:
        with progress(args, "light field", args.frames or None) as bar:
            if args.frames:
                outs = []
                for _ in range(args.frames):
                    outs.append(r.frame())
                    bar.update()
                lf = outs[-1]
                lf.frames = [f for o in outs for f in o.frames]
            else:
                lf = r.converge(on_frame=lambda f: bar.update())
        description = repr(r)
    if not lf.in_view:
        print(f"lfsim: warning: the model ({placement!r}) is outside every projector's view; "
              "the images are empty (move it with --position/--scale)", file=sys.stderr)
    c = scene.cursor
    overlays = None if c is None and not meshes else {   # JSON, not prose
        "cursor": None if c is None else {"position_m": list(c["position"]), "size_m": c["size"],
                                          "depth_clips_volume": c["depth_clips_volume"]},
        "meshes": [mesh.to_dict() for mesh in meshes]}
    record = RenderRecord.of(store, placement, tf, settings, ws, culling=not args.no_culling,
                             frames=len(lf.frames), overlay=overlays, scene=scene.record(tf))
    write_lightfield(args.output, lf.images, display, lf.views, render=record,
                     extra={"backend": backend.current(),
                            "tf_spec": scene.tf if isinstance(scene.tf, str) else tf.name},
                     dtype="float16" if args.half else "float32")
    if args.sheet:
        save_png(args.sheet, contact_sheet(lf.images, views=lf.views,
                                           downsample=args.sheet_downsample))
    total = lf.summary()["total"]
    if args.json:
        print(json.dumps({"output": str(args.output), "backend": backend.current(),
                          "views": list(lf.views), "resolution": list(lf.resolution),
                          "frames": len(lf.frames), "in_view": bool(lf.in_view),
                          "working_set_bricks": total["working_set_bricks"],
                          "last_frame_ms": total["timings_ms"]["total"]}, indent=1))
    else:
        print(f"{args.output}: {len(lf.views)} views of {lf.resolution[0]}x{lf.resolution[1]}, "
              f"{len(lf.frames)} frames, {total['working_set_bricks']} bricks in the shared "
              f"working set, last frame {total['timings_ms']['total']:.1f} ms on "
              f"{backend.current()}")
    if args.stats:
        write_json_atomic(Path(args.stats), {"backend": backend.current(), "display": repr(display),
                                             "renderer": description, **lf.summary()})
