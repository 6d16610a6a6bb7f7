"""Observer prediction time per eye view: Mitsuba + all_projectors integrator vs the analytic
predictor, on the default display (holovizio72: 72 projectors, 800x600 synthetic images).

Measures, on the selected backend (``--backend``; LLVM uses all cores), the median of ``--repeats``
runs after one warm-up (which also compiles the kernels; scene loading and the analytic
predictor's one-off image upload are reported apart) at the eye resolution ``--width`` x
``--height`` (default 1920x1080): each predictor with its image left on the device (evaluated and
synchronised) and with the read-back to a NumPy image; plus the analytic predictor with
``--batch`` eyes in one kernel, and the agreement of the two (PSNR, SSIM). Writes JSON to
``--out`` (default stdout)::

    .venv/bin/python benchmarks/observer.py --out benchmarks/observer.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np


def _images(display) -> np.ndarray:
    nx, ny = display.projector_resolution
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    out = np.empty((display.projector_count, ny, nx, 3), np.float32)
    for k in range(display.projector_count):
        out[k, ..., 0] = (ii + 0.5) / nx
        out[k, ..., 1] = (jj + 0.5) / ny
        out[k, ..., 2] = 0.5 + 0.5 * np.sin(k / 5.0)
    return out


def _median(fn, repeats: int) -> float:
    """Median wall time of ``fn`` (which must synchronise) over ``repeats`` runs after a warm-up."""
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--width", type=int, default=1920)
    ap.add_argument("--height", type=int, default=1080)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument("--backend", default=None, help="llvm, cuda or auto (default: LFSIM_BACKEND)")
    args = ap.parse_args()

    from lfsim import backend
    backend.select(args.backend)
    import drjit as dr
    import mitsuba as mi
    mi.set_variant(backend.mitsuba_variant())

    from lfsim.display_model import Display
    from lfsim.observer import (
        EyeCamera,
        build_scene,
        eye_radiance,
        predict_radiance,
        predict_views,
        prepare_images,
        psnr,
        render_eye_view,
        ssim,
    )

    display = Display.preset("holovizio72")
    images = _images(display)
    res = (args.width, args.height)
    cam = EyeCamera((0.1, 0.05, 2.0), resolution=res)

    t = time.perf_counter()
    scene = build_scene(display, images, cam)
    load_s = time.perf_counter() - t
    mitsuba_img = {}

    def run_mitsuba():
        mitsuba_img["v"] = render_eye_view(scene)

    def run_mitsuba_device():
        eye_radiance(scene)
        dr.sync_thread()

    mitsuba_s = _median(run_mitsuba, args.repeats)
    mitsuba_dev_s = _median(run_mitsuba_device, args.repeats)
    t = time.perf_counter()
    uploaded = prepare_images(images, display)
    dr.eval(uploaded.texels)
    upload_s = time.perf_counter() - t
    analytic_img = {}

    def run_analytic():
        analytic_img["v"] = predict_views(display, uploaded, [cam])[0]

    def run_analytic_device(cams):
        predict_radiance(display, uploaded, cams)
        dr.sync_thread()

    analytic_s = _median(run_analytic, args.repeats)
    analytic_dev_s = _median(lambda: run_analytic_device([cam]), args.repeats)
    eyes = [EyeCamera((x, 0.05, 2.0), resolution=res)
            for x in np.linspace(-0.6, 0.6, args.batch)]
    batch_s = _median(lambda: run_analytic_device(eyes), max(1, args.repeats - 1))

    a, m = analytic_img["v"], mitsuba_img["v"]
    report = {
        "benchmark": "observer eye view",
        "display": "holovizio72 (72 x 800x600 projectors)",
        "eye_resolution": list(res),
        "machine": {"cpu": platform.processor() or platform.machine(),
                    "cores": len(os.sched_getaffinity(0)), "drjit_threads": dr.thread_count(),
                    "backend": backend.current()},
        "scene_load_s": round(load_s, 3),
        "repeats": args.repeats, "statistic": "median",
        "mitsuba_all_projectors_1spp_ms": {"on_device": round(mitsuba_dev_s * 1e3, 2),
                                           "with_readback": round(mitsuba_s * 1e3, 2)},
        "analytic_image_upload_s": round(upload_s, 3),
        "analytic_ms": {"on_device": round(analytic_dev_s * 1e3, 2),
                        "with_readback": round(analytic_s * 1e3, 2)},
        "analytic_batched_ms_per_view": round(batch_s / args.batch * 1e3, 3),
        "analytic_batched_views_per_s": round(args.batch / batch_s, 1),
        "analytic_batch": args.batch,
        "agreement": {"psnr_db": round(psnr(a, m), 2), "ssim": round(ssim(a, m), 5)},
    }
    text = json.dumps(report, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
