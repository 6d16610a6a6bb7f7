"""``lfsim observe``: what eyes in front of the display see, against what a perfect display shows.

Two sources of the light field: a light-field EXR (``lfsim observe VIEWS.exr [--store STORE]``) or a
store rendered here (``lfsim observe --store STORE --display small --tf ...``, which also writes
``lightfield.exr``). The two chains give identical metrics: the EXR's header carries the display,
placement, transfer function control points, renderer settings and store digest
(:mod:`lfsim.display_model.provenance`), and the ideal views are rendered from those. A flag that
contradicts the header (``--display``, ``--tf``, ``--position/--rotation/--model-size``, a ``--store``
of another digest) is an error naming both values, unless ``--override`` says to use the flag
(a warning then names both, and ``metrics.json`` lists the overrides).
For each ``--eye X,Y,Z`` it writes into ``-o DIR``:

* ``eye_NN_predicted.{png,exr}``: the perceived view, analytic or Mitsuba
  (:func:`lfsim.observer.quality.perceived_views`);
* with a store (always in the second form; ``--store`` in the first): ``eye_NN_ideal.{png,exr}``,
  the volume seen directly from the eye, and ``eye_NN_diff.png`` / ``eye_NN_flip.png`` error maps;
* ``metrics.json``: PSNR, SSIM, FLIP (at the eye's pixels per degree, ``flip_ppd``) per eye, the
  display, placement, transfer function, store digest and renderer settings;
* with ``--zone``: ``zone.png`` and ``zone.json``, the metrics over a grid of eye positions at the
  virtual observer's height, the viewing zone drawn.

Every output path is checked before any work, the files are written into a hidden folder beside
``-o DIR`` and moved into it at the end, so an error leaves nothing behind.
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from ._args import (add_overrides, add_scene_option, display_from_args, display_help, overrides,
                    progress, renamed, scene_from_args, size, span, spelled, tf_from_args,
                    tf_help, triple)


def add_parser(sub) -> None:
    p = sub.add_parser("observe", help="simulate what eyes see on the display, with error maps",
                       description="Predict the views of eyes in front of a light-field display "
                       "and compare them with the ideal (direct) view of the volume.")
    p.add_argument("lightfield", nargs="?", help="light-field EXR (lfsim lightfield output)")
    p.add_argument("--store", help="brick store: renders the light field (no EXR given) and the "
                   "ideal views")
    p.add_argument("--display", help=display_help() + " (default: the EXR's)")
    p.add_argument("--tf", default=None,
                   help=tf_help(None) + " (default: the EXR's, else moderately_opaque)")
    add_scene_option(p)
    add_overrides(p, "display", "tf", "scene")
    p.add_argument("--json", action="store_true", help="print the metrics record as JSON")
    p.add_argument("--override", action="store_true",
                   help="let --display/--tf/--scene/--position/--rotation/--model-size/--store "
                   "replace what "
                   "the EXR's header says (default: a contradiction is an error)")
    p.add_argument("--eye", type=triple(float), action="append", required=True,
                   help="X,Y,Z eye position in metres (z > 0, in front of the screen); repeatable")
    p.add_argument("-o", "--output", required=True,
                   help="folder to write into (created; its parent must exist)")
    p.add_argument("--method", choices=("analytic", "mitsuba"), default="analytic",
                   help="observer model (default analytic)")
    p.add_argument("--spp", type=int, default=1, help="Mitsuba samples per pixel")
    p.add_argument("--normalise", choices=("flat", "gain"), default="flat",
                   help="predicted-view calibration (see lfsim.observer.quality)")
    renamed(p, "--eye-size", "--size", type=size, default=(160, 90),
            help="eye image width x height, pixels")
    renamed(p, "--eye-fov", "--fov", type=float, default=None, metavar="DEG",
            help="horizontal field of view of the eye camera, degrees (default: fit the screen)")
    p.add_argument("--projector-size", type=size, default=None,
                   help="pixels per projector image rendered here (default as lfsim lightfield: "
                   "the display's, scaled down on the CPU; with an EXR it must match the EXR's)")
    p.add_argument("--no-flip", action="store_true", help="skip FLIP (metric and map)")
    p.add_argument("--video", default=None,
                   help="H.264 video (.mp4) of the eyes in order, e.g. an eye path across the "
                   "viewing zone: the predicted view, beside the ideal one with a store")
    p.add_argument("--video-fps", type=float, default=8.0, help="frames per second of --video")
    g = p.add_argument_group("quality gate (exit status 1 when an eye fails; needs ideal views)")
    g.add_argument("--min-psnr", type=float, default=None, help="every eye's PSNR >= this, dB")
    g.add_argument("--min-ssim", type=float, default=None, help="every eye's SSIM >= this")
    g.add_argument("--max-flip", type=float, default=None, help="every eye's FLIP <= this")
    g.add_argument("--junit", default=None, help="write the gate's results as JUnit XML here")
    g = p.add_argument_group("placement (default: the EXR's, else fit the workspace)")
    g.add_argument("--position", type=triple(float), default=None, help="X,Y,Z model centre, m")
    g.add_argument("--rotation", type=triple(float), default=None, help="RX,RY,RZ degrees")
    renamed(g, "--model-size", "--scale", type=float, default=None, metavar="M",
            help="longest model side, metres")
    g = p.add_argument_group("viewing-zone map")
    g.add_argument("--zone", action="store_true", help="also map the metrics over eye positions")
    g.add_argument("--zone-x", type=span, default=None,
                   help="START:STOP:N eye x positions (default: the display's fov at V_z, 7)")
    g.add_argument("--zone-z", type=span, default=None,
                   help="START:STOP:N eye distances (default 0.5 V_z : 1.5 V_z : 5)")
    g.add_argument("--zone-size", type=size, default=(64, 36), help="eye image size of the map")
    p.set_defaults(run=run)


_VIDEO = ".eyes.mp4"       # --video in the stage folder


# -- inputs ----------------------------------------------------------------------------------------
@dataclass
class Inputs:
    """What the run works from: light-field images ``(N, H, W, 4)`` (None: render them here),
    display, placement, transfer function, store (None: no ideal views), the EXR's
    :class:`RenderRecord` (None: no EXR), the scene (compositor, enhancers, meshes of the ideal
    view: the EXR's, else ``--scene``) and the overrides taken (messages)."""

    images: np.ndarray | None = None
    display: object = None
    placement: object = None
    tf: object = None
    store: object = None
    record: object = None
    scene: object = None
    overrides: list[str] = field(default_factory=list)


def _read_inputs(args) -> Inputs:
    """Everything from the EXR header and the flags, contradictions settled (module docstring)."""
    from ..display_model.exr import read_lightfield, read_render_record
    from ..store.reader import BrickStore
    from .lightfield import resolve_placement

    inp = Inputs()
    given_display = display_from_args(args)
    given_tf = tf_from_args(args)
    inp.store = None if args.store is None else BrickStore(args.store)
    if args.lightfield is None:
        if args.store is None or args.display is None:
            raise LfsimError("give a light-field EXR, or --store and --display to render one")
        inp.scene = scene_from_args(args)                    # flags over the scene's keys
        inp.display, inp.tf = given_display, inp.scene.transfer_function(overrides(args, "tf"))
        inp.placement = resolve_placement(inp.store, inp.display, args.position, args.rotation,
                                          args.model_size)
        return inp
    images, display, views, headers = read_lightfield(args.lightfield)
    if sorted(views) != list(range(display.projector_count)):
        raise LfsimError(f"{args.lightfield} holds views {views}; the observer needs every "
                         f"projector 0-{display.projector_count - 1}")
    inp.images = np.asarray(images, np.float32)[np.argsort(views)]
    inp.display = _settle(args, "--display", args.display, given_display, display,
                          _display_difference, inp)
    if args.projector_size is not None and tuple(args.projector_size) != inp.images.shape[2:0:-1]:
        raise LfsimError(f"--projector-size {args.projector_size[0]}x{args.projector_size[1]} "
                         f"contradicts the EXR's images of {inp.images.shape[2]}x"
                         f"{inp.images.shape[1]}; omit it (it sizes light fields rendered here)")
    if inp.store is None:
        for flag, v in (("--tf", args.tf), ("--scene", args.scene), ("--position", args.position),
                        ("--rotation", args.rotation),
                        (spelled(args, "--model-size"), args.model_size)):
            if v is not None:
                raise LfsimError(f"{flag} only matters for ideal views, which need the volume: "
                                 "add --store (or omit the flag)")
        return inp
    inp.record = rec = read_render_record(args.lightfield, headers)
    digest = inp.store.manifest["content_digest"]
    if digest != rec.store_digest:
        _contradiction(args, inp, f"--store {args.store} (content digest {digest[:12]}...) is not "
                       f"the store the light field was rendered from ({rec.store_path}, digest "
                       f"{rec.store_digest[:12]}...)", "--store")
    inp.tf = _settle(args, "--tf", args.tf, given_tf, rec.tf, _tf_difference, inp)
    given_scene = (None if args.scene is None and not overrides(args, "scene")
                   else scene_from_args(args))
    inp.scene = _settle(args, "--scene", args.scene, given_scene, rec.scene(), _scene_difference,
                        inp)
    inp.placement = _settle_placement(args, rec.placement, inp)
    return inp


def _settle(args, flag, text, given, recorded, difference, inp):
    """``recorded`` unless the flag gives something else: then an error, or with --override the
    flag's value (and a warning)."""
    if given is None:
        return recorded
    diff = difference(given, recorded)
    if diff is None:
        return recorded
    _contradiction(args, inp, f"{flag} {text} ({diff[0]}) contradicts {args.lightfield}'s header "
                   f"({diff[1]})", flag)
    return given


def _contradiction(args, inp, message: str, flag: str) -> None:
    if not args.override:
        raise LfsimError(f"{message}; omit {flag} to use the header's, or pass --override")
    print(f"lfsim: warning: {message}; using {flag} (--override)", file=sys.stderr)
    inp.overrides.append(message)


def _display_difference(given, recorded):
    a, b = _flat(given.to_dict()), _flat(recorded.to_dict())
    keys = [k for k in sorted(set(a) | set(b)) if k != "name" and a.get(k) != b.get(k)]
    if not keys:
        return None
    k = keys[0]
    more = f" and {len(keys) - 1} more" if len(keys) > 1 else ""
    return (f"display {given.name!r}: {k} = {a.get(k)!r}{more}",
            f"display {recorded.name!r}: {k} = {b.get(k)!r}")


def _flat(d, prefix=""):
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {prefix + k: v})
    return out


def _tf_difference(given, recorded):
    if given.same_function(recorded):
        return None
    return (f"transfer function {given.name!r}", f"transfer function {recorded.name!r} "
            "with other control points")


def _scene_difference(given, recorded):
    """The first scene key (the TF aside: --tf settles it) on which the two differ, or None."""
    a, b = _flat(given.to_dict()), _flat(recorded.to_dict())
    keys = [k for k in sorted(set(a) | set(b)) if not k.startswith("tf") and a.get(k) != b.get(k)]
    if not keys:
        return None
    return f"{keys[0]} = {a.get(keys[0])!r}", f"scene {keys[0]} = {b.get(keys[0])!r}"


def _settle_placement(args, recorded, inp):
    from ..display_model import Placement

    values = {"position": recorded.position, "rotation_deg": recorded.rotation_deg,
              "scale": recorded.scale}
    for flag, key, v in (("--position", "position", args.position),
                         ("--rotation", "rotation_deg", args.rotation),
                         (spelled(args, "--model-size"), "scale", args.model_size)):
        if v is None:
            continue
        v = tuple(float(c) for c in v) if key != "scale" else float(v)
        if v != values[key]:
            _contradiction(args, inp, f"{flag} {_fmt(v)} contradicts {args.lightfield}'s header "
                           f"(placement {key} {_fmt(values[key])})", flag)
            values[key] = v
    # the recorded turn of the volume (None in a record from before it was recorded: the store's)
    return Placement(**values, orientation=recorded.orientation)


def _fmt(v) -> str:
    return ",".join(f"{c:g}" for c in v) if isinstance(v, tuple) else f"{v:g}"


def _zone_grid(args, display):
    vz = display.observer_distance
    half = vz * np.tan(display.fov / 2)
    xs = np.linspace(-half, half, 7) + display.observer_x if args.zone_x is None else args.zone_x
    zs = args.zone_z if args.zone_z is not None else np.linspace(0.5 * vz, 1.5 * vz, 5)
    return xs, zs


def _check_args(args):
    """Everything that can be checked before reading or rendering anything."""
    from ..observer import check_eye_positions

    eyes = check_eye_positions(args.eye)
    if args.spp < 1:
        raise LfsimError(f"--spp {args.spp} must be >= 1")
    if args.eye_fov is not None and not 0 < args.eye_fov < 180:
        raise LfsimError(f"{spelled(args, '--eye-fov')} {args.eye_fov:g} must be in (0, 180) "
                         "degrees")
    if args.zone and args.store is None:
        raise LfsimError("--zone compares with ideal views and needs the volume: add --store")
    if args.override and args.lightfield is None:
        raise LfsimError("--override settles contradictions with an EXR's header; there is no "
                         "EXR (drop --override)")
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise LfsimError(f"-o {out} is a file; give a folder to write into")
    if not out.resolve().parent.is_dir():
        raise LfsimError(f"-o {out}: folder {out.parent} does not exist; create it first")
    _check_gate(args)
    if args.video is not None:
        from ..sequence.video import check_video_path

        check_video_path(args.video)
        if not (np.isfinite(args.video_fps) and args.video_fps > 0):
            raise LfsimError(f"--video-fps {args.video_fps:g} must be > 0")
    return eyes, out


def _check_gate(args) -> None:
    gate = _gate(args)
    if (gate or args.junit) and args.store is None:
        raise LfsimError("--min-psnr/--min-ssim/--max-flip/--junit hold the eyes' metrics, which "
                         "need the ideal views: add --store")
    if args.max_flip is not None and args.no_flip:
        raise LfsimError("--max-flip needs FLIP: drop --no-flip")
    if args.junit is not None and not Path(args.junit).resolve().parent.is_dir():
        raise LfsimError(f"--junit {args.junit}: folder {Path(args.junit).parent} does not exist")


def _gate(args) -> list[tuple[str, str, float | None, float | None]]:
    """``(label, metric, min, max)`` of every gate flag given."""
    out = []
    for flag, metric, lo, hi in (("min_psnr", "psnr", args.min_psnr, None),
                                 ("min_ssim", "ssim", args.min_ssim, None),
                                 ("max_flip", "flip", None, args.max_flip)):
        if lo is not None or hi is not None:
            out.append((f"{metric} {'>=' if lo is not None else '<='} {lo if lo is not None else hi:g}",
                        metric, lo, hi))
    return out


def _hold_gate(args, record) -> int:
    """Hold every eye to the gate flags; JUnit XML with ``--junit``; 1 if an eye fails."""
    from ..study.checks import CheckResult, bounds_message, summary, write_junit

    results = []
    for label, metric, lo, hi in _gate(args):
        for k, e in enumerate(record["eyes"]):
            v = float(e.get(metric, float("nan")))    # no metric (black ideal view): fails
            msg = bounds_message(np.array([v]), lo, hi, [f"eye {k}"])
            results.append(CheckResult(label, f"eye {k} at {tuple(e['eye'])}", not msg, msg))
    if args.junit:
        write_junit(args.junit, "lfsim observe", results)
    if not results:
        return 0
    failed = any(not r.passed for r in results)
    print(f"{'FAIL' if failed else 'PASS'}: {summary(results)}",
          file=sys.stderr if failed or args.json else sys.stdout)      # stdout: only the JSON
    return 1 if failed else 0


# -- outputs ---------------------------------------------------------------------------------------
def _save_rgb(out: Path, stem: str, rgb) -> list[str]:
    from ..imageio import save_image

    rgba = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=-1)
    return [save_image(out / f"{stem}.{ext}", rgba).name for ext in ("png", "exr")]


def _publish(stage: Path, out: Path) -> None:
    """Move the staged files into ``out`` (created), replacing same-named files."""
    out.mkdir(exist_ok=True)
    for f in sorted(stage.iterdir()):
        f.replace(out / f.name)


def run(args) -> int:
    eyes, out = _check_args(args)                      # bad input fails before any work
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.resolve().parent))
    try:
        record = _observe(args, eyes, stage)
        if args.video is not None:                     # written whole in the stage, moved out
            shutil.move(stage / _VIDEO, args.video)
        _publish(stage, out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    if args.json:
        print(json.dumps(_jsonable(record), indent=1))
        return _hold_gate(args, record)
    for k, e in enumerate(record["eyes"]):
        m = "no ideal view"
        if "psnr" in e:
            m = f"PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.4f}"
            m += f", FLIP {e['flip']:.4f} at {e['flip_ppd']:.3g} px/deg" if "flip" in e else ""
        print(f"eye {k} at ({', '.join(f'{v:g}' for v in e['eye'])}) m: {m}")
    print(f"{out}: {len(eyes)} eye(s), metrics.json{' and zone map' if args.zone else ''}")
    return _hold_gate(args, record)


def _observe(args, eyes, out: Path) -> dict:
    """The work of :func:`run`, writing into ``out``; returns the metrics record."""
    from .. import __version__, backend
    from .lightfield import projector_size
    from ..display_model.exr import write_lightfield
    from ..display_model.lightfield import LightFieldRenderer
    from ..display_model.provenance import RenderRecord
    from ..observer import EyeCamera
    from ..observer.error_maps import write_error_maps
    from ..observer.quality import eye_metrics, eye_ppd, perceived_views
    from ..renderer.kernel.raycaster import RenderSettings
    from ..renderer.octree.working_set import WorkingSetSettings
    from ..store.format import write_json_atomic

    inp = _read_inputs(args)
    display, images = inp.display, inp.images
    cams = [EyeCamera(tuple(e), resolution=args.eye_size, fov_x_deg=args.eye_fov) for e in eyes]
    if args.method == "mitsuba":
        import mitsuba as mi
        mi.set_variant(backend.mitsuba_variant())

    record = {"lfsim_version": __version__, "backend": backend.current(),
              "display": display.to_dict(), "method": args.method, "normalise": args.normalise,
              "lightfield": args.lightfield, "overrides": inp.overrides, "eyes": []}
    lf_renderer = None
    try:
        if inp.store is not None:
            rec = inp.record
            scene = inp.scene
            settings = rec.render_settings() if rec else scene.render_settings(RenderSettings())
            ws = rec.working_set() if rec else WorkingSetSettings()
            culling = rec.culling if rec else True
            size = (projector_size(args.projector_size, display, backend.current())
                    if images is None else tuple(images.shape[2:0:-1]))
            lf_renderer = LightFieldRenderer(inp.store, display, inp.tf, placement=inp.placement,
                                             resolution=size, settings=settings, working_set=ws,
                                             culling=culling, enhancers=scene.chain(),
                                             compositor=scene.compositor_object(
                                                 settings.early_termination),
                                             meshes=() if rec else scene.mesh_overlays())
            from ..display_model.meshes import meshes_from_record
            # as the light field drew them: the EXR's, or the scene's when rendered here
            # (lf_renderer.placement: with the store's turn where an old record has none)
            meshes = (meshes_from_record(rec, lf_renderer.placement) if rec
                      else lf_renderer.meshes)
            if images is None:
                with progress(args, "light field") as bar:
                    lf = lf_renderer.converge(on_frame=lambda f: bar.update())
                images = lf.images
                rec = RenderRecord.of(inp.store, inp.placement, inp.tf, settings, ws,
                                      culling=culling, frames=len(lf.frames),
                                      scene=scene.record(inp.tf))
                write_lightfield(out / "lightfield.exr", images, display, lf.views, render=rec,
                                 extra={"backend": backend.current()})
                record["lightfield"] = str(Path(args.output) / "lightfield.exr")
            record.update(store={"path": str(args.store),
                                 "content_digest": inp.store.manifest["content_digest"]},
                          placement=inp.placement.to_dict(), tf=inp.tf.to_dict(),
                          renderer={"settings": asdict(settings), "working_set": asdict(ws),
                                    "culling": culling, "scene": scene.record(inp.tf)})
        seen = perceived_views(display, images, cams, method=args.method,
                               normalise=args.normalise, spp=args.spp)
        video = []
        eyes_bar = progress(args, "eyes", len(cams), unit="eye", iterable=cams)
        for k, (cam, view) in enumerate(zip(eyes_bar, seen)):
            entry = {"eye": list(cam.position), "camera": repr(cam),
                     "files": _save_rgb(out, f"eye_{k:02d}_predicted", view)}
            if lf_renderer is not None:
                from ..observer.ideal import ideal_views

                ideal = ideal_views(lf_renderer.renderer, [cam], display.screen_size,
                                    meshes=meshes)[0]
                entry["files"] += _save_rgb(out, f"eye_{k:02d}_ideal", ideal)
                if ideal.max() > 0:
                    entry.update(eye_metrics(view, ideal, cam, display.screen_size,
                                             with_flip=not args.no_flip))
                    maps = write_error_maps(out, f"eye_{k:02d}", view, ideal,
                                            with_flip=not args.no_flip,
                                            ppd=eye_ppd(cam, display.screen_size))
                    entry["files"] += [p.name for p in maps.values()]
                else:
                    entry["note"] = "the ideal view is black (volume not in view): no metrics"
            record["eyes"].append(entry)
            video.append(view if lf_renderer is None else np.concatenate([view, ideal], axis=1))
        if args.video is not None:
            from ..sequence.video import write_video

            write_video(video, out / _VIDEO, args.video_fps)
        if args.zone:
            from ..observer.zones import plot_zone_map, viewing_zone_map

            xs, zs = _zone_grid(args, display)
            with progress(args, "zone map", len(xs) * len(zs), unit="eye") as bar:
                zone = viewing_zone_map(display, images, lf_renderer.renderer, xs, zs,
                                        resolution=args.zone_size, method=args.method,
                                        normalise=args.normalise, with_flip=not args.no_flip,
                                        on_eye=lambda k: bar.update())
            plot_zone_map(zone, out / "zone.png")
            zone.write_json(out / "zone.json")
            record["zone"] = {"files": ["zone.png", "zone.json"],
                              "resolution": list(args.zone_size),
                              "best_ssim_in_zone": zone.best("ssim")}
    finally:
        if lf_renderer is not None:
            lf_renderer.close()
    write_json_atomic(out / "metrics.json", _jsonable(record))
    return record


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v
