"""Light-field frame time of one render process owning all projectors, and what sharing its working
set saves (prints JSON; ``--out`` also writes it).

A real 256³ volume (default the embryo scan; ``--volume NAME`` for another one in
shared/data/volumes) is bricked (``--brick``, apron 2, bricks below ``--empty-below`` empty) into a
temporary store and placed with :meth:`Placement.fit` in the HoloVizio-class display
(``holovizio72``: 72 projectors, Φ = 0.8°, s0 = 1.5 mm). The display is reduced on the CPU:

* default: all 72 projectors at ``--size`` (100×75; the working set still follows the display's
  s0, so it is the full display's);
* ``--full``: the real 800×600 per projector (34.6 MPixel; meant for the GPU).

Measured, all for the converged working set (one cache, one cut, one index for all views):

* ``frame_ms``: best and median of ``--repeat`` steady-state frames (working-set update + one
  kernel over every view's rays, synchronised), plus the stage timings of the best frame;
* per view: samples, leaf visits, rays hitting the volume and its estimated share of the render
  time (its share of samples + leaf visits: one kernel renders all views);
* ``working_set``: bricks of the shared cut against each projector rendered alone until converged
  (``--single`` picks which, default all): the sum of their working sets (what separate processes
  would load) and the size of their union (what the shared cut must hold at least).

    .venv/bin/python benchmarks/lightfield.py --out benchmarks/results/lightfield_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
VOLUMES = REPO.parent / "shared" / "data" / "volumes"


def needed_keys(lfr) -> np.ndarray:
    """Keys of the bricks the renderer's cut uses now."""
    cut = lfr.renderer.ws.cut
    return cut.keys[cut.needs]


def steady_frames(lfr, repeat: int) -> list:
    import drjit as dr
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        lf = lfr.frame()
        dr.sync_thread()
        out.append(((time.perf_counter() - t0) * 1e3, lf))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default="embryo")
    ap.add_argument("--store", default=None, help="use this store instead of bricking --volume")
    ap.add_argument("--brick", type=int, default=32)
    ap.add_argument("--empty-below", type=float, default=6.0)
    ap.add_argument("--display", default="holovizio72")
    ap.add_argument("--size", default="100x75", help="WIDTHxHEIGHT per projector (reduced display)")
    ap.add_argument("--full", action="store_true", help="the display's own resolution (800x600)")
    ap.add_argument("--tf", default="moderately_opaque")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--single", default=None, help="views rendered alone, e.g. 0-71 (default all)")
    ap.add_argument("--backend", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from lfsim import backend
    name = backend.select(args.backend)
    from lfsim.display_model import Display, LightFieldRenderer, parse_views
    from lfsim.renderer import TransferFunction
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import NpySource

    display = Display.preset(args.display)
    size = None if args.full else tuple(int(v) for v in args.size.split("x"))
    tf = TransferFunction.load(args.tf)
    singles = (list(range(display.projector_count)) if args.single is None
               else parse_views(args.single, display.projector_count))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        if args.store:
            store = Path(args.store)
        else:
            store = Path(tmp) / f"{args.volume}.lfs"
            preprocess(NpySource(VOLUMES / args.volume / f"{args.volume}.npy"), store,
                       BuildParams(brick=args.brick, empty_below=args.empty_below))
        build_s = time.perf_counter() - t0

        # ---- all views in one process --------------------------------------------------------
        with LightFieldRenderer(store, display, tf, resolution=size) as lfr:
            t0 = time.perf_counter()
            conv = lfr.converge()
            converge_s = time.perf_counter() - t0
            shared = needed_keys(lfr)
            runs = steady_frames(lfr, args.repeat)
            description = repr(lfr)
        best_ms, best = min(runs, key=lambda r: r[0])
        summary = best.summary()
        summary.pop("history")

        # ---- each view alone ---------------------------------------------------------------------
        alone, union = [], np.zeros(0, np.uint32)
        for v in singles:
            with LightFieldRenderer(store, display, tf, views=[v], resolution=size) as one:
                lf = one.converge()
                keys = needed_keys(one)
            union = np.union1d(union, keys)
            alone.append({"view": v, "working_set_bricks": len(keys), "frames": len(lf.frames)})

    nx, ny = best.resolution
    report = {
        "benchmark": "lightfield", "backend": name, "machine": os.uname().nodename,
        "volume": args.volume, "brick": args.brick, "display": args.display,
        "views": len(best.views), "resolution": [nx, ny], "megapixels": len(best.views) * nx * ny / 1e6,
        "reduced": not args.full, "renderer": description, "build_s": round(build_s, 2),
        "converge": {"frames": len(conv.frames), "seconds": round(converge_s, 2)},
        "frame_ms": {"best": round(best_ms, 2),
                     "median": round(statistics.median(r[0] for r in runs), 2),
                     "stages_of_best": summary["total"]["timings_ms"]},
        "total": {k: summary["total"][k] for k in ("working_set_bricks", "visible_bricks", "nodes",
                                                   "bits_per_node", "resident", "cache_bytes",
                                                   "samples", "leaves")},
        "per_view": summary["per_view"],
        "working_set": {
            "shared_bricks": int(len(shared)),
            "single_views": len(singles),
            "sum_of_single_view_bricks": int(sum(a["working_set_bricks"] for a in alone)),
            "union_of_single_view_bricks": int(len(union)),
            "single_view_bricks_in_shared": int(np.isin(union, shared).sum()),
            "per_view_alone": alone},
    }
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
