"""An inspection sequence frame by frame, with and without quincunx reconstruction (prints JSON).

The sequence (issue 15): the view orbits the model at 90°/s, zooms in and out (camera distance
2.4 → 1.5 → 2.4 m over the run), and a context-preserving probe moves through the volume
(x −0.35 → +0.35 m). Desktop: the orbit is the camera's (the same relative motion as rotating
the model, and the camera's rays are array arguments of the frozen kernel). Light field: the
model rotates on the display (Placement keys) and zooms by its scale (60–100 % of the
workspace-filling placement). Each mode runs twice, full
frames and quincunx reconstruction (1 of 4 sub-frames ray-cast per frame, SPEC §5); reported per
run: median frame-to-frame time (``frame_ms``: poses + working set + kernel + reconstruction +
image read-back; the first 8 frames, warm-up and first loads, left out), kernel time, fps,
PSNR against a converged full render every ``--psnr-every`` frames (the quincunx blur in motion
plus the level-of-detail lag), and the speed-up beside the seed's 2.15–3.3×. Then a long tiny
run (``--rss-frames``, default 1000 at 64×36) prints RSS at frames 10, 100, 1000.

Usage::

    python benchmarks/sequence.py [--store S.lfs] [--size 256x144] [--lf-size 100x75]
        [--lf-views 0,9,18,...|all] [--frames 60] [--rss-frames 1000] [--out results.json]
        [--voxels-per-pixel V] [--modes desktop,lightfield]
    LFSIM_BACKEND=cuda python benchmarks/sequence.py --store 4k.lfs --size 1024x576 \\
        --lf-size 800x600 --lf-views all --frames 240

(The bundled embryo 256³ is preprocessed into a temporary store when ``--store`` is not given.)
Each run also reports the median of every working-set stage (``working_set_stages_ms``:
visibility, upload, cut, pin, request, index; the frames' ``timings_ms``).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def inspection(frames: int, fps: float, mode: str, size, views, recon: str, psnr_every: int,
               cache_mb: float, probe: bool = True, fit_scale: float = 0.3,
               voxels_per_pixel: float | None = None, overlap: bool = False) -> dict:
    """The sequence document (see the module docstring) as the dict of a sequence TOML."""
    duration = frames / fps
    times = np.linspace(0.0, duration, max(int(duration * 10), 2) + 1)     # a key every 0.1 s
    angle = np.radians(90.0) * times                                        # 90°/s
    zoom = 0.5 - 0.5 * np.cos(2 * np.pi * times / duration)                 # 0 → 1 → 0
    probe = [{"type": "probe", "centre": [-0.35 + 0.7 * t / duration, 0.0, 0.0],
              "radius": 0.15, "axis": [0.0, 0.0, -1.0]} for t in times]
    doc = {"fps": fps, "duration": duration, "mode": mode, "interpolation": "catmull_rom",
           "reconstruction": recon, "psnr_every": psnr_every, "tf": "moderately_opaque",
           "overlap": overlap,
           "working_set": {"cache_bytes": int(cache_mb * 2**20),
                           **({"voxels_per_pixel": voxels_per_pixel} if voxels_per_pixel else {})},
           "keyframe": []}
    for t, a, z, tool in zip(times, angle, zoom, probe):
        key = {"time": float(t), **({"tools": [tool]} if probe else {})}
        if mode == "desktop":
            r = 2.4 - 0.9 * z
            key["camera"] = {"position": [float(r * np.sin(a)), 0.3, float(r * np.cos(a))],
                             "target": [0.0, 0.0, 0.0]}
        else:
            key["model"] = {"rotation_deg": [0.0, float(np.degrees(a)) % 360.0, 0.0],
                            "scale": float(fit_scale * (0.6 + 0.4 * z))}
        doc["keyframe"].append(key)
    if mode == "desktop":
        doc["camera"] = {"width": size[0], "height": size[1], "fov_y_deg": 30.0}
    else:
        doc["display"] = {"preset": "holovizio72", "resolution": list(size),
                          **({"views": views} if views is not None else {})}
    return doc


def run(doc: dict, store: Path) -> dict:
    from lfsim.sequence import parse_sequence, run_sequence

    spec = parse_sequence(doc, store=store)
    with tempfile.TemporaryDirectory() as tmp:
        summary = run_sequence(spec, Path(tmp) / "out")
        lines = [json.loads(s) for s in (Path(tmp) / "out" / "frames.jsonl").read_text().split("\n")
                 if s]
    warm = lines[8:] if len(lines) > 16 else lines[len(lines) // 2:]
    frame_ms = statistics.median(s["frame_ms"] for s in warm)
    psnr = [s["psnr_db"] for s in lines if "psnr_db" in s]
    finite = [p for p in psnr if p is not None]
    return {"frames": len(lines), "median_frame_ms": round(frame_ms, 3),
            "fps_frame_to_frame": round(1e3 / frame_ms, 2),
            "median_render_ms": _median(s["render_ms"] for s in warm),
            "median_working_set_ms": _median(s["working_set_ms"] for s in warm),
            "median_wait_ms": _median(s.get("wait_ms") for s in warm),
            "working_set_stages_ms": _stage_medians(warm),
            "psnr_vs_converged_db": {"median": round(statistics.median(finite), 2) if finite
                                     else None, "min": min(finite) if finite else None,
                                     "identical_frames": psnr.count(None), "sampled": len(psnr)},
            "bricks_loaded": summary["bricks_loaded"], "max_missing": summary["max_missing"],
            "peak_rss_mb": summary["peak_rss_mb"]}


def _median(values) -> float | None:
    """Median of the finite values (an overlapped frame has no separate kernel time), or None."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    return round(statistics.median(v), 3) if v else None


def _stage_medians(lines: list[dict]) -> dict:
    """Median ms of each working-set stage (visibility, upload, cut, pin, request, index)."""
    stages = [s.get("working_set_stages_ms", {}) for s in lines]
    names = dict.fromkeys(k for st in stages for k in st)
    return {k: round(statistics.median(st.get(k, 0.0) for st in stages), 3) for k in names}


def compare(doc_of, store, overlap: bool = False) -> dict:
    full, quincunx = run(doc_of("none", False), store), run(doc_of("quincunx", False), store)
    out = {"full": full, "quincunx": quincunx,
           "speedup_frame_to_frame": round(full["median_frame_ms"] / quincunx["median_frame_ms"], 2),
           "speedup_kernel": round(full["median_render_ms"] / quincunx["median_render_ms"], 2),
           "seed_speedup": [2.15, 3.3]}
    if overlap:      # the working set updated while the kernel runs (one frame behind)
        for name, recon in (("full_overlap", "none"), ("quincunx_overlap", "quincunx")):
            out[name] = run(doc_of(recon, True), store)
            plain = out[name.removesuffix("_overlap")]
            out[name]["speedup_over_" + name.removesuffix("_overlap")] = round(
                plain["median_frame_ms"] / out[name]["median_frame_ms"], 2)
    return out


def rss_run(frames: int, store: Path) -> dict:
    doc = inspection(frames, 30.0, "desktop", (64, 36), None, "quincunx", 0, 64)
    from lfsim.sequence import parse_sequence, run_sequence

    spec = parse_sequence(doc, store=store)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        s = run_sequence(spec, Path(tmp) / "out")
        wall = time.perf_counter() - t0
    return {"frames": frames, "size": [64, 36], "rss_mb": s["rss_mb"],
            "peak_rss_mb": s["peak_rss_mb"], "wall_s": round(wall, 1),
            "median_frame_ms": s["median_frame_ms"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", default=None, help="brick store (default: the bundled embryo)")
    ap.add_argument("--size", default="256x144", help="desktop image WxH")
    ap.add_argument("--lf-size", default="100x75", help="light-field view WxH")
    ap.add_argument("--lf-views", default="0,9,18,27,36,45,54,63",
                    help="projector indices, or 'all'")
    ap.add_argument("--frames", type=int, default=60, help="frames per timed run (30 fps)")
    ap.add_argument("--psnr-every", type=int, default=10)
    ap.add_argument("--rss-frames", type=int, default=1000, help="0: skip the RSS run")
    ap.add_argument("--cache-mb", type=float, default=600.0)
    ap.add_argument("--no-probe", action="store_true",
                    help="leave the probe out (then only the camera moves on the desktop; a "
                    "moving probe or model replays the frozen kernel as well)")
    ap.add_argument("--voxels-per-pixel", type=float, default=None,
                    help="working-set level-of-detail target (default 1; 4 at 256x144 refines as "
                    "far as 1 at 1024x576: the GPU run's cut on a small CPU run)")
    ap.add_argument("--modes", default="desktop,lightfield", help="which runs: desktop, lightfield")
    ap.add_argument("--overlap", action="store_true",
                    help="also run both with the working set updated during the kernel")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()
    modes = set(args.modes.split(","))

    from lfsim import backend

    size = tuple(int(v) for v in args.size.lower().split("x"))
    lf_size = tuple(int(v) for v in args.lf_size.lower().split("x"))
    views = None if args.lf_views == "all" else [int(v) for v in args.lf_views.split(",")]
    store = Path(args.store) if args.store else _embryo_store()
    result = {"benchmark": "sequence", "backend": backend.current(), "store": str(store),
              "sequence": "orbit 90°/s, zoom 2.4→1.5→2.4 m, probe moving through the volume",
              "frames": args.frames, "probe": not args.no_probe,
              "voxels_per_pixel": args.voxels_per_pixel or 1.0}
    vpp = args.voxels_per_pixel
    if "desktop" in modes:
        result["desktop"] = {"size": list(size), **compare(
            lambda r, ov: inspection(args.frames, 30.0, "desktop", size, None, r, args.psnr_every,
                                     args.cache_mb, not args.no_probe, voxels_per_pixel=vpp,
                                     overlap=ov), store, args.overlap)}
    if "lightfield" in modes:
        fit = _fit_scale(store)        # zoom between 60 % and 100 % of the workspace-filling size
        result["lightfield"] = {"size": list(lf_size), "views": views or "all", **compare(
            lambda r, ov: inspection(args.frames, 30.0, "lightfield", lf_size, views, r,
                                     args.psnr_every, args.cache_mb, not args.no_probe, fit,
                                     voxels_per_pixel=vpp, overlap=ov), store, args.overlap)}
    if args.rss_frames:
        result["rss"] = rss_run(args.rss_frames, store)
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


def _fit_scale(store: Path) -> float:
    from lfsim.display_model import Display, default_placement
    from lfsim.store import BrickStore

    return default_placement(BrickStore(store), Display.preset("holovizio72")).scale


def _embryo_store() -> Path:
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import open_volume

    out = Path(tempfile.mkdtemp()) / "embryo.lfs"
    preprocess(open_volume(REPO / "data" / "embryo" / "embryo.slc"), out,
               BuildParams(empty_below=12.0))
    return out


if __name__ == "__main__":
    main()
