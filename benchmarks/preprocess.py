"""Preprocessing throughput, peak memory and store size (prints JSON).

Each case runs ``lfsim preprocess`` in its own process, so that its peak RSS can be read. Cases:

- a real 256³ volume (the embryo scan, ``.npy``) and a 16-bit CT (the stent, 256×128×128);
- its 4× procedural zoom (1024³ = 1 GVoxel);
- with ``--long``, its 16× zoom (4096³ = 64 GVoxel), which is a long run;
- with ``--case``, one case of your own.

MVoxel/s per core is the level-0 voxel count over (wall time × cores). It includes the source's
statistics pass, the zoom, the pyramid, the bricks and the writes. ``build_*`` excludes the
interpreter's start-up, which dominates the small case.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VOLUMES = REPO.parent / "shared" / "data" / "volumes"
EMBRYO = VOLUMES / "embryo" / "embryo.npy"
STENT = VOLUMES / "stent_ct" / "stent_ct.npy"     # 16-bit CT: the 8-bit encoding is lossy here


def run_case(name: str, args: list[str], workdir: Path) -> dict:
    out = workdir / f"{name}.lfs"
    cmd = [sys.executable, "-m", "lfsim.cli", "preprocess", *args, "-o", str(out), "--json", "--force"]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"{name}: {proc.stderr.strip()}")
    s = json.loads(proc.stdout)
    voxels = 1
    for n in s["source"]["shape_zyx"]:
        voxels *= n
    cores = len(os.sched_getaffinity(0))
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    result = {
        "case": name, "shape_zyx": s["source"]["shape_zyx"], "gvoxels": voxels / 1e9,
        "wall_s": round(wall, 2), "cpu_s": round(cpu, 2), "cores": cores,
        "mvoxel_per_s_per_core": round(voxels / wall / cores / 1e6, 2),
        "mvoxel_per_cpu_s": round(voxels / cpu / 1e6, 2),
        "build_s": round(s["build_seconds"], 2),      # in-process, without interpreter start-up
        "build_mvoxel_per_s_per_core": round(voxels / s["build_seconds"] / cores / 1e6, 2),
        "peak_rss_mb": round(after.ru_maxrss / 1024, 1),   # max over the children so far
        "store_mb": round(s["bytes_on_disk"] / 2**20, 1),
        "source_mb": round(s["source_bytes"] / 2**20, 1),
        "store_over_source": round(s["bytes_on_disk"] / s["source_bytes"], 4),
        "empty_fraction": round(s["empty_fraction"], 4), "levels": s["layout"]["levels"],
        "quantization_rms": s["quantization_error_level0"]["rms"],
        "quantization_max_abs": s["quantization_error_level0"]["max_abs"],
    }
    shutil.rmtree(out, ignore_errors=True)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", action="store_true", help="add the 16× zoom (64 GVoxel, hours)")
    ap.add_argument("--volume", default=str(EMBRYO), help="base volume (.npy or any source)")
    ap.add_argument("--empty-below", default="12")
    ap.add_argument("--workdir", default=None, help="where stores are built (default: a temp dir)")
    ap.add_argument("--only", default=None, help="comma-separated case names to run")
    args = ap.parse_args()
    common = [args.volume, "--empty-below", args.empty_below]
    cases = {"real_256": common,
             "real_ct16": [str(STENT), "--empty-below", "1"],
             "zoom4_1024": common + ["--zoom", "4"]}
    if args.long:
        cases["zoom16_4096"] = common + ["--zoom", "16", "--no-level0"]
    if args.only:
        cases = {k: v for k, v in cases.items() if k in args.only.split(",")}
    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        results = [run_case(name, a, Path(tmp)) for name, a in cases.items()]
    print(json.dumps({"benchmark": "preprocess", "machine": os.uname().nodename,
                      "seed_rate_mvoxel_per_s_per_core": 1.6, "results": results}, indent=1))


if __name__ == "__main__":
    main()
