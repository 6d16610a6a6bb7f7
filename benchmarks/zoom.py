"""Throughput of the procedural zoom (ZoomedSource): MVoxel/s per core for reading regions.

Reads ``--reads`` cubic regions of ``--region``³ output voxels at seeded random positions (aligned
to the region size, as a bricking pass reads them) from the k× zoom of a real volume, for each
factor, with and without detail, and prints one JSON object. "Per core" divides by the process's
CPU time (NumPy's element-wise kernels run on one thread), so it does not depend on how many cores
the machine has or how busy they are. The one-off base statistics pass is timed separately.

    .venv/bin/python benchmarks/zoom.py --factors 4 16 --region 256
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np

from lfsim.volume import NpySource, ZoomedSource

DEFAULT_VOLUME = "/work/shared/data/volumes/embryo/embryo.npy"


def bench(zoom: ZoomedSource, region: int, reads: int, seed: int) -> dict:
    """Time ``reads`` region reads; returns MVoxel/s (CPU and wall) and the fraction non-zero."""
    rng = np.random.default_rng(seed)
    grid = [n // region for n in zoom.shape]
    cpu = wall = 0.0
    voxels = nonzero = 0
    for _ in range(reads):
        corner = [int(rng.integers(0, g)) * region for g in grid]
        sl = tuple(slice(c, c + region) for c in corner)
        c0, w0 = time.process_time(), time.perf_counter()
        block = zoom.read(*sl)
        cpu += time.process_time() - c0
        wall += time.perf_counter() - w0
        voxels += block.size
        nonzero += int(np.count_nonzero(block))
    return {"mvoxel_per_s_per_core": round(voxels / cpu / 1e6, 1),
            "mvoxel_per_s_wall": round(voxels / wall / 1e6, 1),
            "ms_per_region": round(1e3 * wall / reads, 1),
            "nonzero_fraction": round(nonzero / voxels, 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default=DEFAULT_VOLUME, help=".npy base volume (z, y, x)")
    ap.add_argument("--factors", type=int, nargs="+", default=[4, 16])
    ap.add_argument("--region", type=int, default=256, help="edge of the cubic regions read")
    ap.add_argument("--reads", type=int, default=8)
    ap.add_argument("--detail", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    base = NpySource(args.volume)
    base.read(*(slice(0, n) for n in base.shape))  # page the memory map in: time the zoom only
    runs = []
    for k in args.factors:
        for detail in (0.0, args.detail):
            zoom = ZoomedSource(base, k, detail=detail, seed=args.seed)
            t0 = time.process_time()
            zoom.stats()  # the base's range, once per source
            stats_s = time.process_time() - t0
            bench(zoom, args.region, 1, args.seed + 1)  # warm-up
            runs.append({"factor": k, "detail": detail, "shape_zyx": list(zoom.shape),
                         "base_stats_s": round(stats_s, 3),
                         **bench(zoom, args.region, args.reads, args.seed)})
    print(json.dumps({"benchmark": "zoom", "base": repr(base), "region": args.region,
                      "reads": args.reads, "numpy": np.__version__,
                      "cpu": platform.processor() or platform.machine(), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
