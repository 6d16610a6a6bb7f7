"""``lfsim study STUDY.toml -o DIR``: sweep display configurations over observers on Dask.

The study file (schema: :mod:`lfsim.study`) is read and every configuration built before
anything is written: bad input is a one-line error, exit status 2, and DIR is not created. DIR
then holds ``results.zarr`` (the xarray Dataset, written task by task), ``results.csv``,
``study.toml`` (a copy), with ``--check`` ``junit.xml``, and whatever the report writes.
``--resume`` finishes a killed run (only unfinished configurations run again). ``--check`` holds
the study's ``[[checks]]`` and ``[golden]`` reference and exits with status 1 if any fails, so
perceived quality can gate a CI pipeline.

Clusters: by default a Dask ``LocalCluster`` of ``--workers`` processes (one thread each).
``--scheduler tcp://HOST:PORT`` sends the tasks to a running cluster, e.g. on Slurm with
dask-jobqueue::

    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=1, processes=1, memory="16GB", walltime="02:00:00",
                           job_extra_directives=["--gres=gpu:1"])
    cluster.scale(jobs=8)
    print(cluster.scheduler_address)      # pass it to --scheduler

(each worker must see the same lfsim and the study's store path; set ``LFSIM_BACKEND`` in the
job's environment, e.g. ``job_script_prologue=["export LFSIM_BACKEND=cuda"]``).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from ..errors import LfsimError


def add_parser(sub) -> None:
    p = sub.add_parser("study", help="sweep display configurations over observers (Dask)",
                       description="Run a study: render each display configuration once, "
                       "predict every observer, gather the metrics into results.zarr/.csv.")
    p.add_argument("study", help="study TOML file (see lfsim.study for the schema)")
    p.add_argument("-o", "--output", required=True,
                   help="folder to write into (created; its parent must exist)")
    p.add_argument("--scheduler", default=None,
                   help="address of a running Dask scheduler (tcp://HOST:PORT); default: a "
                   "local cluster")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the CPU count on LLVM, 1 on CUDA; 0: "
                   "one worker thread in this process)")
    p.add_argument("--resume", action="store_true",
                   help="finish an interrupted run in -o (only unfinished configurations run)")
    p.add_argument("--check", action="store_true",
                   help="hold the study's checks and golden reference: write junit.xml, exit 1 "
                   "if any fails")
    p.add_argument("--junit", default=None, help="JUnit file of --check (default DIR/junit.xml)")
    p.add_argument("--max-tasks", type=int, default=None,
                   help="stop after this many configurations (continue later with --resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-report", action="store_true",
                   help="skip the report (plots, HTML); results.zarr/.csv are written")
    p.add_argument("--json", action="store_true",
                   help="print the summary record as JSON (configurations done, sizes, files, "
                   "with --check each check's result)")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..study.checks import evaluate_checks, summary, write_junit
    from ..study.runner import run_study
    from ..study.spec import load_study
    from ._args import key_notices

    if args.workers is not None and args.workers < 0:
        raise LfsimError(f"--workers {args.workers} must be >= 0 (0: one worker thread in this "
                         "process)")
    if args.workers is not None and args.scheduler is not None:
        raise LfsimError("--workers sizes a local cluster; a --scheduler's cluster has its own "
                         "workers (drop --workers)")
    if args.max_tasks is not None and args.max_tasks < 1:
        raise LfsimError(f"--max-tasks {args.max_tasks} must be >= 1")
    with key_notices(args):                           # an old key: a warning line after the run
        spec = load_study(args.study)                 # every configuration built: bad input stops
    if args.check and not (spec.checks or spec.golden):
        raise LfsimError(f"--check: {args.study} has no [[checks]] and no [golden]; add some "
                         "or drop --check")
    out = Path(args.output)
    junit = Path(args.junit) if args.junit else out / "junit.xml"
    if args.check and not junit.resolve().parent.is_dir() and junit.parent != out:
        raise LfsimError(f"--junit {junit}: folder {junit.parent} does not exist")
    ds = run_study(spec, out, scheduler=args.scheduler, workers=args.workers,
                   resume=args.resume, max_tasks=args.max_tasks, progress=not args.no_progress,
                   report=not args.no_report)
    done, total = int(ds["done"].sum()), int(ds["done"].size)
    record = {"study": str(args.study), "name": spec.name, "output": str(out),
              "configurations": total, "done": done, "complete": done == total,
              "observers": int(ds.sizes["observer"]), "eyes": int(ds.sizes["eye"]),
              "results": {"zarr": str(out / "results.zarr"), "csv": str(out / "results.csv")},
              "checks": None}
    results = evaluate_checks(ds, spec) if args.check and done == total else None
    if results is not None:
        write_junit(junit, spec.name, results)
        record["checks"] = {"passed": all(r.passed for r in results),
                            "summary": summary(results), "junit": str(junit),
                            "cases": [dataclasses.asdict(r) for r in results]}
    if args.json:
        print(json.dumps(record, indent=1))
    elif done < total:
        print(f"{out}: {done} of {total} configurations done; finish with "
              f"'lfsim study {args.study} -o {out} --resume'")
    else:
        print(f"{out}: {total} configurations x {record['observers']} observers x "
              f"{record['eyes']} eye(s): results.zarr, results.csv")
    if results is None:
        return 0
    failed = not record["checks"]["passed"]
    if not args.json or failed:      # --json: stdout holds the record only; a failure on stderr
        print(f"{'FAIL' if failed else 'PASS'}: {record['checks']['summary']} ({junit})",
              file=sys.stderr if failed else sys.stdout)
    return 1 if failed else 0
