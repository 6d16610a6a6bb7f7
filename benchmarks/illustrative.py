"""Cost of the illustrative tools (SPEC §4, §6): each tool and a three-tool chain relative to plain
rendering, and the frame time of transparent material with and without continuous refraction.

The seed reports, at 1024×576 on a GTX 280: 23–60 Hz moderately opaque, 11–39 Hz transparent,
7–32 Hz with refraction, tools about −10 %. Here the renderer converges its working set on the
view once per transfer function (plain rendering), then renders ``--repeats`` frames of the same
view per configuration (new enhancers reuse the working set; the first frame of each compiles and
is not timed). Reported per configuration: median kernel time (ms), Hz, and the change against
plain rendering (negative = slower, like the seed's "−10 %").

Usage::

    python benchmarks/illustrative.py [--store S.lfs] [--backend llvm|cuda] [--size 1024x576]
                                      [--repeats 3]

Without ``--store`` it builds the embryo 256³ store from ``../shared/data/volumes`` in a temp dir
(on the H100, pass the 4K³-class store). Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def tools(store, voxel_size: float) -> dict:
    """Configurations (name → (enhancer configs, MImDA γ or None)), posed for a front view."""
    lo, hi = store.value_range
    at = lambda *u: [lo + (hi - lo) * x for x in u]  # noqa: E731
    clip = {"type": "clip_plane", "normal": [0, 0, 1], "point": [0, 0, 0.05], "thickness": 0.02}
    probe = {"type": "probe", "centre": [0, 0, 0.2], "radius": 0.2, "axis": [0, 0, -1],
             "gradient_max": (hi - lo) / (4 * voxel_size)}
    layer = {"type": "view_layer", "band": at(0.1, 0.15, 0.3, 0.4), "axis": [0, 0, -1],
             "opacity": [[0, 0.1], [30, 0.1], [60, 1.0]]}
    band = {"type": "band_picker", "band": at(0.3, 0.4, 0.6, 0.7), "axis": [0, 0, -1]}
    return {"plain": ([], None), "mimda": ([], 0.5), "clip_plane": ([clip], None),
            "probe": ([probe], None), "band_picker+mimda": ([band], 0.5),
            "view_layer": ([layer], None),
            "multilevel_shading": ([{"type": "multilevel_shading", "unsharp": 1.0,
                                     "exaggeration": 0.5}], None),
            "chain3": ([clip, probe, layer], None)}


def timed(renderer, rays, views, repeats: int) -> dict:
    renderer.frame(rays, views)                                   # compile (or load) the kernel
    frames = [renderer.frame(rays, views) for _ in range(repeats)]
    ms = statistics.median(f.timings_ms["render"] for f in frames)
    return {"render_ms": round(ms, 2), "hz": round(1e3 / ms, 2),
            "bricks": frames[-1].stats.working_set_bricks}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", help="brick store (default: build embryo 256³ in a temp dir)")
    ap.add_argument("--backend", default=None, help="llvm or cuda (default: lfsim's choice)")
    ap.add_argument("--size", default="1024x576")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--eye", default="0.0,0.15,1.6")
    ap.add_argument("--threads", type=int, default=0, help="LLVM threads (0: Dr.Jit's default)")
    args = ap.parse_args()

    import drjit as dr

    from lfsim import backend
    from lfsim.renderer import (
        MImDA,
        PinholeCamera,
        RenderSettings,
        TransferFunction,
        View,
        VolumeRenderer,
    )
    from lfsim.renderer.enhancers import chain_from_config
    from lfsim.store import BrickStore

    if args.backend:
        backend.select(args.backend)
    m = backend.array_module()
    if args.threads:
        dr.set_thread_count(args.threads)
    w, h = (int(v) for v in args.size.split("x"))
    camera = PinholeCamera(position=tuple(float(v) for v in args.eye.split(",")), target=(0, 0, 0),
                           fov_y_deg=30, width=w, height=h)
    rays, views = camera.rays(m), [View.of_camera(camera)]
    store = BrickStore(args.store) if args.store else _embryo_store()
    result = {"benchmark": "illustrative", "backend": backend.current(), "size": [w, h],
              "store": str(store.path),
              "machine": os.uname().nodename, "tools": {}, "transparent": {}}

    # ---- tools on the moderately opaque TF, one converged working set ---------------------
    with VolumeRenderer(store, TransferFunction.preset("moderately_opaque"), module=m) as r:
        r.converge(rays, views, max_frames=200)
        for name, (configs, gamma) in tools(store, r.geometry.voxel_size).items():
            r.set_enhancers(chain_from_config(configs))
            r.set_compositor(None if gamma is None else MImDA(gamma))
            result["tools"][name] = {"enhancers": [c["type"] for c in configs], "mimda_gamma": gamma,
                                     **timed(r, rays, views, args.repeats)}
    plain = result["tools"]["plain"]["render_ms"]
    for entry in result["tools"].values():
        entry["change_vs_plain"] = round(plain / entry["render_ms"] - 1.0, 3)

    # ---- transparent, with and without refraction -----------------------------------------
    for refraction in (False, True):
        with VolumeRenderer(store, TransferFunction.preset("transparent"), module=m,
                            settings=RenderSettings(refraction=refraction)) as r:
            r.converge(rays, views, max_frames=200)
            result["transparent"]["refraction" if refraction else "plain"] = timed(
                r, rays, views, args.repeats)
    t = result["transparent"]
    t["refraction"]["change_vs_plain"] = round(t["plain"]["render_ms"] / t["refraction"]["render_ms"]
                                               - 1.0, 3)
    print(json.dumps(result, indent=1))


def _embryo_store():
    from lfsim.store import BrickStore, BuildParams, preprocess
    from lfsim.volume import NpySource

    src = REPO.parent / "shared" / "data" / "volumes" / "embryo" / "embryo.npy"
    out = Path(tempfile.mkdtemp()) / "embryo.lfs"
    preprocess(NpySource(src), out, BuildParams(empty_below=12.0))
    return BrickStore(out)


if __name__ == "__main__":
    main()
