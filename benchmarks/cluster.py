"""Sort-first cluster rendering on this machine: scaling over render ranks and per-node load
balance of the three projector assignments over an inspection sequence (SPEC §5 "Cluster").

The inspection sequence turns the model through 360° about the vertical axis while zooming in
and out (scale × (1 + 0.5 sin 2πk/N) of the workspace fit). Two regimes per displayed frame:
``converge`` (every node refines its cut until settled: a node whose cut needs another level
renders more renderer frames) and ``interactive`` (one renderer frame: the cut refines once per
frame, so nodes also load). Each run is ``mpiexec -disable-auto-cleanup -n R+1`` of this script
in ``--worker`` mode (rank 0 the front end, the others render nodes, on the LLVM backend unless
told otherwise).

* scaling: 1, 2, 4 render ranks, block assignment, converging; time per frame and efficiency
  ``T_1 / (R T_R)``. On the 2-core CPU 4 ranks are oversubscribed: efficiency is reported as
  measured.
* balance, per rank count (``--ranks 2,4``) and regime: block (the seed's), interleaved,
  dynamic (:class:`lfsim.cluster.planner.Planner`) and ``block_still`` (the pose held: the
  noise floor, time max/avg with constant work); per-frame max/avg over ranks of working-set
  bricks, work (samples + leaf visits), busy (wall) time and CPU time, beside the seed's 1.35.
  Render ranks get ``cores // ranks`` Dr.Jit threads each; where the ranks outnumber the cores
  the dynamic strategy balances CPU time (wall time is then the scheduler's). Each case runs
  in a fresh Dr.Jit kernel cache.
* a heterogeneous case (``--slow 1:2``): 2 ranks, interactive, rank 1 made 2× slower in wall
  time (:func:`lfsim.cluster.node._slowdown`), dynamic balancing busy time.

Writes JSON (``-o``, default ``benchmarks/results/cluster_cpu.json``) and, per case, the
load-balance Dataset as netCDF and a plot (PNG) beside it. The CPU may be shared: the JSON
records the 1-minute load average at the start and end of the run and before and after each
job (the run's own ranks add about 2 to it). On a GPU machine run with
``LFSIM_BACKEND=cuda``: each render rank is pinned to one GPU (``CUDA_VISIBLE_DEVICES`` from
its local rank), ranks share a GPU when there are more ranks than GPUs.

    .venv/bin/python benchmarks/cluster.py [--ranks 2,4 --max-frames 0,1 --frames 24 --trace]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
JOB_TIMEOUT_S = 300      # one mpiexec job; a hung job is killed, never left running


def _placements(store, display, frames: int):
    from lfsim.commands.lightfield import resolve_placement

    fit = resolve_placement(store, display).scale
    return [resolve_placement(store, display, None, (0.0, 360.0 * k / frames, 0.0),
                              fit * (1.0 + 0.5 * math.sin(2 * math.pi * k / frames)))
            for k in range(frames)]


def worker(spec: dict) -> int:
    """One MPI job: rank 0 runs the sequence and writes its records, the others render. An
    error on rank 0 aborts the job (the nodes would otherwise wait for frames forever)."""
    try:
        return _worker(spec)
    except BaseException:
        import traceback

        from mpi4py import MPI

        traceback.print_exc()
        sys.stderr.flush()
        MPI.COMM_WORLD.Abort(1)
        raise


def _worker(spec: dict) -> int:
    from lfsim.cluster.front import block_rank_death_signal, node_on_death, watch_rank_deaths

    block_rank_death_signal()
    from mpi4py import MPI

    from lfsim.commands.cluster import pin_gpu

    comm = MPI.COMM_WORLD
    pin_gpu(comm)
    if comm.Get_rank() != 0:
        from lfsim.cluster.node import serve

        if spec.get("threads"):
            import drjit as dr

            dr.set_thread_count(int(spec["threads"]))      # this rank's share of the cores
        watch_rank_deaths(node_on_death)
        return serve(comm)
    from lfsim.cluster.run import Job, load_tf, sequence
    from lfsim.display_model import Display
    from lfsim.renderer.kernel.raycaster import RenderSettings
    from lfsim.renderer.octree.working_set import WorkingSetSettings
    from lfsim.store.reader import BrickStore

    store, display = BrickStore(spec["store"]), Display.preset(spec["display"])
    seq = _placements(store, display, spec["frames"])
    if spec.get("still"):
        seq = [seq[0]] * len(seq)                           # the noise floor: nothing changes
    job = Job(store, display, load_tf(spec["tf"]),
              dict(resolution=tuple(spec["size"]), settings=RenderSettings(),
                   working_set=WorkingSetSettings(), culling=True), seq[0],
              comm.Get_size() - 1, spec["tf"])
    records = sequence(comm, job, [seq[0]] * spec["warmup"] + seq, spec["strategy"],
                       max_frames=spec["max_frames"], warmup=spec["warmup"],
                       time=spec.get("time", "busy"))
    Path(spec["out"]).write_text(json.dumps(records))
    return 0


def _job(spec: dict, ranks: int, tmp: Path, name: str | None = None,
         kernels: Path | None = None) -> list[dict]:
    """One mpiexec job; ``kernels``: Dr.Jit's kernel cache folder for it (``DRJIT_CACHE_DIR``)."""
    name = name or spec["strategy"]
    out = tmp / f"{name}_{ranks}_{spec['max_frames']}.json"
    path = tmp / f"spec_{name}_{ranks}_{spec['max_frames']}.json"
    path.write_text(json.dumps({**spec, "out": str(out)}))
    env = {"LFSIM_BACKEND": "llvm", **os.environ}
    if kernels is not None:
        env["DRJIT_CACHE_DIR"] = str(kernels)
    if spec.get("slow"):
        env["LFSIM_CLUSTER_SLOW"] = spec["slow"]                # lfsim.cluster.node._slowdown
    t0 = time.perf_counter()
    p = subprocess.Popen([str(BIN / "mpiexec"), "-disable-auto-cleanup", "-n", str(ranks + 1),
                          sys.executable, __file__, "--worker", str(path)], env=env,
                         start_new_session=True)
    try:
        if p.wait(timeout=JOB_TIMEOUT_S):
            raise SystemExit(f"{name} x{ranks}: mpiexec exited with status {p.returncode}")
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)                    # mpiexec and every rank it started
        p.wait()
        raise SystemExit(f"{name} x{ranks}: no result within {JOB_TIMEOUT_S} s (killed)") from None
    print(f"  {name} x{ranks}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    records = json.loads(out.read_text())
    if spec.get("trace"):
        _trace(name, records)
    return records


def _balance(a, base: dict, ranks: int, max_frames: int, tmp: Path, out: Path,
             slow: str = "") -> dict:
    """The balance runs of one rank count and regime, in a fresh Dr.Jit kernel cache (so a view
    count first met mid-sequence compiles, as on a machine that never rendered it): the
    strategies and ``block_still`` (block, the pose never changing: the noise floor of time
    max/avg with constant work). ``slow`` (``RANK:FACTOR``): those ranks made slower in wall
    time (:func:`lfsim.cluster.node._slowdown`; no noise floor then, and the dynamic strategy
    balances busy time, which alone sees it). Writes the Dataset (netCDF) and plot beside
    ``out``; returns the setup and summary."""
    from lfsim.cluster import balance

    cores = len(os.sched_getaffinity(0))
    oversubscribed = ranks > cores             # the front end mostly sleeps between polls
    time_source = a.time or ("cpu" if oversubscribed and not slow else "busy")
    threads = a.threads or max(1, cores // ranks)
    regime = "converge" if max_frames == 0 else "interactive"
    tag = f"r{ranks}_{regime}" + (f"_slow{slow.replace(':', 'x')}" if slow else "")
    kernels = tmp / f"kernels_{tag}"
    spec = {**base, "frames": a.frames, "time": time_source, "threads": threads,
            "trace": a.trace, "max_frames": max_frames, "slow": slow}
    jobs = {s: {**spec, "strategy": s} for s in a.strategies.split(",")}
    if not slow:
        jobs["block_still"] = {**spec, "strategy": "block", "still": True}
    runs, loads = {}, {}
    for name, job in jobs.items():
        before = os.getloadavg()[0]             # the machine is shared: say how busy it was
        runs[name] = _job(job, ranks, tmp, f"{name}_{tag}", kernels)
        loads[name] = [round(before, 2), round(os.getloadavg()[0], 2)]
    ds = balance.dataset(runs)
    stem = out.with_name(f"{out.stem}_{tag}")
    ds.to_netcdf(stem.with_suffix(".nc"), engine="scipy")
    balance.plot(ds, stem.with_suffix(".png"))
    return {"render_ranks": ranks, "renderer_frames_per_frame": max_frames or "converge",
            "threads_per_rank": threads, "oversubscribed": oversubscribed,
            "slow_ranks": slow or None, "dynamic_balances": f"{time_source} time",
            "loadavg_1min_before_after": loads, **balance.summary(ds),
            "assignments_last_frame": {s: runs[s][-1]["assignment"] for s in runs}}


def _trace(strategy: str, records: list[dict]) -> None:
    """Per frame on stderr: each node's run of views, work, busy and CPU ms, renderer frames."""
    for r in records:
        nodes = r["nodes"]
        print(f"  {strategy} frame {r['frame']:2d} moved {r.get('moved', 0):2d}: " + "  ".join(
            f"[{n['views'][0]}-{n['views'][-1]}] w {n['work'] / 1e3:.0f}k "
            f"busy {n['busy_ms']:.0f} cpu {n['cpu_ms']:.0f} f{n['renderer_frames']}"
            for n in nodes), file=sys.stderr)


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
    ap.add_argument("--max-frames", default="0,1",
                    help="renderer frames per displayed frame of the balance runs, a list "
                    "(0: converge the cut each frame; 1: interactive, the cut refines once)")
    ap.add_argument("--ranks", default="2,4", help="render-rank counts of the balance runs")
    ap.add_argument("--time", choices=("busy", "cpu", "work"), default=None,
                    help="the node time the dynamic strategy balances (lfsim.cluster.planner;"
                    " default: cpu where the render ranks exceed the cores, else busy)")
    ap.add_argument("--threads", type=int, default=None,
                    help="Dr.Jit threads per render rank (default: cores // render ranks, >= 1)")
    ap.add_argument("--strategies", default="block,interleaved,dynamic")
    ap.add_argument("--slow", default="1:2",
                    help="a heterogeneous case: RANK:FACTOR slower in wall time, run with 2 "
                    "render ranks, interactive ('' to skip)")
    ap.add_argument("--trace", action="store_true",
                    help="print each frame's per-node assignment and costs (stderr)")
    ap.add_argument("--scaling", default="1,2,4", help="render-rank counts to time")
    ap.add_argument("-o", "--output", default=str(ROOT / "benchmarks/results/cluster_cpu.json"))
    a = ap.parse_args(argv)
    if a.worker:
        return worker(json.loads(Path(a.worker).read_text()))

    out = Path(a.output)
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = {"store": str(_store(tmp, a.volume, a.brick)), "display": a.display,
                "size": [int(v) for v in a.size.split("x")], "tf": a.tf, "warmup": 1}
        scaling = {}
        for r in (int(v) for v in a.scaling.split(",") if v):
            recs = _job({**base, "strategy": "block", "frames": a.scaling_frames,
                         "max_frames": 0}, r, tmp)
            scaling[r] = sum(x["wall_ms"] for x in recs) / len(recs)
        cases = {f"{r} ranks, {'converge' if m == 0 else 'interactive'}":
                 _balance(a, base, r, m, tmp, out)
                 for r in (int(v) for v in a.ranks.split(",") if v)
                 for m in (int(v) for v in a.max_frames.split(",") if v)}
        if a.slow:
            cases[f"2 ranks, interactive, rank {a.slow.replace(':', ' x')} slower"] = _balance(
                a, base, 2, 1, tmp, out, a.slow)
    t1 = scaling.get(1)
    result = {
        "machine": f"{len(os.sched_getaffinity(0))} CPU cores, LLVM backend",
        "loadavg_start_end": [[round(v, 2) for v in load_start],
                              [round(v, 2) for v in os.getloadavg()]],
        "setup": {"volume": a.volume, "brick": a.brick, "display": a.display, "size": a.size,
                  "tf": a.tf, "frames": a.frames,
                  "sequence": "rotation 0-360° about y, scale × (1 + 0.5 sin 2πk/N)",
                  "seed_bricks_max_over_avg": round(2087 / 1549, 3),
                  "time": "busy: wall ms from frame state to result (what the frame waits for); "
                          "cpu: the rank's process CPU ms (time.process_time, all threads), the "
                          "node's load where ranks share cores"},
        "scaling": {str(r): {"frame_ms": round(ms, 1),
                             "efficiency": None if t1 is None else round(t1 / (r * ms), 3)}
                    for r, ms in scaling.items()},
        "balance": cases,
    }
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
