"""The README's main job: the bundled embryo scan on the HoloVizio-class display, end to end.

Stages (each a short function below):

1. **store**: preprocess ``data/embryo/embryo.slc`` (VTK's 256³ embryo) into the bricked
   multiresolution store ``OUT/embryo.lfs``; ``store_levels.png`` shows the middle slice of every
   level rebuilt from the 8-bit bricks, empty bricks marked.
2. **light field**: render all 72 projector images of the ``holovizio72`` display (Eq. 1 rays,
   one shared working set) until the working set converges; ``lightfield.exr`` (one part per
   projector) and ``projectors.png`` (contact sheet).
   ``rig.png`` draws the rig in 3-D (pyvista, off-screen): screen, side mirrors, physical and
   mirrored projectors, a few frusta, the model's box, the viewing zone, V and the eyes.
3. **observers**: five eyes at the virtual observer's height and distance, from one edge of the
   viewing zone to the other (the eyes that see the whole screen lit, :meth:`Display.viewing_zone`);
   for each, the predicted view (analytic observer) and the ideal view (the volume seen directly),
   side by side in ``eyes.png``, with ``eye_NN_diff.png`` / ``eye_NN_flip.png`` error maps (FLIP
   at the eye image's own pixels per degree).
4. **viewing zone**: PSNR / SSIM / FLIP over a grid of eye positions seen from above, ``zone.png``,
   the viewing zone drawn and "best" picked inside it. The grid holds the five eyes of stage 3 and
   uses their resolution and field of view, so ``zone.png`` and ``eyes.png`` give the same
   numbers for the same eye (both state the resolution).
5. **summary**: ``summary.txt`` / ``summary.json`` (store, display, light-field cost, metrics per
   eye, zone, stage times) and a short printed account of where everything is.

On the CPU (LLVM) the projectors render at 160×120 by default (all 72 of them); ``--full`` (or a
CUDA backend) renders the display's 800×600. ``--quick`` uses tiny sizes (the smoke test).
Run: ``.venv/bin/python -m experiments.demo [--out demo_out] [--full | --quick]``.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

#: (projector image, eye image (also the zone map's), zone grid n_x x n_z besides the eyes) per mode
SIZES = {"quick": ((32, 24), (48, 27), (2, 1)),
         "cpu": ((160, 120), (160, 90), (5, 3)),
         "full": (None, (320, 180), (9, 5))}
N_EYES = 5


# -- 1. store --------------------------------------------------------------------------------
def build_store(volume: Path, out: Path, empty_below: float):
    """Preprocess ``volume`` into ``out/NAME.lfs``; write the store summary and level picture."""
    from lfsim.store import BrickStore, BuildParams, format_summary, preprocess, store_summary
    from lfsim.volume import open_volume

    src = open_volume(volume)
    path = out / (volume.stem + ".lfs")
    print(f"[1/5] preprocessing {src}")
    preprocess(src, path, BuildParams(empty_below=empty_below), force=True)
    summary = store_summary(path)
    (out / "store_summary.txt").write_text(format_summary(summary) + "\n")
    (out / "store_summary.json").write_text(json.dumps(summary, indent=1))
    store = BrickStore(path)
    plot_levels(store, out / "store_levels.png")
    return store, summary


def plot_levels(store, path: Path) -> None:
    """Middle z-slice of each level from the decoded bricks; empty bricks shown hatched."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    from lfsim.store import EMPTY

    levels, B = store.layout.levels, store.layout.brick
    fig = Figure(figsize=(3.2 * levels, 3.6), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    for level in range(levels):
        ax = fig.add_subplot(1, levels, level + 1)
        vol = store.assemble_level(level)
        z = vol.shape[0] // 2
        ax.imshow(np.nan_to_num(vol[z], nan=0.0), cmap="gray", vmin=store.value_range[0],
                  vmax=store.value_range[1], interpolation="nearest")
        for (by, bx), f in np.ndenumerate(store.index[level].flags[z // B]):
            ax.add_patch(Rectangle((bx * B - 0.5, by * B - 0.5), B, B, fill=False, lw=0.4,
                                   ec="tab:red" if f == EMPTY else "tab:cyan",
                                   hatch="///" if f == EMPTY else None, alpha=0.6))
        zs, ys, xs = store.layout.level_shape(level)
        ax.set_title(f"level {level}: {xs}x{ys}x{zs}", fontsize=9)
        ax.set_axis_off()
    fig.suptitle(f"{store.manifest['source']['name']}: bricks {B}³ (+{store.layout.apron} apron); "
                 "red hatched = empty, not stored", fontsize=9)
    fig.savefig(path)


# -- 2. light field --------------------------------------------------------------------------
def render_light_field(store, display, tf, resolution, out: Path):
    """All projector images (converged); writes ``lightfield.exr`` and ``projectors.png``.

    Returns the open :class:`LightFieldRenderer` (its volume renderer also draws the ideal
    views) and the :class:`LightFieldFrame`."""
    from lfsim.display_model import (
        LightFieldRenderer,
        RenderRecord,
        contact_sheet,
        save_png,
        write_lightfield,
    )
    from lfsim.renderer import RenderSettings, WorkingSetSettings

    nx, ny = resolution or display.projector_resolution
    print(f"[2/5] rendering {display.projector_count} projector images of {nx}x{ny}")
    settings, ws = RenderSettings(), WorkingSetSettings()
    lfr = LightFieldRenderer(store, display, tf, resolution=resolution, settings=settings,
                             working_set=ws)
    lf = lfr.converge()
    # the record makes `lfsim observe lightfield.exr --store embryo.lfs` reproduce this run
    record = RenderRecord.of(store, lfr.placement, tf, settings, ws, frames=len(lf.frames))
    write_lightfield(out / "lightfield.exr", lf.images, display, lf.views, render=record)
    save_png(out / "projectors.png",
             contact_sheet(lf.images, views=lf.views, downsample=max(1, nx // 200)))
    return lfr, lf


# -- 3. observers ----------------------------------------------------------------------------
def eye_row(display, n: int = N_EYES) -> np.ndarray:
    """``n`` eyes at ``V``'s height and distance from one edge of the viewing zone there to the
    other (``Display.viewing_zone``), (n, 3) m; all at ``V_x`` if the zone is empty there."""
    lo, hi = display.viewing_zone(display.observer_distance)
    xs = np.linspace(lo, hi, n) if hi > lo else np.full(n, display.observer_x)
    return np.array([[x, display.observer_height, display.observer_distance] for x in xs])


def common_fov(display, eyes, resolution) -> float:
    """One horizontal field of view (deg) wide enough for every eye to see the whole screen (one
    field of view lets the ideal views of all eyes converge as one batch)."""
    from lfsim.observer import EyeCamera

    return max(EyeCamera(tuple(e), resolution=resolution).auto_fov_deg(display.screen_size)
               for e in eyes)


def cameras(eyes, resolution, fov_deg):
    from lfsim.observer import EyeCamera

    return [EyeCamera(tuple(e), resolution=resolution, fov_x_deg=fov_deg) for e in eyes]


def observe(display, images, renderer, cams, out: Path) -> list[dict]:
    """Predicted and ideal view of each eye, metrics and error maps; ``eyes.png``."""
    from lfsim.observer import eye_metrics, ideal_views, perceived_views, write_error_maps

    w, h = cams[0].resolution
    print(f"[3/5] predicting the views of {len(cams)} eyes ({w}x{h} px)")
    seen = perceived_views(display, images, cams)
    ideal = ideal_views(renderer, cams, display.screen_size)
    records = []
    for k, (cam, p, i) in enumerate(zip(cams, seen, ideal)):
        m = eye_metrics(p, i, cam, display.screen_size)
        maps = write_error_maps(out, f"eye_{k:02d}", p, i, ppd=m["flip_ppd"])
        records.append({"eye": list(cam.position), **m, "fov_deg": cam.fov_x_deg,
                        "files": sorted(q.name for q in maps.values())})
    plot_eyes(seen, ideal, records, out / "eyes.png")
    return records


def plot_eyes(seen, ideal, records, path: Path) -> None:
    """One row per eye: predicted view, ideal view, |difference| (sRGB, common exposure)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from lfsim.display_model import to_srgb8
    from lfsim.observer import difference_map

    peak = max(float(np.max(ideal)), 1e-12)
    k, (h, w) = len(records), seen.shape[1:3]
    fig = Figure(figsize=(9.0, 3.0 * k * h / w + 0.8), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(f"eye images {w}x{h} px, FLIP at {records[0]['flip_ppd']:.3g} px/deg",
                 fontsize=8)
    for r, (p, i, rec) in enumerate(zip(seen, ideal, records)):
        x, y, z = rec["eye"]
        panels = [(to_srgb8(p / peak), f"predicted, eye ({x:+.3f}, {y:g}, {z:g}) m"),
                  (to_srgb8(i / peak), f"ideal: PSNR {rec['psnr']:.1f} dB, SSIM {rec['ssim']:.3f}"),
                  (difference_map(p, i) / peak, f"|predicted - ideal|, FLIP {rec['flip']:.3f}")]
        for c, (img, title) in enumerate(panels):
            ax = fig.add_subplot(k, 3, 3 * r + c + 1)
            ax.imshow(img, cmap="magma" if img.ndim == 2 else None, vmin=0, vmax=1 if c else None)
            ax.set_title(title, fontsize=7)
            ax.set_axis_off()
    fig.savefig(path)


# -- 4. viewing zone -------------------------------------------------------------------------
def zone_grid(display, eyes, grid) -> tuple[np.ndarray, np.ndarray]:
    """Eye ``x`` across the display's FOV at ``V_z`` plus the eyes' own ``x``; distances
    ``0.75 V_z .. 1.5 V_z`` plus ``V_z``: every eye of stage 3 is a cell of the map."""
    n_x, n_z = grid
    vz = display.observer_distance
    half = vz * math.tan(display.fov / 2)
    xs = np.union1d(np.linspace(-half, half, n_x) + display.observer_x, eyes[:, 0])
    zs = np.union1d(np.linspace(0.75 * vz, 1.5 * vz, n_z), [vz])
    return xs, zs


def map_zone(display, images, renderer, xs, zs, resolution, fov_deg, out: Path):
    """Metrics over the grid ``xs`` x ``zs`` at ``V_y`` with the eyes' resolution and field of
    view; ``zone.png/json``."""
    from lfsim.observer import plot_zone_map, viewing_zone_map

    print(f"[4/5] mapping the viewing zone: {len(xs)} x {len(zs)} eyes "
          f"({resolution[0]}x{resolution[1]} px)")
    zone = viewing_zone_map(display, images, renderer, xs, zs, resolution=resolution,
                            fov_deg=fov_deg, with_flip=True)
    plot_zone_map(zone, out / "zone.png")
    zone.write_json(out / "zone.json")
    return zone


# -- 5. summary ------------------------------------------------------------------------------
def write_summary(out: Path, record: dict) -> str:
    """``summary.json`` (everything) and ``summary.txt`` (the short account, also returned)."""
    (out / "summary.json").write_text(json.dumps(record, indent=1, default=str))
    lf, st = record["lightfield"], record["store"]
    lines = [f"lfsim demo on {record['backend']} ({record['mode']}), {record['seconds']:.1f} s",
             f"store   {st['path']}: {st['bricks']} bricks, {100 * st['empty_fraction']:.0f} % "
             f"empty, {st['bytes_on_disk'] / 2**20:.1f} MiB",
             f"display {record['display_name']}: {record['projectors']} projectors rendered at "
             f"{lf['resolution'][0]}x{lf['resolution'][1]}, {lf['frames']} frames, "
             f"{lf['bricks']} bricks in the working set",
             f"eyes    {record['eye_resolution'][0]}x{record['eye_resolution'][1]} px, "
             f"FOV {record['eye_fov_deg']:.1f} deg, FLIP at {record['eyes'][0]['flip_ppd']:.3g} "
             "px/deg (zone.png: the same eyes, resolution and FOV)",
             "        (x, y, z) m            PSNR dB   SSIM    FLIP"]
    lines += [f"        ({e['eye'][0]:+.3f}, {e['eye'][1]:g}, {e['eye'][2]:g})  "
              f"{e['psnr']:7.2f}  {e['ssim']:.4f}  {e['flip']:.4f}" for e in record["eyes"]]
    best = record["zone"]["best_ssim"]
    lines.append("zone    no eye of the grid is inside the viewing zone" if best is None else
                 f"zone    best SSIM inside the viewing zone at x = {best['x']:+.3f} m, "
                 f"z = {best['z']:g} m")
    lines.append("stages  " + ", ".join(f"{k} {v:.1f} s" for k, v in record["stage_seconds"].items()))
    lines.append(f"files   in {out}/: " + ", ".join(record["files"]))
    text = "\n".join(lines)
    (out / "summary.txt").write_text(text + "\n")
    return text


# -- the job -------------------------------------------------------------------------------------
def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default=str(REPO / "data" / "embryo" / "embryo.slc"))
    ap.add_argument("--out", default=str(REPO / "demo_out"))
    ap.add_argument("--empty-below", type=float, default=12.0)
    ap.add_argument("--display", default="holovizio72", help="display preset or TOML file")
    ap.add_argument("--tf", default="moderately_opaque", help="transfer function preset or TOML")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--full", action="store_true", help="the display's full projector resolution")
    g.add_argument("--quick", action="store_true", help="tiny sizes (smoke test)")
    return ap.parse_args(argv)


def draw_rig(display, store, placement, eyes, out: Path) -> None:
    """rig.png: the display as built (screen, mirrors, physical and mirrored projectors, frusta,
    the model's box, the viewing zone, V and the demo's eyes), drawn off-screen with pyvista."""
    from lfsim.display_model import rig_picture

    print("      drawing the rig: rig.png")
    rig_picture(display, out / "rig.png", placement=placement, model_shape=tuple(store.layout.shape),
                model_spacing=tuple(store.manifest["source"]["spacing_xyz"]), eyes=eyes)


def walk_video(store_path: Path, out: Path, mode: str) -> dict:
    """walk.mp4: an eye walking across the viewing zone while the model turns 30°, its predicted
    view beside the ideal one (``lfsim.sequence``, quincunx frame reconstruction), H.264."""
    from lfsim.sequence import parse_sequence, run_sequence

    print("      a walking observer: walk.mp4")
    size, fps = ([64, 48], 8.0) if mode != "full" else ([200, 150], 12.0)
    doc = {"mode": "lightfield", "fps": fps, "duration": 2.0, "psnr_every": 0,
           "reconstruction": "quincunx",
           "display": {"preset": "holovizio72", "resolution": size},
           "eye": {"width": 96, "height": 54},
           "keyframe": [{"time": 0.0, "eye": [-0.3, 0.0, 2.2], "model": {"rotation_deg": [0, -15, 0]}},
                        {"time": 2.0, "eye": [0.3, 0.0, 2.2], "model": {"rotation_deg": [0, 15, 0]}}]}
    walk = out / "walk"
    if walk.exists():
        shutil.rmtree(walk)
    (out / "walk.mp4").unlink(missing_ok=True)
    stats = run_sequence(parse_sequence(doc, store=store_path), walk, video=out / "walk.mp4")
    return {"video": "walk.mp4", "frames": stats.get("frames"), "fps": fps}


def run(args) -> str:
    from lfsim import backend
    from lfsim.display_model import Display
    from lfsim.renderer import TransferFunction

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    mode = "quick" if args.quick else "full" if args.full or backend.current() == "cuda" else "cpu"
    proj_res, eye_res, grid = SIZES[mode]
    display, tf = Display.load(args.display), TransferFunction.load(args.tf)
    times, t0 = {}, time.perf_counter()

    store, store_info = build_store(Path(args.volume), out, args.empty_below)
    times["store"] = time.perf_counter() - t0
    lfr, lf = render_light_field(store, display, tf, proj_res, out)
    times["light field"] = time.perf_counter() - t0 - sum(times.values())
    try:
        row = eye_row(display)
        draw_rig(display, store, lfr.placement, row, out)
        xs, zs = zone_grid(display, row, grid)
        fov = common_fov(display, [(x, display.observer_height, z) for x in xs for z in zs],
                         eye_res)
        eyes = observe(display, lf.images, lfr.renderer, cameras(row, eye_res, fov), out)
        times["eyes"] = time.perf_counter() - t0 - sum(times.values())
        zone = map_zone(display, lf.images, lfr.renderer, xs, zs, eye_res, fov, out)
        times["zone"] = time.perf_counter() - t0 - sum(times.values())
    finally:
        lfr.close()
    walk = walk_video(store.path, out, mode)
    times["video"] = time.perf_counter() - t0 - sum(times.values())

    print("[5/5] writing the summary")
    total = lf.summary()["total"]
    record = {
        "backend": backend.current(), "mode": mode, "seconds": time.perf_counter() - t0,
        "stage_seconds": times, "display_name": display.name, "display": repr(display),
        "projectors": display.projector_count, "renderer": repr(lfr),
        "store": {"path": str(store.path), **{k: store_info[k] for k in
                  ("bricks", "empty_fraction", "bytes_on_disk", "quantization_error_level0")}},
        "lightfield": {"resolution": list(lf.resolution), "frames": len(lf.frames),
                       "bricks": total.get("working_set_bricks"), "total": total},
        "walk": walk, "eyes": eyes, "eye_resolution": list(eye_res), "eye_fov_deg": fov, "zone": zone.to_dict(),
        "files": sorted(p.name for p in out.iterdir() if p.is_file() or p.suffix == ".lfs")}
    record["files"] = sorted(set(record["files"]) | {"summary.txt", "summary.json"})
    return write_summary(out, record)


def main(argv=None) -> int:
    from lfsim.errors import LfsimError

    args = parse_args(argv)
    try:
        print("\n" + run(args))
    except LfsimError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
