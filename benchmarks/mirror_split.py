"""What per-pixel mirror splitting costs: the split seed display (``holovizio72``) against the
whole-screen layout (``unsplit72``), side by side in one run (prints JSON; ``--out`` writes it).

Both displays have 72 projectors of the same screen; they differ in the centre of projection of a
pixel (per pixel ``E`` or its mirror image ``E'`` on the split display, one per projector on the
other) and in the Mitsuba scene (mirrors as geometry and two traced mirror paths per projector on
both: unsplit72 has mirrors too, so the path count is the same; the split display's paths succeed
more often). Measured on the selected backend (``--backend`` or ``LFSIM_BACKEND``), medians of
``--repeats`` runs after a warm-up that also compiles, the two displays timed back to back in
every repeat (so both see the same machine load):

* ``rays_ms``: Eq. 1 ray generation of all 72 views at ``--size`` (the only light-field stage the
  split changes), evaluated and synchronised;
* ``lightfield_frame_ms``: one steady light-field frame of the converged working set (embryo scan,
  ``--volume``) at ``--size`` per view; the rays differ, so this also shows the ray caster's share;
* ``analytic_ms``: the analytic observer's eye view at ``--eye`` (72 projector images of
  ``--image``), on the device;
* ``mitsuba_ms``: Mitsuba + ``all_projectors`` at ``--mitsuba-eye``, on the device.

    .venv/bin/python benchmarks/mirror_split.py --out benchmarks/results/mirror_split_cpu.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# the shared real volumes (LFSIM_SHARED_VOLUMES: a copy elsewhere, e.g. on a GPU machine)
VOLUMES = Path(os.environ.get("LFSIM_SHARED_VOLUMES", REPO.parent / "shared" / "data" / "volumes"))
DISPLAYS = ("holovizio72", "unsplit72")


def _images(display, size) -> np.ndarray:
    nx, ny = size
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    out = np.empty((display.projector_count, ny, nx, 3), np.float32)
    for k in range(display.projector_count):
        out[k] = np.stack([(ii + 0.5) / nx, (jj + 0.5) / ny, np.full_like(ii, 0.5 + 0.5 * np.sin(k / 5.0),
                                                                           dtype=float)], -1)
    return out


def _stages(d, args, store, stack, row: dict) -> dict:
    """The measured stages of display ``d`` as synchronising callables; fills ``row`` with the
    one-off figures (scene load, agreement)."""
    import drjit as dr

    from lfsim.display_model import generate_rays
    from lfsim.observer import (
        EyeCamera,
        build_scene,
        eye_radiance,
        predict_radiance,
        predict_view,
        prepare_images,
        psnr,
        render_eye_view,
    )

    out = {"rays": lambda: (dr.eval(generate_rays(d, resolution=args.size)), dr.sync_thread())}
    if store is not None:
        from lfsim.display_model import LightFieldRenderer
        from lfsim.renderer import TransferFunction
        lfr = stack.enter_context(LightFieldRenderer(store, d, TransferFunction.load("moderately_opaque"),
                                                     resolution=args.size))
        lfr.converge()
        out["lightfield_frame"] = lambda: (lfr.frame(), dr.sync_thread())
    imgs = _images(d, args.image)
    up = prepare_images(imgs, d)
    cam = EyeCamera((0.1, 0.05, 2.0), resolution=args.eye)
    out["analytic"] = lambda: (predict_radiance(d, up, [cam]), dr.sync_thread())
    mcam = EyeCamera((0.1, 0.05, 2.0), resolution=args.mitsuba_eye)
    t = time.perf_counter()
    scene = build_scene(d, imgs, mcam)
    row["mitsuba_scene_load_s"] = round(time.perf_counter() - t, 3)
    out["mitsuba"] = lambda: (eye_radiance(scene), dr.sync_thread())
    row["mitsuba_vs_analytic_psnr_db"] = round(psnr(predict_view(d, up, mcam),
                                                    render_eye_view(scene)), 2)
    return out


def _size(text: str) -> tuple[int, int]:
    w, h = (int(v) for v in text.lower().split("x"))
    return w, h


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=_size, default=(100, 75), help="light-field view WxH")
    ap.add_argument("--image", type=_size, default=(200, 150), help="projector image WxH (observer)")
    ap.add_argument("--eye", type=_size, default=(480, 270), help="analytic eye view WxH")
    ap.add_argument("--mitsuba-eye", type=_size, default=(160, 90), help="Mitsuba eye view WxH")
    ap.add_argument("--volume", default="embryo")
    ap.add_argument("--no-render", action="store_true", help="skip the light-field frame")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--backend", default=None, help="llvm, cuda or auto (default: LFSIM_BACKEND)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from lfsim import backend
    name = backend.select(args.backend)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant(backend.mitsuba_variant())

    from lfsim.display_model import Display

    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp, contextlib.ExitStack() as stack:
        store = None
        if not args.no_render:
            from lfsim.store import BuildParams, preprocess
            from lfsim.volume import NpySource
            store = Path(tmp) / f"{args.volume}.lfs"
            preprocess(NpySource(VOLUMES / args.volume / f"{args.volume}.npy"), store,
                       BuildParams(brick=32, empty_below=6.0))
        # ---- set up both displays: one callable per measured stage (each synchronises) ------
        runs: dict[str, dict] = {}
        for disp in DISPLAYS:
            d = Display.preset(disp)
            rows[disp] = {"display": repr(d).splitlines()[2].strip(),
                          "virtual_centres": len(d.virtual_centres())}
            runs[disp] = _stages(d, args, store, stack, rows[disp])
        # ---- interleaved: every repeat times split and unsplit back to back ----------------
        for stage in runs[DISPLAYS[0]]:
            times = {disp: [] for disp in DISPLAYS}
            for disp in DISPLAYS:
                runs[disp][stage]()                                 # warm-up, compile
            for _ in range(args.repeats):
                for disp in DISPLAYS:
                    t = time.perf_counter()
                    runs[disp][stage]()
                    times[disp].append(time.perf_counter() - t)
            for disp in DISPLAYS:
                rows[disp][f"{stage}_ms"] = round(statistics.median(times[disp]) * 1e3, 3)

    split, unsplit = rows["holovizio72"], rows["unsplit72"]
    ratio = {k: round(split[k] / unsplit[k], 3) for k in split
             if k.endswith("_ms") and unsplit.get(k)}
    report = {"benchmark": "mirror_split", "backend": name,
              "machine": {"cpu": platform.processor() or platform.machine(),
                          "cores": len(os.sched_getaffinity(0)), "drjit_threads": dr.thread_count()},
              "statistic": f"median of {args.repeats}",
              "sizes": {"lightfield_view": list(args.size), "projector_image": list(args.image),
                        "analytic_eye": list(args.eye), "mitsuba_eye": list(args.mitsuba_eye)},
              "split": split, "unsplit": unsplit, "split_over_unsplit": ratio}
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
