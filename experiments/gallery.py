"""Gallery of the illustrative tools (SPEC §4) on a real MRI head, each at two view angles.

Builds a brick store of a real volume from ``../shared/data/volumes`` (default ``chris_t1``, a T1
MRI of a head with skull), and renders with :class:`lfsim.renderer.renderer.VolumeRenderer`, one
row per tool, the tool posed for the front view (axis along the 0° view direction) and the camera
at 0° (looking straight at the tool, at the face: the head's front is +y and its top +z in the
centred volume) and at ``--angle`` degrees round the vertical (z) axis, side by side, so the view
dependence can be seen:

- plain DVR; clip plane (the front removed facing it, context back at an angle, cut emphasised);
- context-preserving probe (silhouette edges kept only looking along its axis);
- band picker with MImDA (only the band facing the tool; context at an angle, the band still
  shining through);
- view-dependent layer (the skin gone seen from the front, back from the side);
- multilevel shading (unsharp masking and exaggerated shading from two levels);
- a three-tool chain (clip plane, probe, layer) in one kernel;
- transparent material with continuous refraction.

Writes ``OUT/gallery.png`` and ``OUT/gallery.json`` (the configuration of every row and its frame
time; default ``OUT`` = ``out/gallery``). Usage::

    python experiments/gallery.py [--volume chris_t1] [--size 192] [--angle 60] [--out DIR]
                                  [--only probe,band]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
VOLUMES = REPO.parent / "shared" / "data" / "volumes"


def build_store(volume: str, workdir: Path):
    from lfsim.store import BrickStore, BuildParams, preprocess
    from lfsim.volume import NpySource

    out = workdir / f"{volume}.lfs"
    preprocess(NpySource(VOLUMES / volume / f"{volume}.npy"), out, BuildParams(brick=16))
    return BrickStore(out)


def rows(store, voxel_size: float):
    """(label, transfer function preset, enhancer configs, MImDA γ or None, refraction)."""
    lo, hi = store.value_range
    at = lambda *u: [lo + (hi - lo) * x for x in u]  # noqa: E731  (normalised axis → source units)
    clip = {"type": "clip_plane", "normal": [0, 1, 0], "point": [0, 0.02, 0], "thickness": 0.015}
    probe = {"type": "probe", "centre": [0, 0.3, 0.05], "radius": 0.2, "axis": [0, -1, 0],
             "gradient_max": (hi - lo) / (4 * voxel_size), "g_low": 0.05, "g_high": 0.4}
    # T1: scalp ≈ 0.4–0.5, grey matter ≈ 0.35, white matter ≈ 0.5 of the range, skull dark
    skin = {"type": "view_layer", "band": at(0.28, 0.32, 0.45, 0.49), "axis": [0, -1, 0],
            "opacity": [[0, 0.03], [25, 0.03], [55, 1.0]]}
    return [
        ("plain", "mri_head", [], None, False),
        ("clip plane", "mri_head", [clip], None, False),
        ("probe", "mri_head", [probe], None, False),
        ("band picker + MImDA", "mri_head",
         [{"type": "band_picker", "band": at(0.47, 0.5, 0.56, 0.6), "axis": [0, -1, 0]}], 0.8,
         False),
        ("view layer (scalp, GM)", "mri_head", [skin], None, False),
        ("multilevel shading", "mri_head",
         [{"type": "multilevel_shading", "unsharp": 2.0, "exaggeration": 0.6}], None, False),
        ("chain: clip, probe, layer", "mri_head", [clip, probe, skin], None, False),
        ("transparent + refraction", "transparent", [], None, True),
    ]


def render_row(store, label, preset, configs, gamma, refraction, cameras, m) -> tuple[list, float]:
    from lfsim.renderer import (
        MImDA,
        RenderSettings,
        TransferFunction,
        View,
        VolumeRenderer,
    )
    from lfsim.renderer.enhancers import chain_from_config

    tf = TransferFunction.preset(preset)
    compositor = None if gamma is None else MImDA(gamma)
    images, times = [], []
    with VolumeRenderer(store, tf, settings=RenderSettings(refraction=refraction),
                        enhancers=chain_from_config(configs), compositor=compositor,
                        module=m) as r:
        for cam in cameras:
            rays, views = cam.rays(m), [View.of_camera(cam)]
            r.converge(rays, views, max_frames=40)
            frame = r.frame(rays, views)
            times.append(frame.timings_ms["render"])
            images.append(frame.output.image(cam.width, cam.height))
    print(f"  {label:28s} {min(times):7.1f} ms/frame", flush=True)
    return images, float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default="chris_t1")
    ap.add_argument("--size", type=int, default=192, help="tile width and height, pixels")
    ap.add_argument("--angle", type=float, default=60.0, help="second view, degrees round z")
    ap.add_argument("--distance", type=float, default=1.8, help="camera distance, metres")
    ap.add_argument("--out", default=str(REPO / "out" / "gallery"))
    ap.add_argument("--backend", default="llvm")
    ap.add_argument("--only", default="", help="comma-separated words: render matching rows only")
    args = ap.parse_args()

    from lfsim import backend
    from lfsim.display_model import contact_sheet, save_png
    from lfsim.renderer import PinholeCamera, VolumeGeometry

    backend.select(args.backend)
    m = backend.array_module()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        store = build_store(args.volume, Path(tmp))
        print(f"store {store!r} built in {time.perf_counter() - t0:.1f} s", flush=True)
        geometry = VolumeGeometry.centred(store.layout.shape,
                                          tuple(store.manifest["source"]["spacing_xyz"]))
        cameras = []
        for angle in (0.0, args.angle):
            a = np.radians(angle)
            cameras.append(PinholeCamera(position=(args.distance * np.sin(a),
                                                   args.distance * np.cos(a), 0.0),
                                         target=(0, 0, 0), up=(0, 0, 1), fov_deg=34,
                                         width=args.size, height=args.size))
        tiles, labels, record = [], [], []
        for label, preset, configs, gamma, refraction in rows(store, geometry.voxel_size):
            if args.only and not any(w in label for w in args.only.split(",")):
                continue
            images, ms = render_row(store, label, preset, configs, gamma, refraction, cameras, m)
            tiles += images
            labels += [f"{label} 0", f"{label} {args.angle:g}"]
            record.append({"row": label, "tf": preset, "enhancers": configs, "mimda_gamma": gamma,
                           "refraction": refraction, "render_ms_median": round(ms, 1)})
    sheet = contact_sheet(np.stack(tiles), columns=2, labels=labels)
    save_png(out / "gallery.png", sheet)
    (out / "gallery.json").write_text(json.dumps(
        {"volume": args.volume, "size": args.size, "angles": [0, args.angle],
         "backend": backend.current(), "rows": record}, indent=1))
    print(f"wrote {out / 'gallery.png'}")


if __name__ == "__main__":
    main()
