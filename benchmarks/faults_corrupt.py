"""Fault injection: damage 1 % of a store's chunks and count what ``verify`` and ``render`` report.

A store is built from a real volume; each trial copies it, picks ``--fraction`` of its chunks at
random (:func:`lfsim.store.faults.targets`: chunk files of the OME-Zarr pyramid and per-brick
arrays, and bricks inside shards) and flips a bit in, or deletes, each (half and half; a brick is
deleted from its shard index with the index checksum recomputed, which a checksum alone cannot
see). Reported per trial and in total:

- ``verify``: damaged chunks that ``BrickStore.verify`` names (by array and chunk / brick index);
- ``render`` (default policy): whether the render stops with an error;
- ``render`` (``on_missing_brick='parent'``): of the damaged bricks the render read, the fraction
  it reported; a damaged per-brick array makes the store refuse to render at all (reported);
- the PSNR of the parent-policy image against the undamaged render (the bricks' parents stand in),
  beside the PSNR of the undamaged image against black (what reading zeros tends towards).

Only bricks the renderer's cut reads can be reported by a render; the render is converged at
``--size`` with ``--voxels-per-pixel`` small enough to reach level 0 and without visibility
culling, so it reads most non-empty bricks.

Usage::

    python benchmarks/faults_corrupt.py [--volume stent_ct] [--brick 16] [--trials 5] [--out R.json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
TF = "moderately_opaque"
sys.path.insert(0, str(REPO))


def render(path: Path, size, vpp: float, on_missing: str, read_log: list | None = None):
    """Converged RGBA image, the last frame's stats and the bricks the loader reported failed;
    ``read_log`` collects the stored bricks the loader asked for; bricks as ``(level, (z, y, x))``."""
    from lfsim import backend
    from lfsim.renderer import (
        PinholeCamera,
        TransferFunction,
        View,
        VolumeRenderer,
        WorkingSetSettings,
        unpack_keys,
    )
    from lfsim.store import STORED, BrickStore

    store = BrickStore(path)
    if read_log is not None:
        plain = store.read_bricks

        def logged(level, indices, **kw):
            idx = np.asarray(indices, np.int64).reshape(-1, 3)
            flags = store.index[level].flags[tuple(idx.T)]
            read_log.extend((level, tuple(int(v) for v in i)) for i in idx[flags == STORED])
            return plain(level, indices, **kw)
        store.read_bricks = logged
    m = backend.array_module()
    cam = PinholeCamera(position=(0.0, 0.3, 2.0), target=(0, 0, 0), up=(0, 1, 0), fov_y_deg=30,
                        width=size[0], height=size[1])
    ws = WorkingSetSettings(voxels_per_pixel=vpp, on_missing_brick=on_missing)
    # no visibility culling: hidden bricks are refined (and read) too, so more damage is reached
    with VolumeRenderer(store, TransferFunction.preset(TF), working_set=ws, culling=False,
                        module=m) as r:
        frames = r.converge(cam.rays(m), [View.of_camera(cam)])
        failed = np.array(sorted(r.ws.loader.failed), np.uint32)
        level, z, y, x = (v.astype(int) for v in unpack_keys(failed))
        failed = {(int(lv), (int(a), int(b), int(c))) for lv, a, b, c in zip(level, z, y, x)}
        return np.asarray(frames[-1].output.image(*size)), frames[-1].summary(), failed


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((np.clip(a[..., :3], 0, 1) - np.clip(b[..., :3], 0, 1)) ** 2))
    return float("inf") if mse == 0 else 10 * np.log10(1.0 / mse)


def trial(clean: Path, work: Path, fraction: float, rng, size, vpp, reference) -> dict:
    from lfsim.errors import LfsimError
    from lfsim.store import BrickStore, faults

    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(clean, work)
    targets = faults.targets(work)
    n = max(1, int(round(fraction * len(targets))))
    pick = rng.choice(len(targets), n, replace=False)
    damaged = []
    for j, i in enumerate(pick):
        t = targets[i]
        how = ("flip", "delete")[j % 2]
        faults.damage(t, how, rng)
        damaged.append((t, how))

    t0 = time.perf_counter()
    report = BrickStore(work, check_documents=False).verify(raise_on_problem=False)
    verify_s = time.perf_counter() - t0
    named = set(report.damaged)
    found = [(t.array, t.index) in named for t, _ in damaged]

    out = {"targets": len(targets), "damaged": n,
           "damaged_bricks": sum(t.is_brick for t, _ in damaged),
           "verify": {"detected": int(sum(found)), "fraction": sum(found) / n,
                      "problems": len(report.problems), "seconds": round(verify_s, 3),
                      "missed": [f"{t.array} {t.index} {how}" for (t, how), f in zip(damaged, found)
                                 if not f]}}
    try:
        render(work, size, vpp, "error")
        out["render_error_policy"] = {"stopped": False}
    except LfsimError as e:
        out["render_error_policy"] = {"stopped": True, "message": str(e)[:160]}

    log: list = []
    bad_bricks = {(int(t.array.split("/")[2]), t.index) for t, _ in damaged if t.is_brick}
    try:
        image, stats, failed = render(work, size, vpp, "parent", log)
        read_bad = bad_bricks & set(log)
        out["render_parent_policy"] = {
            "damaged_bricks_read": len(read_bad), "reported": len(read_bad & failed),
            "reported_undamaged": len(failed - bad_bricks), "failed_bricks_stat": stats["failed_bricks"],
            "fraction": len(read_bad & failed) / len(read_bad) if read_bad else None,
            "psnr_vs_clean_db": round(psnr(image, reference), 2)}
    except LfsimError as e:
        out["render_parent_policy"] = {"refused": True, "message": str(e)[:160]}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default="stent_ct", help="a volume of shared/data/volumes")
    ap.add_argument("--brick", type=int, default=16)
    ap.add_argument("--fraction", type=float, default=0.01)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--size", default="256x192")
    ap.add_argument("--voxels-per-pixel", type=float, default=4.0,
                    help="level-of-detail target (larger: finer, more bricks read)")
    ap.add_argument("--backend", default="llvm")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args(argv)

    import warnings

    from lfsim import backend
    from lfsim.renderer import BrickReadWarning
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import NpySource

    warnings.simplefilter("ignore", BrickReadWarning)     # counted in the JSON instead
    backend.select(args.backend)
    size = tuple(int(v) for v in args.size.split("x"))
    volumes = REPO.parent / "shared" / "data" / "volumes"
    rng = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        clean = Path(tmp) / "clean.lfs"
        t0 = time.perf_counter()
        preprocess(NpySource(volumes / args.volume / f"{args.volume}.npy"), clean,
                   BuildParams(brick=args.brick, empty_below=1.0), progress=False)
        build_s = time.perf_counter() - t0
        reference, ref_stats, _ = render(clean, size, args.voxels_per_pixel, "error")
        trials = [trial(clean, Path(tmp) / "work.lfs", args.fraction, rng, size,
                        args.voxels_per_pixel, reference) for _ in range(args.trials)]
    damaged = sum(t["damaged"] for t in trials)
    parent = [t["render_parent_policy"] for t in trials]
    read = sum(p.get("damaged_bricks_read", 0) for p in parent)
    result = {
        "benchmark": "faults_corrupt", "backend": backend.current(), "volume": args.volume,
        "brick": args.brick, "fraction": args.fraction, "size": list(size),
        "voxels_per_pixel": args.voxels_per_pixel, "build_seconds": round(build_s, 2),
        "reference_working_set_bricks": ref_stats["working_set_bricks"],
        "reference_psnr_vs_black_db": round(psnr(reference, np.zeros_like(reference)), 2),
        "summary": {
            "damaged_chunks": damaged,
            "verify_detected_fraction": sum(t["verify"]["detected"] for t in trials) / damaged,
            "render_error_policy_stopped": sum(t["render_error_policy"]["stopped"] for t in trials),
            "render_parent_refused": sum(bool(p.get("refused")) for p in parent),
            "render_damaged_bricks_read": read,
            "render_detected_fraction": (sum(p.get("reported", 0) for p in parent) / read
                                         if read else None),
        },
        "trials": trials,
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return result


if __name__ == "__main__":
    main()
