"""Fault injection: SIGKILL ``lfsim preprocess`` at random moments, resume, compare content digests.

One uninterrupted CLI build of a real volume gives the reference content digest, the build's
wall time ``T`` (process start to exit) and the moment ``t_lock`` it takes the output lock (the
interpreter has started: nothing is written before). Then, ``--kills`` times, a fresh build is
started and killed with SIGKILL a random delay after it takes the lock (start-up time varies with
the machine's load, the rest less): kill ``k`` of ``n`` falls uniformly in the ``k``-th of ``n``
equal parts of ``(0, T - t_lock)`` (seeded; stratified so that every phase is hit: statistics,
identity and metadata, the work units, the final gather and manifest). ``phase`` in the report
is told from what the kill left: no store yet, progress files, or neither. Each killed build is
then finished the way a user would:

* the store exists (it becomes visible once its metadata is whole) -> ``--resume``;
* it does not (killed before that) -> the same command again, without ``--resume``.

Reported per kill: the moment, the work units done by then (progress files), how it was finished,
the exit status and whether the finished store's manifest digest *and* a digest recomputed from its
chunks equal the reference. ``identical`` counts the kills whose resumed store is identical.

Usage::

    python benchmarks/faults_kill.py [--volume mni152_2009a_t1] [--brick 8] [--kills 20]
                                     [--seed 0] [--workers 2] [--out results.json]

Prints JSON (and writes it to ``--out`` if given).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
VOLUMES = Path(os.environ.get("LFSIM_SHARED_VOLUMES", REPO.parent / "shared" / "data" / "volumes"))


def _cmd(npy: Path, out: Path, args) -> list[str]:
    return [sys.executable, "-m", "lfsim.cli", "preprocess", str(npy), "-o", str(out), "--brick",
            str(args.brick), "--empty-below", "5", "--workers", str(args.workers)]


def _digests(out: Path) -> tuple[str, str]:
    from lfsim.store import BrickStore

    store = BrickStore(out)
    return store.manifest["content_digest"], store.content_digest()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default="mni152_2009a_t1")
    ap.add_argument("--brick", type=int, default=8)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out")
    args = ap.parse_args()
    npy = VOLUMES / args.volume / f"{args.volume}.npy"
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    import numpy as np

    from lfsim.store import OctreeLayout

    shape = np.load(npy, mmap_mode="r").shape
    layout = OctreeLayout(shape, args.brick, 2)
    units = sum(len(layout.units(lv)) for lv in range(layout.levels))

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        ref = tmp / "ref.lfs"
        t0 = time.perf_counter()
        proc = subprocess.Popen(_cmd(npy, ref, args), env=env, stdout=subprocess.DEVNULL)
        lock, t_lock, t_store = ref.with_name(f".{ref.name}.lock"), None, None
        while proc.poll() is None:  # when the writer takes the lock, when the store appears
            now = time.perf_counter() - t0
            t_lock = t_lock or (now if lock.exists() else None)
            t_store = t_store or (now if ref.exists() else None)
            time.sleep(0.002)
        build_s = time.perf_counter() - t0
        assert proc.returncode == 0 and t_lock is not None and t_store is not None
        reference, recomputed = _digests(ref)
        assert reference == recomputed

        rng = random.Random(args.seed)
        trials = []
        for k in range(args.kills):
            out = tmp / f"k{k}.lfs"
            delay = (k + rng.random()) / args.kills * (build_s - t_lock)  # stratified
            proc = subprocess.Popen(_cmd(npy, out, args), env=env, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL)
            lock = out.with_name(f".{out.name}.lock")
            while not lock.exists() and proc.poll() is None:  # start-up time varies with load
                time.sleep(0.002)
            time.sleep(delay)
            t_kill = t_lock + delay  # on the reference run's clock
            proc.send_signal(signal.SIGKILL)
            rc_kill = proc.wait()
            progress = out / "lfsim" / "progress"
            done = len(list(progress.glob("*.npz"))) if progress.is_dir() else None
            existed = out.exists()
            if rc_kill == 0:  # the build was quicker than the reference this time
                how, r = "completed before the kill", subprocess.CompletedProcess([], 0, "", "")
            else:
                how = "--resume" if existed else "fresh build"
                finish = _cmd(npy, out, args) + (["--resume"] if existed else [])
                r = subprocess.run(finish, env=env, capture_output=True, text=True)
            phase = ("before the store appeared (statistics, identity, metadata)" if not existed
                     else "work units" if done is not None else "after the units (manifest)")
            trial = {"t_kill_s": round(t_kill, 3), "phase": phase,
                     "killed": rc_kill == -signal.SIGKILL,
                     "units_done_at_kill": done, "store_existed": existed, "finished_with": how,
                     "finish_rc": r.returncode, "finish_error": r.stderr.strip()[-300:] or None}
            if r.returncode == 0:
                manifest, chunks = _digests(out)
                trial["identical"] = manifest == reference and chunks == reference
            else:
                trial["identical"] = False
            trials.append(trial)
            print(json.dumps({"kill": k, **trial}), file=sys.stderr)

    result = {"benchmark": "faults_kill", "volume": args.volume, "shape_zyx": list(shape),
              "brick": args.brick, "work_units": units, "workers": args.workers,
              "seed": args.seed, "uninterrupted_build_s": round(build_s, 2),
              "lock_taken_at_s": round(t_lock, 3), "store_visible_at_s": round(t_store, 3),
              "reference_digest": reference, "kills": args.kills,
              "killed_before_exit": sum(t["killed"] for t in trials),
              "identical": sum(t["identical"] for t in trials), "trials": trials,
              "command": " ".join(["python", "benchmarks/faults_kill.py"] + sys.argv[1:])}
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
