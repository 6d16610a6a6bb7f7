"""Ray-caster kernel speed: frame time of the octree renderer at full resolution, stackless against
kd-restart traversal, and samples/s against the dense reference on the same view (prints JSON).

The embryo 256³ scan is bricked (32³ + apron 2, bricks whose voxels are all below ``--empty-below``
are empty) into a temporary store; the whole level-0 cut is uploaded; a pinhole camera
(``--width`` × ``--height``, 30° field of view) looks at the centred volume from 1.9 m (the
volume's longest edge is 1 m). For each transfer-function preset and traversal the kernel is run
once to compile, then ``--repeat`` times; the best time is reported. Frame time includes tracing
the kernel in Python (a few ms) but not compilation. ``samples`` counts scalar samples (each one
trilinear lookup per level, plus six for the gradient when shaded).

The dense reference marches every ray through the whole box (no empty-space skipping, no octree)
with the same step, shading and early termination, so its samples/s measures the cost of a plain
march, and the octree's the cost of a sample including traversal.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EMBRYO = REPO / "data" / "embryo" / "embryo.slc"          # the bundled scan: runs anywhere


def best_of(fn, repeat: int):
    import drjit as dr
    fn()                                            # compile (or load from the kernel cache)
    dr.sync_thread()
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        dr.sync_thread()                            # kernels run asynchronously
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1024)
    ap.add_argument("--height", type=int, default=576)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--empty-below", type=float, default=6.0)
    ap.add_argument("--presets", default="moderately_opaque,transparent")
    ap.add_argument("--backend", default=None)
    args = ap.parse_args()

    from lfsim import backend
    name = backend.select(args.backend)
    import drjit as dr

    from lfsim.renderer import (
        DenseVolume,
        PinholeCamera,
        PreintegratedTF,
        RayCaster,
        RenderSettings,
        TransferFunction,
        VolumeGeometry,
        full_cut,
        render_reference,
    )
    from lfsim.store import BrickStore, BuildParams, preprocess
    from lfsim.volume import open_volume

    m = backend.array_module()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "embryo.lfs"
        preprocess(open_volume(EMBRYO), out, BuildParams(brick=32, empty_below=args.empty_below),
                   progress=False)
        store = BrickStore(out)
        index, atlas = full_cut(store, 0, m)
        volume = DenseVolume(np.nan_to_num(store.assemble_level(0), nan=0.0), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    cam = PinholeCamera(position=(0.6, 0.5, 1.7), width=args.width, height=args.height, fov_y_deg=30.0)
    pixels = args.width * args.height
    cases = []
    for preset in args.presets.split(","):
        tf = PreintegratedTF.bind(TransferFunction.preset(preset), value_range=store.value_range)
        row = {"preset": preset}
        for traversal in ("stackless", "kd_restart"):
            rc = RayCaster(RenderSettings(traversal=traversal))
            sec, res = best_of(lambda: rc.render(cam.rays(m), index, atlas, tf, geometry),
                               args.repeat)
            n = int(np.asarray(res.samples, np.int64).sum())
            row[traversal] = {"frame_s": round(sec, 4), "fps": round(1 / sec, 3), "samples": n,
                              "msamples_per_s": round(n / sec / 1e6, 2),
                              "mean_leaves_per_ray": round(float(np.asarray(res.leaves).mean()), 2),
                              "visible_bricks": int(np.asarray(res.visibility).sum())}
        settings = RenderSettings(multilevel=False)
        rc = RayCaster(settings)
        sec, res = best_of(lambda: rc.render(cam.rays(m), index, atlas, tf, geometry), args.repeat)
        n = int(np.asarray(res.samples, np.int64).sum())
        row["stackless_single_level"] = {"frame_s": round(sec, 4), "samples": n,
                                         "msamples_per_s": round(n / sec / 1e6, 2)}
        sec, (_, samples) = best_of(
            lambda: render_reference(cam.rays(m), volume, tf, geometry, settings), args.repeat)
        n = int(np.asarray(samples, np.int64).sum())
        row["dense_reference"] = {"frame_s": round(sec, 4), "samples": n,
                                  "msamples_per_s": round(n / sec / 1e6, 2)}
        row["stackless_speedup_over_kd_restart"] = round(
            row["kd_restart"]["frame_s"] / row["stackless"]["frame_s"], 3)
        cases.append(row)
    print(json.dumps({"benchmark": "render_kernel", "backend": name, "machine": os.uname().nodename,
                      "threads": dr.thread_count() if hasattr(dr, "thread_count") else None,
                      "image": [args.width, args.height], "pixels": pixels,
                      "store": {"volume": "embryo 256^3 uint8", "brick": 32,
                                "empty_below": args.empty_below, "nodes": dr.width(index.key),
                                "bricks_uploaded": atlas.uploaded_bricks},
                      "cases": cases}, indent=1))


if __name__ == "__main__":
    main()
