"""Sort-first cluster rendering on this machine: scaling over render ranks and per-node load
balance of the three projector assignments over an inspection sequence (SPEC §5 "Cluster").

The inspection sequence turns the model through 360° about the vertical axis while zooming in
and out (scale × (1 + 0.5 sin 2πk/N) of the workspace fit), one renderer frame per displayed
frame (the interactive regime: the cut refines once per frame, so nodes also load). Each run is
``mpiexec -disable-auto-cleanup -n R+1`` of this script in ``--worker`` mode (rank 0 the front
end, the others render nodes, on the LLVM backend unless told otherwise).

* scaling: 1, 2, 4 render ranks, block assignment; time per frame and efficiency
  ``T_1 / (R T_R)``. On the 2-core CPU 4 ranks are oversubscribed: efficiency is reported as
  measured.
* balance: block (the seed's), interleaved and dynamic (min-max contiguous partition from last
  frame's measured per-view cost) with ``--ranks`` render ranks over ``--frames`` frames; max/avg
  over ranks of working-set bricks and of busy time per frame, beside the seed's 1.35.

Writes JSON (``-o``, default ``benchmarks/results/cluster_cpu.json``), the load-balance Dataset
as netCDF beside it and a plot (PNG). On a GPU machine run with ``LFSIM_BACKEND=cuda``: each
render rank is pinned to one GPU (``CUDA_VISIBLE_DEVICES`` from its local rank), ranks share a
GPU when there are more ranks than GPUs.

    .venv/bin/python benchmarks/cluster.py [--display holovizio72 --size 24x18 --frames 24]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _placements(store, display, frames: int):
    from lfsim.commands.lightfield import resolve_placement

    fit = resolve_placement(store, display).scale
    return [resolve_placement(store, display, None, (0.0, 360.0 * k / frames, 0.0),
                              fit * (1.0 + 0.5 * math.sin(2 * math.pi * k / frames)))
            for k in range(frames)]


def worker(spec: dict) -> int:
    """One MPI job: rank 0 runs the sequence and writes its records, the others render."""
    from lfsim.cluster.front import block_rank_death_signal, node_on_death, watch_rank_deaths

    block_rank_death_signal()
    from mpi4py import MPI

    from lfsim.commands.cluster import pin_gpu

    comm = MPI.COMM_WORLD
    pin_gpu(comm)
    if comm.Get_rank() != 0:
        from lfsim.cluster.node import serve

        watch_rank_deaths(node_on_death)
        return serve(comm)
    from lfsim.cluster.run import Job, load_tf, sequence
    from lfsim.display_model import Display
    from lfsim.renderer.kernel.raycaster import RenderSettings
    from lfsim.renderer.octree.working_set import WorkingSetSettings
    from lfsim.store.reader import BrickStore

    store, display = BrickStore(spec["store"]), Display.preset(spec["display"])
    seq = _placements(store, display, spec["frames"])
    job = Job(store, display, load_tf(spec["tf"]),
              dict(resolution=tuple(spec["size"]), settings=RenderSettings(),
                   working_set=WorkingSetSettings(), culling=True), seq[0],
              comm.Get_size() - 1, spec["tf"])
    records = sequence(comm, job, [seq[0]] * spec["warmup"] + seq, spec["strategy"],
                       max_frames=spec["max_frames"], warmup=spec["warmup"])
    Path(spec["out"]).write_text(json.dumps(records))
    return 0


def _job(spec: dict, ranks: int, tmp: Path) -> list[dict]:
    out = tmp / f"{spec['strategy']}_{ranks}.json"
    path = tmp / f"spec_{spec['strategy']}_{ranks}.json"
    path.write_text(json.dumps({**spec, "out": str(out)}))
    env = {"LFSIM_BACKEND": "llvm", **os.environ}
    t0 = time.perf_counter()
    subprocess.run([str(BIN / "mpiexec"), "-disable-auto-cleanup", "-n", str(ranks + 1),
                    sys.executable, __file__, "--worker", str(path)], check=True, env=env)
    print(f"  {spec['strategy']} x{ranks}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    return json.loads(out.read_text())


def _store(tmp: Path, volume: str, brick: int) -> Path:
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    out = tmp / f"{volume}.lfs"
    src = ROOT.parent / "shared" / "data" / "volumes" / volume / f"{volume}.npy"
    preprocess(NpySource(src), out, BuildParams(brick=brick))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--volume", default="neghip", help="a volume of ../shared/data/volumes")
    ap.add_argument("--brick", type=int, default=8)
    ap.add_argument("--display", default="holovizio72")
    ap.add_argument("--size", default="24x18", help="WxH per projector")
    ap.add_argument("--tf", default="moderately_opaque")
    ap.add_argument("--frames", type=int, default=24, help="inspection frames (balance)")
    ap.add_argument("--scaling-frames", type=int, default=8)
    ap.add_argument("--max-frames", type=int, default=0,
                    help="renderer frames per displayed frame (0: converge the cut each frame)")
    ap.add_argument("--ranks", type=int, default=4, help="render ranks of the balance runs")
    ap.add_argument("--scaling", default="1,2,4", help="render-rank counts to time")
    ap.add_argument("-o", "--output", default=str(ROOT / "benchmarks/results/cluster_cpu.json"))
    a = ap.parse_args(argv)
    if a.worker:
        return worker(json.loads(Path(a.worker).read_text()))
    from lfsim.cluster import balance

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = {"store": str(_store(tmp, a.volume, a.brick)), "display": a.display,
                "size": [int(v) for v in a.size.split("x")], "tf": a.tf, "warmup": 1,
                "max_frames": a.max_frames}
        scaling = {}
        for r in (int(v) for v in a.scaling.split(",")):
            recs = _job({**base, "strategy": "block", "frames": a.scaling_frames}, r, tmp)
            scaling[r] = sum(x["wall_ms"] for x in recs) / len(recs)
        runs = {s: _job({**base, "strategy": s, "frames": a.frames}, a.ranks, tmp)
                for s in ("block", "interleaved", "dynamic")}
    t1 = scaling.get(1)
    ds = balance.dataset(runs)
    out = Path(a.output)
    result = {
        "machine": f"{os.cpu_count()} CPU cores, LLVM backend "
                   f"({os.environ.get('LFSIM_BACKEND', 'llvm')})",
        "setup": {"volume": a.volume, "brick": a.brick, "display": a.display, "size": a.size,
                  "tf": a.tf, "frames": a.frames, "balance_ranks": a.ranks,
                  "sequence": "rotation 0-360° about y, scale × (1 + 0.5 sin 2πk/N)"},
        "scaling": {str(r): {"frame_ms": round(ms, 1),
                             "efficiency": None if t1 is None else round(t1 / (r * ms), 3)}
                    for r, ms in scaling.items()},
        "balance": balance.summary(ds),
        "assignments_last_frame": {s: runs[s][-1]["assignment"] for s in runs},
    }
    out.write_text(json.dumps(result, indent=1))
    ds.to_netcdf(out.with_suffix(".nc"), engine="scipy")
    balance.plot(ds, out.with_suffix(".png"))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
