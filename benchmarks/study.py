"""Cost of the study layer: the same configurations rendered and observed in a plain loop vs
through ``lfsim study`` on 1 and 2 Dask workers; tasks (configurations) per second.

Each mode runs ``--repeats`` times, interleaved, in a fresh process (so each pays Python start-up, imports and its first kernel
compilation, as a user's run does) and is timed from outside (wall clock):

* ``bare``: a loop of direct library calls per configuration, a fresh renderer each
  (``LightFieldRenderer`` + ``converge``, ``perceived_views``, ``ideal_views``,
  ``eye_metrics``): what a script without the study layer does;
* ``loop``: ``lfsim.study.run_task`` over the configurations in one process (the study's
  task body with its renderer reuse, no Dask, no Zarr);
* ``loop-2``: two such processes at once, each doing every other configuration, the cores
  split between them as the runner splits them between its workers (``LFSIM_STUDY_THREADS``);
* ``study-1``, ``study-2``: ``lfsim study STUDY -o DIR --workers N --no-report``
  (LocalCluster start, scheduling, region writes, CSV; the report's plots are not the
  scheduling layer and are left out).

``overhead_equal_parallelism`` = ``study-N`` wall / the same renders done bare at the same
parallelism (``loop`` for one worker, ``loop-2`` for two) - 1 is the layer's own cost (issue 13:
<= 10 % on 2 CPU workers); ``overhead_task_seconds`` = N x wall / the sum of the tasks' own
seconds - 1 counts everything outside the task bodies (start-up, imports, scheduling, writes).
``overhead_vs_loop`` (``study-2`` against the serial loop) mixes in the gain or loss of two
processes sharing the cores. Dr.Jit caches compiled kernels on disk (``~/.drjit``): after the
first round every mode runs warm, and the minimum over rounds is kept.
``layer_phases_s`` times the layer's own steps inside one run (cluster start, template,
region writes, CSV; ``_schedule`` includes the tasks): on a machine shared with other jobs the
wall-clock comparison is noisy, these step times are not.
``--size cpu-sweep`` (64 configurations) shows the fixed start-up amortised over a real sweep.
``--size full`` is the issue's GPU throughput case (holovizio72, 72 x 800 x 600, 25 observers,
8 configurations; target >= 20 configurations/min)::

    LFSIM_BACKEND=llvm .venv/bin/python benchmarks/study.py --out benchmarks/results/study_cpu.json
    LFSIM_BACKEND=cuda .venv/bin/python benchmarks/study.py --size full --modes loop,study-1 \\
        --out benchmarks/results/h100/study_cuda.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SIZES = {
    # display, projector resolution, h values, counts, observer grid, eye resolution
    "tiny": dict(preset="small", resolution=[48, 36], h=[0.25, 0.5, 0.75, 1.0], counts=[6, 8],
                 x=[-0.15, 0.15], z=[1.9, 2.1], eye=[48, 27]),
    "cpu": dict(preset="small", resolution=[128, 96], h=[0.25, 0.5, 0.75, 1.0], counts=[6, 8],
                x=[-0.2, 0.0, 0.2], z=[1.9, 2.1], eye=[128, 72]),
    # a design-space sweep of 64 configurations (32 h x 2 counts): the layer's fixed start-up
    # (cluster, template, worker imports: ~2.5 s) amortised as in a real sweep
    "cpu-sweep": dict(preset="small", resolution=[128, 96],
                      h=[round(0.1 + 0.9 * k / 31, 4) for k in range(32)], counts=[6, 8],
                      x=[-0.2, 0.0, 0.2], z=[1.9, 2.1], eye=[128, 72]),
    "full": dict(preset="holovizio72", resolution=[800, 600], h=[0.25, 0.5, 0.75, 1.0],
                 counts=None, phi=[0.8, 1.2], x=[-0.4, -0.2, 0.0, 0.2, 0.4],
                 z=[1.6, 1.8, 2.0, 2.2, 2.4], eye=[320, 180]),
}


def study_toml(size: str, store: Path) -> str:
    s = SIZES[size]
    second = (f'"projectors.count" = {s["counts"]}' if s["counts"]
              else f'"screen.angular_accuracy_deg" = {s["phi"]}')
    return f"""name = "bench_{size}"
metrics = ["psnr", "ssim", "flip"]
[volume]
store = "{store}"
[display]
preset = "{s['preset']}"
[display.set]
"projectors.resolution" = {s['resolution']}
[render]
max_frames = 30
[sweep]
"observer.h" = {s['h']}
{second}
[observers]
kind = "grid"
x = {s['x']}
y = 0.1
z = {s['z']}
resolution = {s['eye']}
"""


# -- the modes (run in a child process) --------------------------------------------------------
def bare(toml: Path) -> int:
    """Direct library calls, a fresh renderer per configuration."""
    from lfsim import backend
    from lfsim.display_model import LightFieldRenderer
    from lfsim.observer import eye_metrics, ideal_views, perceived_views
    from lfsim.study import load_study

    backend.select()
    spec = load_study(toml)
    for config in spec.configurations():
        display, tf = spec.display_for(config), spec.tf_for(config)
        with LightFieldRenderer(spec.store, display, tf, resolution=spec.render.resolution) as lf:
            images = lf.converge(max_frames=spec.render.max_frames).images
            cams = [e.camera for row in spec.observers.eyes(display.screen_size) for e in row]
            pred = perceived_views(display, images, cams)
            ideal = ideal_views(lf.renderer, cams, display.screen_size)
            for c, p, i in zip(cams, pred, ideal):
                eye_metrics(p, i, c, display.screen_size)
    return len(spec.configurations())


def loop(toml: Path, part: int = 0, parts: int = 1) -> int:
    """The study's task body, serially, renderer reused: configurations ``k % parts == part``."""
    from lfsim import backend
    from lfsim.study import close_renderers, load_study, run_task

    name = backend.select()
    spec = load_study(toml)
    ks = range(part, len(spec.configurations()), parts)
    spent: dict = {}
    for k in ks:
        for stage, sec in run_task(spec, k, name).phases.items():
            spent[stage] = spent.get(stage, 0.0) + sec
    close_renderers()
    print(json.dumps({k: round(v, 3) for k, v in spent.items()}))   # the task stages' seconds
    return len(ks)


def phases(toml: Path) -> None:
    """The study layer's own steps, timed inside one ``run_study`` (1 worker, no report):
    cluster start, template, every region write, CSV; printed as JSON."""
    import tempfile as tf

    from lfsim import backend
    from lfsim.study import load_study, runner

    backend.select()
    spent: dict = {}

    def timed(name, fn):
        def wrapper(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent.setdefault(name, []).append(time.perf_counter() - t)
        return wrapper

    for name in ("_client", "_write_template", "write_results", "_write_csv", "_schedule"):
        setattr(runner, name, timed(name, getattr(runner, name)))
    t = time.perf_counter()
    spec = load_study(toml)
    spent["load_study"] = [time.perf_counter() - t]
    with tf.TemporaryDirectory() as d:
        t = time.perf_counter()
        ds = runner.run_study(spec, Path(d) / "o", workers=1, progress=False, report=False)
        spent["run_study"] = [time.perf_counter() - t]
    spent["sum_task_seconds"] = [float(ds["task_seconds"].sum())]
    print(json.dumps({k: round(sum(v), 3) for k, v in spent.items()}))


TASK_STAGES: list = []      # per "loop" run: seconds of each task stage summed over the tasks


def _child(mode: str, toml: Path, out: Path) -> float:
    """Wall seconds of one mode in a fresh process (a study writes into ``out / mode``)."""
    out.mkdir(parents=True, exist_ok=True)
    if mode.startswith("study-"):
        cmd = [sys.executable, "-m", "lfsim.cli", "study", str(toml), "-o", str(out / mode),
               "--workers", mode.split("-")[1], "--no-progress", "--no-report"]
    elif mode.startswith("loop-"):      # N bare processes splitting the configurations, the
        n = int(mode.split("-")[1])     # cores shared as the runner shares them between workers
        threads = str(max(1, (os.cpu_count() or 1) // n))     # as the runner gives its workers
        env = {**os.environ, "LFSIM_STUDY_THREADS": threads, "OMP_NUM_THREADS": threads,
               "MKL_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        t0 = time.perf_counter()
        procs = [subprocess.Popen([sys.executable, __file__, "--child", "loop", "--toml",
                                   str(toml), "--part", f"{i}/{n}"], cwd=REPO, env=env,
                                  stdout=subprocess.DEVNULL) for i in range(n)]
        if any(p.wait() for p in procs):
            raise SystemExit(f"{mode} failed")
        return time.perf_counter() - t0
    else:
        cmd = [sys.executable, __file__, "--child", mode, "--toml", str(toml)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, check=True, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if mode == "loop":
        TASK_STAGES.append(json.loads(done.stdout.strip().splitlines()[-1]))
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=sorted(SIZES), default="cpu")
    ap.add_argument("--modes", default="loop,study-1,loop-2,study-2")
    ap.add_argument("--repeats", type=int, default=3,
                    help="rounds over the modes (interleaved); the minimum wall time is kept")
    ap.add_argument("--out", default=None, help="JSON file (default: stdout only)")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--toml", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--part", default="0/1", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child == "loop":
        loop(Path(args.toml), *map(int, args.part.split("/")))
        return
    if args.child:
        {"bare": bare, "phases": phases}[args.child](Path(args.toml))
        return
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import open_volume

    with tempfile.TemporaryDirectory(prefix="lfsim_study_bench_") as tmp:
        tmp = Path(tmp)
        store = tmp / "embryo.zarr"
        preprocess(open_volume(str(REPO / "data" / "embryo" / "embryo.slc")), store,
                   BuildParams(brick=32), progress=False)
        toml = tmp / "study.toml"
        toml.write_text(study_toml(args.size, store))
        from lfsim.study import load_study

        spec = load_study(toml)
        n = len(spec.configurations())
        modes = args.modes.split(",")
        runs = {m: [] for m in modes}
        for r in range(args.repeats):          # interleaved: a busy spell hits every mode alike
            for m in modes:
                runs[m].append(_child(m, toml, tmp / f"r{r}"))
        wall = {m: min(t) for m, t in runs.items()}
        layer = json.loads(subprocess.run(
            [sys.executable, __file__, "--child", "phases", "--toml", str(toml)], check=True,
            cwd=REPO, capture_output=True, text=True).stdout.strip().splitlines()[-1])
        tasks_s = {}                # the tasks' own seconds in the round that gave the minimum
        for m in wall:
            if m.startswith("study-"):
                import xarray as xr

                best = runs[m].index(wall[m])
                with xr.open_zarr(tmp / f"r{best}" / m / "results.zarr") as ds:
                    tasks_s[m] = float(ds["task_seconds"].sum())
    result = {
        "benchmark": "study", "size": args.size, "backend": os.environ.get("LFSIM_BACKEND", "auto"),
        "machine": platform.machine(), "cpu_count": os.cpu_count(),
        "load_average": os.getloadavg(),
        "configurations": n, "observers": len(spec.observers),
        "projector_resolution": SIZES[args.size]["resolution"], "eye_resolution": SIZES[args.size]["eye"],
        "repeats": args.repeats,
        "wall_s": {m: round(t, 2) for m, t in wall.items()},
        "wall_s_all": {m: [round(x, 2) for x in t] for m, t in runs.items()},
        "configurations_per_s": {m: round(n / t, 4) for m, t in wall.items()},
        "configurations_per_min": {m: round(60 * n / t, 2) for m, t in wall.items()},
        "sum_task_seconds": {m: round(t, 2) for m, t in tasks_s.items()},
        "layer_phases_s": layer,
        # where a configuration's time goes (the loop round with the smallest total)
        "task_stages_s": min(TASK_STAGES, key=lambda d: sum(d.values())) if TASK_STAGES else None,
        # the parent's own steps; the cluster starts in a thread while the template is written
        "layer_own_s": round(max(layer["_client"], layer["_write_template"])
                             + layer["write_results"] + layer["_write_csv"], 3),
        # the measure: the layer's wall over the bare renders it schedules, at equal
        # parallelism (N workers vs N bare processes doing the same tasks)
        "overhead_equal_parallelism": {
            m: round(t / wall["loop" if m == "study-1" else "loop-" + m.split("-")[1]] - 1, 4)
            for m, t in wall.items() if m.startswith("study-")
            and ("loop" if m == "study-1" else "loop-" + m.split("-")[1]) in wall},
        "overhead_task_seconds": {m: round(wall[m] * int(m.split("-")[1]) / t - 1, 4)
                                  for m, t in tasks_s.items()},
        "overhead_vs_loop": {m: round(t / wall["loop"] - 1, 4) for m, t in wall.items()
                             if m.startswith("study-") and "loop" in wall},
        "overhead_vs_bare": {m: round(t / wall["bare"] - 1, 4) for m, t in wall.items()
                             if m != "bare" and "bare" in wall},
        "command": "LFSIM_BACKEND=... .venv/bin/python benchmarks/study.py " + " ".join(sys.argv[1:]),
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
