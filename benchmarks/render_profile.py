"""Where a converged frame's time goes (prints JSON): what limits the out-of-core renderer.

On one converged cut (1024×576, 1 voxel/pixel, culling on) this separates

- the working-set update of a steady frame (CPU, NumPy; per stage),
- tracing + launch of the kernel (Python / Dr.Jit, CPU) from its execution on the device
  (Dr.Jit's kernel history),

and re-renders the same cut with one setting changed at a time — no shading (no gradient
lookups), no multilevel blending, a step of one voxel, earlier termination, tracing every frame
instead of replaying the frozen kernel — so the cost of each part shows as the difference, with
the image's PSNR against the default settings.

Usage::

    python benchmarks/render_profile.py --store S.lfs [--tf moderately_opaque] [--repeats 10]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

VARIANTS = {
    "default": {},
    "unshaded": {"diffuse": 0.0, "specular": 0.0},
    "single_level": {"multilevel": False},
    "step_1": {"step": 1.0},
    "terminate_0.95": {"early_termination": 0.95},
    "step_1_single_level": {"step": 1.0, "multilevel": False},
    "traced_every_frame": {"freeze": False},      # the default kernel, without dr.freeze
}


def kernel_times(render, repeats: int) -> dict:
    """Median wall time of ``render()`` up to its return (trace + launch), to the end of the
    kernel (sync), and the device execution time of the kernels it launched."""
    import drjit as dr

    render()
    dr.sync_thread()
    launch, total, device = [], [], []
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        for _ in range(repeats):
            dr.kernel_history()                               # clear
            t0 = time.perf_counter()
            out = render()
            t1 = time.perf_counter()
            dr.sync_thread()
            t2 = time.perf_counter()
            hist = dr.kernel_history()
            launch.append((t1 - t0) * 1e3)
            total.append((t2 - t0) * 1e3)
            device.append(sum(k.get("execution_time", 0.0) for k in hist))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    med = lambda v: round(statistics.median(v), 3)  # noqa: E731
    return {"trace_launch_ms": med(launch), "kernel_wall_ms": med(total),
            "device_ms": med(device), "kernels": len(hist), "output": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--size", default="1024x576")
    ap.add_argument("--tf", default="moderately_opaque,transparent")
    ap.add_argument("--eye", default="0.3,0.25,1.6")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--backend", default=None)
    args = ap.parse_args()

    from lfsim import backend
    from lfsim.observer import psnr
    from lfsim.renderer import (
        PinholeCamera,
        RayCaster,
        RenderSettings,
        TransferFunction,
        View,
        VolumeRenderer,
    )

    m = backend.array_module(args.backend) if args.backend else backend.array_module()
    w, h = (int(v) for v in args.size.split("x"))
    eye = tuple(float(v) for v in args.eye.split(","))
    camera = PinholeCamera(position=eye, target=(0, 0, 0), fov_y_deg=30, width=w, height=h)
    results = []
    for tf_name in args.tf.split(","):
        with VolumeRenderer(args.store, TransferFunction.preset(tf_name), module=m) as r:
            rays, views = camera.rays(m), [View.of_camera(camera)]
            r.converge(rays, views, max_frames=200)
            steady = [r.frame(rays, views) for _ in range(args.repeats)]
            stages = {k: round(statistics.median(f.stats.timings_ms[k] for f in steady), 3)
                      for k in steady[-1].stats.timings_ms}
            index, atlas = r.ws.index, r.ws.cache.atlas
            variants, reference = {}, None
            for name, change in VARIANTS.items():
                change = dict(change)
                freeze = change.pop("freeze", True)
                caster = RayCaster(replace(RenderSettings(), **change), freeze=freeze)
                t = kernel_times(lambda: caster.render(rays, index, atlas, r.ptf, r.geometry),
                                 args.repeats)
                out = t.pop("output")
                img = out.image(w, h)
                samples = int(np.asarray(out.samples, np.int64).sum())
                if reference is None:
                    reference = img
                t.update(samples=samples,
                         gsamples_per_s_device=round(samples / max(t["device_ms"], 1e-9) / 1e6, 2),
                         psnr_vs_default_db=None if name == "default" else
                         round(float(psnr(reference[..., :3], img[..., :3], data_range=1.0)), 2))
                variants[name] = t
            results.append({
                "tf": tf_name, "nodes": steady[-1].stats.nodes,
                "working_set_bricks": steady[-1].stats.working_set_bricks,
                "frame_ms_median": round(statistics.median(f.timings_ms["total"] for f in steady), 3),
                "working_set_ms_median": round(statistics.median(
                    f.timings_ms["working_set"] for f in steady), 3),
                "working_set_stages_ms": stages, "variants": variants})
    print(json.dumps({"benchmark": "render_profile", "backend": backend.current(), "size": [w, h],
                      "store": args.store, "repeats": args.repeats, "results": results}, indent=1))


if __name__ == "__main__":
    main()
