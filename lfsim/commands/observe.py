"""``lfsim observe``: what eyes in front of the display see, against what a perfect display shows.

Two sources of the light field: a light-field EXR (``lfsim observe VIEWS.exr``; the display in its
header is authoritative, a ``--display`` that differs is an error) or a store rendered here
(``lfsim observe --store STORE --display small --tf ...``, which also writes ``lightfield.exr``).
For each ``--eye X,Y,Z`` it writes into ``-o DIR``:

* ``eye_NN_predicted.{png,exr}``: the perceived view, analytic or Mitsuba
  (:func:`lfsim.observer.quality.perceived_views`);
* with a store (always in the second form; ``--store`` in the first): ``eye_NN_ideal.{png,exr}``,
  the volume seen directly from the eye, and ``eye_NN_diff.png`` / ``eye_NN_flip.png`` error maps;
* ``metrics.json``: PSNR, SSIM, FLIP per eye, the display, the settings;
* with ``--zone``: ``zone.png`` and ``zone.json``, the metrics over a grid of eye positions at the
  virtual observer's height.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..errors import LfsimError


def add_parser(sub) -> None:
    from ..cli import _size, _triple

    p = sub.add_parser("observe", help="simulate what eyes see on the display, with error maps",
                       description="Predict the views of eyes in front of a light-field display "
                       "and compare them with the ideal (direct) view of the volume.")
    p.add_argument("lightfield", nargs="?", help="light-field EXR (lfsim lightfield output)")
    p.add_argument("--store", help="brick store: renders the light field (no EXR given) and the "
                   "ideal views")
    p.add_argument("--display", help="display preset or TOML file (default: the EXR's)")
    p.add_argument("--tf", default="moderately_opaque",
                   help="transfer function: a preset name or a TOML file (the light field's)")
    p.add_argument("--eye", type=_triple(float), action="append", required=True,
                   help="X,Y,Z eye position in metres (z > 0, in front of the screen); repeatable")
    p.add_argument("-o", "--output", required=True, help="folder to write into (created)")
    p.add_argument("--method", choices=("analytic", "mitsuba"), default="analytic",
                   help="observer model (default analytic)")
    p.add_argument("--spp", type=int, default=1, help="Mitsuba samples per pixel")
    p.add_argument("--normalise", choices=("flat", "gain"), default="flat",
                   help="predicted-view calibration (see lfsim.observer.quality)")
    p.add_argument("--size", type=_size, default=(160, 90), help="eye image WIDTHxHEIGHT")
    p.add_argument("--fov", type=float, default=None,
                   help="eye horizontal field of view, degrees (default: fit the screen)")
    p.add_argument("--projector-size", type=_size, default=None,
                   help="WIDTHxHEIGHT of rendered projector images (default the display's)")
    p.add_argument("--no-flip", action="store_true", help="skip FLIP (metric and map)")
    g = p.add_argument_group("placement (default: the EXR's, else fit the workspace)")
    g.add_argument("--position", type=_triple(float), default=None, help="X,Y,Z model centre, m")
    g.add_argument("--rotation", type=_triple(float), default=None, help="RX,RY,RZ degrees")
    g.add_argument("--scale", type=float, default=None, help="longest model side, metres")
    g = p.add_argument_group("viewing-zone map")
    g.add_argument("--zone", action="store_true", help="also map the metrics over eye positions")
    g.add_argument("--zone-x", type=_span, default=None,
                   help="START:STOP:N eye x positions (default: the display's fov at V_z, 7)")
    g.add_argument("--zone-z", type=_span, default=None,
                   help="START:STOP:N eye distances (default 0.5 V_z : 1.5 V_z : 5)")
    g.add_argument("--zone-size", type=_size, default=(64, 36), help="eye image size of the map")
    p.set_defaults(run=run)


def _span(text: str):
    try:
        a, b, n = text.split(":")
        a, b, n = float(a), float(b), int(n)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not START:STOP:N") from None
    if n < 1 or not (np.isfinite(a) and np.isfinite(b)):
        raise argparse.ArgumentTypeError(f"{text!r}: START, STOP finite and N >= 1")
    return np.linspace(a, b, n)


# -- inputs ----------------------------------------------------------------------------------------
def _light_field(args):
    """``(images (N, H, W, 4) or None, display, extra dict)`` from the EXR and/or ``--display``."""
    from .lightfield import load_display

    if args.lightfield is None:
        if args.store is None or args.display is None:
            raise LfsimError("give a light-field EXR, or --store and --display to render one")
        return None, load_display(args.display), {}
    from ..display_model.exr import read_lightfield

    images, display, views, headers = read_lightfield(args.lightfield)
    if args.display is not None:
        given = load_display(args.display)
        strip = lambda d: {k: v for k, v in d.to_dict().items() if k != "name"}  # noqa: E731
        if strip(given) != strip(display):
            raise LfsimError(f"--display {args.display} differs from the display in "
                             f"{args.lightfield}'s header (the one the light field was rendered "
                             "for); omit --display to use the header's")
    if sorted(views) != list(range(display.projector_count)):
        raise LfsimError(f"{args.lightfield} holds views {views}; the observer needs every "
                         f"projector 0-{display.projector_count - 1}")
    order = np.argsort(views)
    extra = json.loads(headers[0].get("lfsim.extra", "{}"))
    return np.asarray(images, np.float32)[order], display, extra


def _placement(args, store, display, extra):
    from ..display_model import Placement

    given = {k: v for k, v in (("position", args.position), ("rotation_deg", args.rotation),
                                ("scale", args.scale)) if v is not None}
    base = extra.get("placement")
    if isinstance(base, dict) and not given:
        return Placement(**base)
    fit = Placement.fit(display, tuple(store.layout.shape),
                        tuple(store.manifest["source"]["spacing_xyz"]),
                        rotation_deg=given.get("rotation_deg", (0.0, 0.0, 0.0)))
    return Placement(given.get("position", fit.position), fit.rotation_deg,
                     given.get("scale", fit.scale))


def _zone_grid(args, display):
    vz = display.observer_distance
    half = vz * np.tan(display.fov / 2)
    xs = np.linspace(-half, half, 7) + display.observer_x if args.zone_x is None else args.zone_x
    zs = args.zone_z if args.zone_z is not None else np.linspace(0.5 * vz, 1.5 * vz, 5)
    return xs, zs


# -- outputs ---------------------------------------------------------------------------------------
def _save_rgb(out: Path, stem: str, rgb) -> list[str]:
    from ..imageio import save_image

    rgba = np.concatenate([rgb, np.ones(rgb.shape[:2] + (1,), np.float32)], axis=-1)
    return [save_image(out / f"{stem}.{ext}", rgba).name for ext in ("png", "exr")]


def run(args) -> None:
    from .. import backend
    from ..cli import load_tf
    from ..observer import EyeCamera, check_eye_positions
    from ..observer.error_maps import write_error_maps
    from ..observer.quality import compare_views, perceived_views
    from ..store.format import write_json_atomic

    eyes = check_eye_positions(args.eye)               # bad eyes fail before any rendering
    if args.spp < 1:
        raise LfsimError(f"--spp {args.spp} must be >= 1")
    if args.fov is not None and not 0 < args.fov < 180:
        raise LfsimError(f"--fov {args.fov:g} must be in (0, 180) degrees")
    if args.zone and args.store is None:
        raise LfsimError("--zone compares with ideal views and needs the volume: add --store")
    images, display, extra = _light_field(args)
    cams = [EyeCamera(tuple(e), resolution=args.size, fov_deg=args.fov) for e in eyes]
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    if args.method == "mitsuba":
        import mitsuba as mi
        mi.set_variant(backend.mitsuba_variant())

    record = {"backend": backend.current(), "display": display.to_dict(), "method": args.method,
              "normalise": args.normalise, "lightfield": args.lightfield, "store": args.store,
              "tf": args.tf, "eyes": []}
    lf_renderer = None
    try:
        if args.store is not None:
            from ..display_model.exr import write_lightfield
            from ..display_model.lightfield import LightFieldRenderer
            from ..store.reader import BrickStore

            store = BrickStore(args.store)
            placement = _placement(args, store, display, extra)
            lf_renderer = LightFieldRenderer(store, display, load_tf(args.tf), placement=placement,
                                             resolution=args.projector_size)
            record["placement"] = repr(placement)
            if images is None:
                images = lf_renderer.converge().images
                write_lightfield(out / "lightfield.exr", images, display, extra={
                    "store": str(args.store), "tf": args.tf,
                    "placement": {"position": list(placement.position),
                                  "rotation_deg": list(placement.rotation_deg),
                                  "scale": placement.scale}})
                record["lightfield"] = str(out / "lightfield.exr")
        seen = perceived_views(display, images, cams, method=args.method,
                               normalise=args.normalise, spp=args.spp)
        for k, (cam, view) in enumerate(zip(cams, seen)):
            entry = {"eye": list(cam.position), "camera": repr(cam),
                     "files": _save_rgb(out, f"eye_{k:02d}_predicted", view)}
            if lf_renderer is not None:
                from ..observer.ideal import ideal_views, screen_mask

                ideal = ideal_views(lf_renderer.renderer, [cam], display.screen_size)[0]
                entry["files"] += _save_rgb(out, f"eye_{k:02d}_ideal", ideal)
                if ideal.max() > 0:
                    entry.update(compare_views(view, ideal, with_flip=not args.no_flip,
                                               mask=screen_mask(cam, display.screen_size)))
                    maps = write_error_maps(out, f"eye_{k:02d}", view, ideal,
                                            with_flip=not args.no_flip)
                    entry["files"] += [p.name for p in maps.values()]
                else:
                    entry["note"] = "the ideal view is black (volume not in view): no metrics"
            record["eyes"].append(entry)
        if args.zone:
            from ..observer.zones import plot_zone_map, viewing_zone_map

            xs, zs = _zone_grid(args, display)
            zone = viewing_zone_map(display, images, lf_renderer.renderer, xs, zs,
                                    resolution=args.zone_size, method=args.method,
                                    normalise=args.normalise, with_flip=not args.no_flip)
            plot_zone_map(zone, out / "zone.png")
            zone.write_json(out / "zone.json")
            record["zone"] = {"files": ["zone.png", "zone.json"], "best_ssim": zone.best("ssim")}
    finally:
        if lf_renderer is not None:
            lf_renderer.close()
    write_json_atomic(out / "metrics.json", _jsonable(record))
    for k, e in enumerate(record["eyes"]):
        m = "no ideal view"
        if "psnr" in e:
            m = f"PSNR {e['psnr']:.2f} dB, SSIM {e['ssim']:.4f}"
            m += f", FLIP {e['flip']:.4f}" if "flip" in e else ""
        print(f"eye {k} at ({', '.join(f'{v:g}' for v in e['eye'])}) m: {m}")
    print(f"{out}: {len(cams)} eye(s), metrics.json{' and zone map' if args.zone else ''}")


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v
