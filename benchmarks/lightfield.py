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
  kernel over every view's rays + the per-view stats, synchronised; the images stay on the
  device), plus the stage timings of the best frame; ``readback_ms``: copying one frame's images
  to NumPy, which only a caller that writes or inspects them pays;
* ``dense_in_core`` (``--dense-level L``): the same rays marched through level ``L`` held densely
  (no octree), its median frame time and its ratio to the octree frame's;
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
# the shared real volumes (LFSIM_SHARED_VOLUMES: a copy elsewhere, e.g. on a GPU machine)
VOLUMES = Path(os.environ.get("LFSIM_SHARED_VOLUMES", REPO.parent / "shared" / "data" / "volumes"))


def needed_keys(lfr) -> np.ndarray:
    """Keys of the bricks the renderer's cut uses now."""
    cut = lfr.renderer.ws.cut
    return cut.keys[cut.needs]


def steady_frames(lfr, repeat: int) -> tuple[list[float], object]:
    """Frame times (ms) of ``repeat`` frames and the fastest frame (the others are dropped at
    once: a full light field holds ~1 GB on the device)."""
    import drjit as dr
    times, best = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        lf = lfr.frame()
        dr.sync_thread()
        times.append((time.perf_counter() - t0) * 1e3)
        if times[-1] == min(times):
            best = lf
        del lf
    return times, best


def dense_comparison(level: int, lfr, repeat: int) -> dict:
    """The same rays marched through one store level held densely in core
    (:func:`~lfsim.renderer.render_reference`: no octree, no empty-space skipping, one level,
    the renderer's step in that level's voxels, its shading and early termination): the plain
    march the out-of-core kernel is compared with."""
    import drjit as dr
    from lfsim.renderer import DenseVolume, VolumeGeometry, render_reference
    store, r = lfr.store, lfr.renderer
    t0 = time.perf_counter()
    values = np.nan_to_num(store.assemble_level(level), nan=0.0)
    volume = DenseVolume(values, lfr.module)
    load_s = time.perf_counter() - t0
    # a level-L voxel spans 2^L level-0 voxels from the same corner
    geometry = VolumeGeometry(values.shape, r.geometry.voxel_to_world
                              @ np.diag([2.0 ** level] * 3 + [1.0]))
    times, samples = [], 0
    for k in range(repeat + 1):                   # the first traces and compiles
        t0 = time.perf_counter()
        _, s = render_reference(lfr.rays, volume, r.ptf, geometry, r.caster.settings)
        dr.sync_thread()
        if k:
            times.append((time.perf_counter() - t0) * 1e3)
        samples = s
    n = int(np.asarray(dr.sum(lfr.module.UInt64(samples)))[0])
    return {"level": level, "shape_zyx": list(values.shape), "load_s": round(load_s, 2),
            "frame_ms_median": round(statistics.median(times), 2), "samples": n}


def readback_ms(frame) -> float:
    """Time to copy the frame's images to NumPy (what a caller that writes or inspects them
    pays once; the frame itself leaves them on the device)."""
    t0 = time.perf_counter()
    _ = frame.images
    return (time.perf_counter() - t0) * 1e3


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
    ap.add_argument("--dense-level", type=int, default=None,
                    help="also march the same rays through this store level held densely in a "
                         "3-D texture (the in-core baseline; e.g. 3 = 512³ of the 4K³ store)")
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
            times, best = steady_frames(lfr, args.repeat)
            copy_ms = readback_ms(best)
            dense = (None if args.dense_level is None
                     else dense_comparison(args.dense_level, lfr, args.repeat))
            description = repr(lfr)
        best_ms = min(times)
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
                     "median": round(statistics.median(times), 2),
                     "stages_of_best": summary["total"]["timings_ms"]},
        "readback_ms": round(copy_ms, 2),
        "dense_in_core": dense and {**dense, "over_octree_median": round(
            dense["frame_ms_median"] / statistics.median(times), 3)},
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
