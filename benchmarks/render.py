"""Out-of-core rendering: converged frame times and working sets at 1 voxel/pixel (prints JSON).

For each store (a real 256³ volume, and the 4K³-class zoomed store when given) and each transfer
function (moderately opaque, transparent), the renderer converges on a 1024×576 view, then renders
``--repeats`` more frames of the converged cut. Reported:

- median frame time (working-set update + kernel) and kernel-only time, in ms and Hz;
- working-set bricks with and without visibility culling (the seed at 1024×576: 4553 → 1554 bricks
  almost opaque, 4620 → 3290 more transparent);
- stackless vs kd-restart traversal, measured on the same converged cut in the same run;
- the frame with the working-set update overlapping the kernel (``VolumeRenderer(overlap=True)``).

Usage::

    python benchmarks/render.py [--store S.lfs ...] [--size 1024x576] [--repeats 5] [--backend cuda]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def converged_stats(store, tf, camera, m, *, culling: bool, traversal: str, repeats: int,
                    cache_mb: float, atlas: str = "auto", overlap: bool = False) -> dict:
    from lfsim.renderer import RenderSettings, View, VolumeRenderer, WorkingSetSettings

    ws = WorkingSetSettings(cache_bytes=int(cache_mb * 2**20), atlas=atlas)
    with VolumeRenderer(store, tf, settings=RenderSettings(traversal=traversal), working_set=ws,
                        culling=culling, module=m, overlap=overlap) as r:
        rays, views = camera.rays(m), [View.of_camera(camera)]
        t0 = time.perf_counter()
        frames = r.converge(rays, views, max_frames=200)
        converge_s = time.perf_counter() - t0
        steady = [r.frame(rays, views) for _ in range(repeats)]
    total = [f.timings_ms["total"] for f in steady]
    last = steady[-1]
    if overlap:          # the working-set update runs beside the kernel: no kernel-only time
        med = lambda k: round(statistics.median(f.timings_ms[k] for f in steady), 2)  # noqa: E731
        return {"culling": culling, "traversal": traversal, "atlas": atlas, "overlap": True,
                "frames_to_converge": len(frames), "converge_s": round(converge_s, 2),
                "frame_ms_median": round(statistics.median(total), 2),
                "hz": round(1e3 / statistics.median(total), 1),
                "launch_ms_median": med("launch"), "working_set_ms_median": med("working_set"),
                "wait_ms_median": med("wait"), "working_set_bricks": last.stats.working_set_bricks,
                "nodes": last.stats.nodes}
    kernel = [f.timings_ms["render"] for f in steady]
    samples = int(np.asarray(last.output.samples, np.int64).sum())
    return {"culling": culling, "traversal": traversal, "atlas": atlas,
            "frames_to_converge": len(frames),
            "converge_s": round(converge_s, 2),
            "frame_ms_median": round(statistics.median(total), 2),
            "kernel_ms_median": round(statistics.median(kernel), 2),
            "working_set_ms_median": round(statistics.median(
                f.timings_ms["working_set"] for f in steady), 2),
            "working_set_stages_ms": {k: round(statistics.median(f.stats.timings_ms.get(k, 0.0)
                                                                 for f in steady), 3)
                                      for k in last.stats.timings_ms},
            "hz": round(1e3 / statistics.median(total), 1),
            "working_set_bricks": last.stats.working_set_bricks,
            "visible_bricks": last.stats.visible_bricks, "nodes": last.stats.nodes,
            "bits_per_node": last.stats.bits_per_node,
            "samples": samples, "msamples_per_s": round(samples / statistics.median(kernel) / 1e3, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", action="append", help="store(s) to render (default: build the "
                    "bundled embryo 256³ store in a temp dir)")
    ap.add_argument("--size", default="1024x576")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--backend", default=None)
    ap.add_argument("--cache-mb", type=float, default=600.0)
    ap.add_argument("--tf", default="moderately_opaque,transparent")
    ap.add_argument("--eye", default="0.3,0.25,1.6")
    ap.add_argument("--compare-atlas", action="store_true",
                    help="also render with the other atlas layout (texture vs array)")
    args = ap.parse_args()

    from lfsim import backend
    from lfsim.renderer import PinholeCamera, TransferFunction

    m = backend.array_module(args.backend) if args.backend else backend.array_module()
    w, h = (int(v) for v in args.size.split("x"))
    eye = tuple(float(v) for v in args.eye.split(","))
    camera = PinholeCamera(position=eye, target=(0, 0, 0), fov_y_deg=30, width=w, height=h)
    stores = args.store or [str(_embryo_store())]
    results = []
    for store in stores:
        for tf_name in args.tf.split(","):
            tf = TransferFunction.preset(tf_name)
            runs = [converged_stats(store, tf, camera, m, culling=c, traversal=t,
                                    repeats=args.repeats, cache_mb=args.cache_mb)
                    for c, t in ((True, "stackless"), (False, "stackless"), (True, "kd_restart"))]
            runs.append(converged_stats(store, tf, camera, m, culling=True, traversal="stackless",
                                        repeats=args.repeats, cache_mb=args.cache_mb, overlap=True))
            if args.compare_atlas:
                runs.append(converged_stats(store, tf, camera, m, culling=True,
                                            traversal="stackless", repeats=args.repeats,
                                            cache_mb=args.cache_mb, atlas="array"))
                runs.append(converged_stats(store, tf, camera, m, culling=True,
                                            traversal="stackless", repeats=args.repeats,
                                            cache_mb=args.cache_mb, atlas="texture"))
            stackless, kd = runs[0], runs[2]
            results.append({"store": store, "tf": tf_name, "runs": runs,
                            "culling_bricks": [runs[1]["working_set_bricks"],
                                               runs[0]["working_set_bricks"]],
                            "stackless_over_kd_restart_speed": round(
                                kd["kernel_ms_median"] / stackless["kernel_ms_median"], 3)})
    print(json.dumps({"benchmark": "render", "backend": backend.current(), "size": [w, h],
                      "machine": os.uname().nodename, "results": results}, indent=1))


def _embryo_store() -> Path:
    import tempfile

    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import open_volume

    out = Path(tempfile.mkdtemp()) / "embryo.lfs"
    preprocess(open_volume(REPO / "data" / "embryo" / "embryo.slc"), out, BuildParams(empty_below=12.0))
    return out


if __name__ == "__main__":
    main()
