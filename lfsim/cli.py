"""lfsim — light-field display simulation: one command, one subcommand per pipeline stage.

Bad input ends in a one-line ``lfsim: error: ...`` on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys

from .commands import display, lightfield, observe, sequence, study
from .errors import LfsimError


def _triple(kind):
    def parse(text: str):
        parts = text.replace("x", ",").split(",")
        try:
            values = tuple(kind(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not three comma-separated numbers") from None
        if len(values) != 3:
            raise argparse.ArgumentTypeError(f"{text!r} must have three values")
        return values
    return parse


# -- preprocess ----------------------------------------------------------------------------------
def _add_preprocess(sub) -> None:
    p = sub.add_parser("preprocess", help="build a bricked multiresolution store from a volume",
                       description="Stream a volume (raw, .npy, NRRD, NIfTI, TIFF, VTK, SLC, Zarr) "
                       "into an octree of bricks in a Zarr v3 / OME-Zarr store.")
    p.add_argument("source", help="volume file or Zarr array/group")
    p.add_argument("-o", "--output", required=True, help="store directory to create")
    g = p.add_argument_group("raw input")
    g.add_argument("--shape", type=_triple(int), help="Z,Y,X voxels of a raw file")
    g.add_argument("--dtype", help="voxel type of a raw file (uint8, int16, uint16, float32, ...)")
    g.add_argument("--byte-order", choices=("little", "big"), help="byte order of multi-byte raw data")
    g.add_argument("--spacing", type=_triple(float), help="X,Y,Z voxel spacing (overrides the header)")
    g.add_argument("--unit", help="length unit of the spacing, e.g. mm or micrometer (overrides "
                   "the header's; recorded in the store)")
    g.add_argument("--nonfinite", choices=("reject", "zero", "clamp"), default="reject",
                   help="what to do with NaN/Inf voxels (default: reject)")
    g = p.add_argument_group("procedural zoom")
    g.add_argument("--zoom", type=int, default=1, help="upsample k times (tricubic + detail)")
    g.add_argument("--detail", type=float, default=None, help="amplitude of the procedural detail")
    g.add_argument("--seed", type=int, default=0, help="seed of the procedural detail")
    g = p.add_argument_group("bricks")
    g.add_argument("--brick", type=int, default=32, help="brick edge in voxels (power of two)")
    g.add_argument("--apron", type=int, default=2, help="overlap voxels on each side")
    g.add_argument("--empty-below", type=float, default=None,
                   help="bricks entirely below this value are empty and not stored")
    g.add_argument("--no-level0", action="store_true",
                   help="don't keep the full-resolution lossless level (huge procedural sources)")
    g.add_argument("--workers", type=int, default=0,
                   help="parallel workers (default: one per core; processes beyond 2)")
    g = p.add_argument_group("output")
    g.add_argument("--resume", action="store_true",
                   help="finish an interrupted build (refused if the source's data changed)")
    g.add_argument("--force", action="store_true",
                   help="replace an existing store (the old one stays until the new is complete)")
    g.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=_run_preprocess)


def open_source(args):
    """The volume source described by the command line (shared with the demo and benchmarks)."""
    from .volume.open import open_volume

    src = open_volume(args.source, shape=args.shape, dtype=args.dtype, byte_order=args.byte_order,
                      spacing=args.spacing, nonfinite=args.nonfinite,
                      unit=getattr(args, "unit", None))
    if args.zoom != 1:
        from .volume.zoom import ZoomedSource

        if args.zoom < 1:
            raise LfsimError(f"--zoom {args.zoom} must be a positive integer")
        kw = {} if args.detail is None else {"detail": args.detail}
        src = ZoomedSource(src, args.zoom, seed=args.seed, **kw)
    return src


def _run_preprocess(args) -> None:
    from .store.build import BuildParams, preprocess
    from .store.info import format_summary, store_summary

    params = BuildParams(brick=args.brick, apron=args.apron, empty_below=args.empty_below,
                         keep_level0=not args.no_level0, workers=args.workers)
    src = open_source(args)
    preprocess(src, args.output, params, resume=args.resume, force=args.force)
    summary = store_summary(args.output)
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))


# -- info / verify -------------------------------------------------------------------------------
def _add_info(sub) -> None:
    p = sub.add_parser("info", help="summarise a store")
    p.add_argument("store")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(run=_run_info)
    p = sub.add_parser("verify", help="read every chunk of a store and check its checksums",
                       description="Parse every metadata document, read every chunk of the "
                       "OME-Zarr pyramid and of the brick arrays, and list everything damaged.")
    p.add_argument("store")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(run=_run_verify)


def _run_info(args) -> None:
    from .store.info import format_summary, store_summary

    s = store_summary(args.store)
    print(json.dumps(s, indent=1) if args.json else format_summary(s))


def _run_verify(args) -> None:
    from .store.reader import BrickStore

    store = BrickStore(args.store, check_documents=False)   # verify reports each document
    report = store.verify(raise_on_problem=False)
    if args.json:
        print(json.dumps({"store": args.store, "ok": report.ok, "documents": report.documents,
                          "chunks": report.chunks, "bricks": report.bricks,
                          "problems": report.problems,
                          "content_digest": report.content_digest}, indent=1))
    else:
        print(f"{args.store}: read {report.summary()}")
        for line in report.problems[:50]:
            print(f"  {line}")
        if len(report.problems) > 50:
            print(f"  ... and {len(report.problems) - 50} more")
    if not report.ok:
        raise LfsimError(f"{args.store}: {len(report.problems)} problems (listed above), the first: "
                         f"{report.problems[0]}; rebuild the store")
    if not args.json:
        print(f"{args.store}: all intact, content digest {report.content_digest[:16]}…")


# -- render ----------------------------------------------------------------------------------------
def _add_render(sub) -> None:
    p = sub.add_parser("render", help="render a store from a pinhole camera (desktop mode)",
                       description="Ray-cast an out-of-core store: the working set refines frame "
                       "by frame until it converges (or for --frames frames).")
    p.add_argument("store")
    p.add_argument("-o", "--output", required=True, help="image to write (.png or .exr)")
    p.add_argument("--size", type=_size, default=(1024, 576), help="WIDTHxHEIGHT (default 1024x576)")
    p.add_argument("--tf", default="moderately_opaque",
                   help="transfer function: a preset name or a TOML file")
    g = p.add_argument_group("camera (world metres; the model is centred at the origin and turned "
                             "by its stored orientation: a patient-frame volume faces +z, "
                             "superior up, so the default camera sees it from the front)")
    g.add_argument("--eye", type=_triple(float), default=(0.0, 0.0, 2.2), help="X,Y,Z")
    g.add_argument("--target", type=_triple(float), default=(0.0, 0.0, 0.0), help="X,Y,Z")
    g.add_argument("--up", type=_triple(float), default=(0.0, 1.0, 0.0), help="X,Y,Z")
    g.add_argument("--fov", type=float, default=30.0, help="vertical field of view, degrees")
    g.add_argument("--model-size", type=float, default=1.0,
                   help="longest edge of the volume in metres")
    p.add_argument("--mesh", action="append", default=[], metavar="FILE[:KEY=VALUE...]",
                   help="surface mesh (OBJ, PLY, STL, GLB, glTF) drawn with the volume, "
                   "repeatable; options frame=display|model, color=R,G,B, opacity=A, "
                   "occludes=yes|no, scale=S, translate=X,Y,Z (lfsim.display_model.meshes)")
    g = p.add_argument_group("renderer")
    g.add_argument("--frames", type=int, default=0, help="frames to render (0: until converged)")
    g.add_argument("--voxels-per-pixel", type=float, default=1.0, help="level-of-detail target")
    g.add_argument("--cache-mb", type=float, default=600.0, help="brick cache budget")
    g.add_argument("--no-culling", action="store_true", help="ignore visibility feedback")
    g.add_argument("--traversal", choices=("stackless", "kd_restart"), default="stackless")
    g.add_argument("--step", type=float, default=1.0,
                   help="sample step in voxels of the level (RenderSettings.step)")
    g.add_argument("--atlas", choices=("auto", "array", "texture"), default="auto",
                   help="brick atlas layout (auto: hardware texture on CUDA, gathers on LLVM)")
    g.add_argument("--on-missing-brick", choices=("error", "parent"), default="error",
                   help="a missing or corrupt brick stops the render (error, default) or is "
                   "warned about, counted in the stats and drawn from its parent's data")
    g.add_argument("--stats", help="write per-frame stats to this JSON file")
    p.set_defaults(run=_run_render)


def _size(text: str):
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT") from None
    return w, h


def load_tf(spec: str):
    """A transfer function from a preset name or a TOML file path."""
    from pathlib import Path

    from .renderer.transfer_function import TransferFunction

    if spec.endswith(".toml") or Path(spec).exists():
        from .volume.source import check_input

        return TransferFunction.from_toml(check_input(spec, "file"))  # a pipe would hang
    return TransferFunction.preset(spec)


def _run_render(args) -> None:
    from . import backend
    from .imageio import save_image
    from .renderer.camera import PinholeCamera, oriented, view_rotation
    from .renderer.cut import View
    from .renderer.raycaster import RenderSettings
    from .renderer.rays import VolumeGeometry
    from .renderer.renderer import VolumeRenderer
    from .renderer.working_set import WorkingSetSettings
    from .store.reader import BrickStore

    if args.frames < 0 or not args.model_size > 0 or not args.cache_mb > 0:
        raise LfsimError("--frames must be >= 0, --model-size and --cache-mb > 0")
    camera = PinholeCamera(position=args.eye, target=args.target, up=args.up, fov_deg=args.fov,
                           width=args.size[0], height=args.size[1])
    import numpy as np

    from .display_model import index_to_model
    from .display_model.meshes import compose, mesh_set, parse_mesh_spec

    meshes = [parse_mesh_spec(s) for s in args.mesh]        # loaded and checked before rendering
    tf = load_tf(args.tf)
    store = BrickStore(args.store)
    source = store.manifest["source"]
    geometry = oriented(VolumeGeometry.centred(store.layout.shape, source["spacing_xyz"],
                                               args.model_size),
                        view_rotation(source.get("orientation"), source.get("space")))
    # the desktop world is the display frame; 'model' meshes follow the volume, as it is oriented
    meshes = mesh_set(meshes, np.asarray(geometry.voxel_to_world, float) @ np.linalg.inv(
        index_to_model(store.layout.shape, source["spacing_xyz"])))
    settings = RenderSettings(step=args.step, traversal=args.traversal)
    ws = WorkingSetSettings(cache_bytes=int(args.cache_mb * 2**20),
                            voxels_per_pixel=args.voxels_per_pixel, atlas=args.atlas,
                            on_missing_brick=args.on_missing_brick)
    m = backend.array_module()
    with VolumeRenderer(store, tf, geometry, settings=settings, working_set=ws,
                        culling=not args.no_culling, module=m) as renderer:
        rays, views = camera.rays(m), [View.of_camera(camera)]
        hits = meshes.trace(rays) if meshes else None          # occluding meshes cut the rays
        t_max = hits.t if hits is not None and meshes.occludes else None
        if args.frames:  # keep the last frame only (each holds its images) and the summaries
            summaries = []
            for _ in range(args.frames):
                frame = renderer.frame(rays, views, t_max=t_max)
                summaries.append(frame.summary())
        else:
            frames = renderer.converge(rays, views, t_max=t_max)
            frame, summaries = frames[-1], [f.summary() for f in frames]
            del frames
        image = frame.output.image(camera.width, camera.height)
        if hits is not None:
            image = compose(image, *(a[0] for a in hits.images(1, (camera.width, camera.height))))
        save_image(args.output, image)
    last = summaries[-1]
    print(f"{args.output}: {len(summaries)} frames, {last['working_set_bricks']} bricks in the "
          f"working set ({last['visible_bricks']} visible), last frame {last['timings_ms']['total']:.1f} ms "
          f"on {backend.current()}")
    if last["failed_bricks"]:
        print(f"lfsim: warning: {last['failed_bricks']} bricks could not be read and were drawn "
              f"from their parents' data; run 'lfsim verify {args.store}'", file=sys.stderr)
    if args.stats:
        from pathlib import Path

        from .store.format import write_json_atomic

        write_json_atomic(Path(args.stats), {"backend": backend.current(), "camera": repr(camera),
                                             "renderer": repr(renderer),
                                             "frames": summaries})


# -- entry point ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfsim", description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=("auto", "llvm", "cuda"), default=None,
                        help="Dr.Jit backend (default: $LFSIM_BACKEND or auto: CUDA if usable)")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_preprocess(sub)
    _add_info(sub)
    _add_render(sub)
    lightfield.add_parser(sub)
    observe.add_parser(sub)
    study.add_parser(sub)
    sequence.add_parser(sub)
    display.add_parser(sub)
    return parser


def _quiet_warnings() -> None:
    """One line per lfsim warning; no asyncio noise. zarr-python reads on an asyncio loop: after a
    failed chunk read its other tasks are destroyed pending at exit, and asyncio logs each with its
    stack (40-100 lines) after lfsim's one-line error."""
    import logging
    import warnings

    from .renderer.loader import BrickReadWarning

    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    unraisable = sys.unraisablehook

    def drop_zarr_coroutines(u):          # "Exception ignored in: <coroutine ...zarr...>"
        code = getattr(u.object, "cr_code", None)
        if code is None or "zarr" not in code.co_filename:
            unraisable(u)
    sys.unraisablehook = drop_zarr_coroutines
    warnings.filterwarnings("ignore", r"coroutine 'concurrent_map\.", RuntimeWarning)   # zarr's
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, BrickReadWarning):
            print(f"lfsim: warning: {message}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)
    warnings.showwarning = show


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _quiet_warnings()
    try:
        if args.backend:
            from . import backend

            backend.select(args.backend)
        status = args.run(args)  # a command may return 1 (a failed check)
    except LfsimError as e:
        print(f"lfsim: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # unreadable input, full disk: say it in one line
        print(f"lfsim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lfsim: interrupted", file=sys.stderr)
        return 130
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
