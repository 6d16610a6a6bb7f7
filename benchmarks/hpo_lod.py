"""Isotropic against anisotropic (horizontal-parallax-only) level of detail on the light-field
display: bricks, time and image quality (prints JSON; ``--out`` also writes it).

A real volume (default the embryo scan, 256³ uint8, lossless in 8-bit bricks) is bricked into a
temporary store and shown on the ``holovizio72`` display (Φ = 0.8°, s0 = 1.5 mm, 600 projector
rows on 0.90 m: p_v = 1.5 mm, V_z = 2 m) in two placements: ``fit`` (:meth:`Placement.fit`, the
largest centred one: the model straddles the screen, where ``s(z)`` is finest) and ``behind``
(0.6 m long, centred 0.4 m behind the screen, where ``s(z)`` asks for coarser levels). A few projectors
(``--views``) are rendered at ``--size``; the default keeps all 600 rows, so vertical detail is
the display's, and 320 columns.

Modes (``LightFieldRenderer(lod=...)``), each converged with culling on:

* ``isotropic``: ``s(z) = s0 + 2 |z| tan(Φ/2)`` in every direction (SPEC §1);
* ``anisotropic``: the level from ``min(s(z), p_v (V_z − z) / V_z)``
  (:func:`lfsim.display_model.lightfield.display_footprint`).

Per mode: ``working_set_bricks`` (bricks the converged cut uses), ``cache_mb``, converge seconds,
best steady frame (ms), and quality against the dense level-0 reference ray caster
(:func:`lfsim.renderer.reference.render_reference`, same rays, an independent path): PSNR of the
premultiplied RGB over black, and the sharpness ratios ``mean |∂I/∂y|`` / reference (vertical)
and ``mean |∂I/∂x|`` / reference (horizontal), 1 = as sharp as level 0.

``--eye-view`` adds what an eye at ``V`` sees (``eye_view``, placement ``behind``): all projectors
at ``--eye-size``, the analytic predictor (:func:`lfsim.observer.quality.perceived_views`, the
screen's lobe Φ blurs horizontally), against the predicted view of a level-0 light field
(``lod_bias = −20``): whether the vertical gain survives the display's optics.

    .venv/bin/python benchmarks/hpo_lod.py --eye-view --out benchmarks/results/hpo_lod_cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
VOLUMES = REPO.parent / "shared" / "data" / "volumes"
MODES = ("isotropic", "anisotropic")


def quality(img: np.ndarray, ref: np.ndarray) -> dict:
    """PSNR (dB, peak 1; None where identical) of RGB and the vertical / horizontal
    gradient-energy ratios; images (n, H, W, 3 or 4)."""
    a, b = img[..., :3].astype(np.float64), ref[..., :3].astype(np.float64)
    mse = float(np.mean((a - b) ** 2))
    grad = lambda x, ax: float(np.mean(np.abs(np.diff(x, axis=ax))))  # noqa: E731
    return {"psnr_db": round(10 * np.log10(1.0 / mse), 2) if mse > 0 else None,
            "vertical_sharpness": round(grad(a, 1) / grad(b, 1), 4),
            "horizontal_sharpness": round(grad(a, 2) / grad(b, 2), 4)}


def run_mode(store, display, tf, views, size, lod, repeat, placement):
    import drjit as dr

    from lfsim.display_model import LightFieldRenderer

    with LightFieldRenderer(store, display, tf, views=views, resolution=size, lod=lod,
                            placement=placement) as lfr:
        t0 = time.perf_counter()
        frames = len(lfr.converge().frames)
        converge_s = time.perf_counter() - t0
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            lf = lfr.frame()
            dr.sync_thread()
            best = min(best, (time.perf_counter() - t0) * 1e3)
        last = lf.frames[-1].stats
        out = {"working_set_bricks": last.working_set_bricks,
               "cache_mb": round(last.cache_bytes / 2**20, 2),
               "converge": {"frames": frames, "seconds": round(converge_s, 2)},
               "frame_ms_best": round(best, 1), "footprint": repr(lfr.footprint)}
        return out, lf.images, lfr


def eye_view(store, display, tf, placement, size, eye_res) -> dict:
    """Predicted eye view at V of each mode's full light field against a level-0 light field's."""
    from lfsim.display_model import render_lightfield
    from lfsim.observer import EyeCamera, perceived_views
    from lfsim.renderer import RenderSettings

    cam = EyeCamera(tuple(display.observer), resolution=eye_res)
    runs = {lod: dict(lod=lod) for lod in MODES}
    runs["level0"] = dict(settings=RenderSettings(lod_bias=-20.0))
    seen, out = {}, {"projector_resolution": list(size), "eye_resolution": list(eye_res)}
    for name, kw in runs.items():
        t0 = time.perf_counter()
        lf = render_lightfield(store, display, tf, placement=placement, resolution=size, **kw)
        out[f"{name}_bricks"] = lf.frames[-1].stats.working_set_bricks
        out[f"{name}_render_s"] = round(time.perf_counter() - t0, 1)
        seen[name] = perceived_views(display, lf.images, [cam])          # (1, H, W, 3)
    for lod in MODES:
        out[lod] = quality(seen[lod], seen["level0"])
    return out


def reference_images(lfr, store, volume, tf, n_views, size) -> np.ndarray:
    """The dense level-0 reference along the renderer's own rays, (n, H, W, 4)."""
    from lfsim.renderer import PreintegratedTF, render_reference

    m = lfr.module
    ptf = PreintegratedTF.bind(tf, value_range=store.value_range, float_type=m.Float)
    s = lfr.renderer.caster.settings
    rgba, _ = render_reference(lfr.rays, np.asarray(volume, np.float32), ptf,
                               lfr.renderer.geometry, s)
    nx, ny = size
    img = np.stack([np.asarray(c, np.float32) for c in (rgba.x, rgba.y, rgba.z, rgba.w)], -1)
    return img.reshape(n_views, ny, nx, 4)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default="embryo")
    ap.add_argument("--brick", type=int, default=16)
    ap.add_argument("--display", default="holovizio72")
    ap.add_argument("--views", default="18,36,54")
    ap.add_argument("--size", default="320x600", help="WIDTHxHEIGHT per projector")
    ap.add_argument("--tf", default="moderately_opaque")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--placements", default="fit,behind", help="fit and/or behind")
    ap.add_argument("--eye-view", action="store_true", help="also the predicted eye view at V")
    ap.add_argument("--eye-size", default="100x300", help="WIDTHxHEIGHT per projector for it")
    ap.add_argument("--backend", default=None)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from lfsim import backend
    name = backend.select(args.backend)
    from lfsim.display_model import Display, Placement, default_placement, parse_views
    from lfsim.renderer import TransferFunction
    from lfsim.store import BrickStore, BuildParams, preprocess
    from lfsim.volume import NpySource

    display = Display.preset(args.display)
    size = tuple(int(v) for v in args.size.split("x"))
    views = parse_views(args.views, display.projector_count)
    tf = TransferFunction.load(args.tf)
    src = VOLUMES / args.volume / f"{args.volume}.npy"
    volume = np.load(src)
    report = {"benchmark": "hpo_lod", "backend": name, "machine": os.uname().nodename,
              "volume": args.volume, "shape_zyx": list(volume.shape), "brick": args.brick,
              "display": args.display, "views": views, "resolution": list(size),
              "vertical_pitch_m": display.screen_height / display.projector_resolution[1],
              "placements": {}}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{args.volume}.lfs"
        preprocess(NpySource(src), path, BuildParams(brick=args.brick))
        store = BrickStore(path)
        placements = {"fit": default_placement(store, display),
                      "behind": Placement(position=(0.0, 0.0, -0.4), scale=0.6)}
        for where in args.placements.split(","):
            out = report["placements"][where] = {"placement": repr(placements[where]),
                                                 "modes": {}}
            ref = None
            for lod in MODES:
                stats, images, lfr = run_mode(store, display, tf, views, size, lod, args.repeat,
                                              placements[where])
                if ref is None:
                    t0 = time.perf_counter()
                    ref = reference_images(lfr, store, volume, tf, len(views), size)
                    out["reference_s"] = round(time.perf_counter() - t0, 2)
                    out["voxel_size_m"] = lfr.renderer.geometry.voxel_size
                stats["quality"] = quality(images, ref)
                out["modes"][lod] = stats
            iso, hpo = out["modes"]["isotropic"], out["modes"]["anisotropic"]
            out["anisotropic_over_isotropic"] = {
                "bricks": round(hpo["working_set_bricks"] / iso["working_set_bricks"], 3),
                "frame_time": round(hpo["frame_ms_best"] / iso["frame_ms_best"], 3),
                "psnr_gain_db": (None if None in (hpo["quality"]["psnr_db"], iso["quality"]["psnr_db"])
                                 else round(hpo["quality"]["psnr_db"] - iso["quality"]["psnr_db"], 2))}
        if args.eye_view:
            report["eye_view"] = eye_view(store, display, tf, placements["behind"],
                                          tuple(int(v) for v in args.eye_size.split("x")),
                                          (320, 360))
    text = json.dumps(report, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
