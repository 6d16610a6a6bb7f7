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

Each row is a scene file of ``experiments/scenes/`` (:mod:`lfsim.display_model.scene`: TF,
compositor, refraction, enhancer chain), loaded through the public API. Their band limits and
``gradient_max`` are in source units of an 8-bit volume (0-255) whose longest side, 256 voxels,
is scaled to 1 m, as ``chris_t1``; another volume gets a note that they may not fit it.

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
SCENES = REPO / "experiments" / "scenes"
#: (label, scene file): one row each, in this order
ROWS = [("plain", "dvr.toml"), ("clip plane", "clip_context.toml"), ("probe", "probe.toml"),
        ("band picker + MImDA", "mimda_bandpicker.toml"), ("view layer (scalp, GM)", "layers.toml"),
        ("multilevel shading", "multilevel_shading.toml"),
        ("chain: clip, probe, layer", "chain.toml"),
        ("transparent + refraction", "refraction.toml")]


def build_store(volume: str, workdir: Path):
    from lfsim.store import BrickStore, BuildParams, preprocess
    from lfsim.volume import NpySource

    out = workdir / f"{volume}.lfs"
    preprocess(NpySource(VOLUMES / volume / f"{volume}.npy"), out, BuildParams(brick=16))
    return BrickStore(out)


def rows():
    """(label, scene file, :class:`~lfsim.display_model.scene.Scene`) of every row."""
    from lfsim.display_model import Scene

    return [(label, name, Scene.load(SCENES / name)) for label, name in ROWS]


def render_row(store, label, scene, cameras, m) -> tuple[list, float]:
    from lfsim.renderer import View, VolumeRenderer

    settings = scene.render_settings()
    images, times = [], []
    with VolumeRenderer(store, scene.transfer_function(), settings=settings,
                        enhancers=scene.chain(),
                        compositor=scene.compositor_object(settings.early_termination),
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
                                         target=(0, 0, 0), up=(0, 0, 1), fov_y_deg=34,
                                         width=args.size, height=args.size))
        if tuple(store.value_range) != (0.0, 255.0) or geometry.voxel_size != 1 / 256:
            print(f"note: the scenes are written for an 8-bit volume of 256 voxels on its longest "
                  f"side (chris_t1); {args.volume} has values {store.value_range} and voxels of "
                  f"{geometry.voxel_size:.3g} m: bands and gradient_max may not fit it", flush=True)
        tiles, labels, record = [], [], []
        for label, name, scene in rows():
            if args.only and not any(w in label for w in args.only.split(",")):
                continue
            images, ms = render_row(store, label, scene, cameras, m)
            tiles += images
            labels += [f"{label} 0", f"{label} {args.angle:g}"]
            record.append({"row": label, "scene": f"experiments/scenes/{name}",
                           "tf": scene.tf, "enhancers": [dict(e) for e in scene.to_dict().get(
                               "enhancer", [])],
                           "mimda_gamma": scene.gamma if scene.compositor == "mimda" else None,
                           "refraction": bool(scene.refraction),
                           "render_ms_median": round(ms, 1)})
    sheet = contact_sheet(np.stack(tiles), columns=2, labels=labels)
    save_png(out / "gallery.png", sheet)
    (out / "gallery.json").write_text(json.dumps(
        {"volume": args.volume, "size": args.size, "angles": [0, args.angle],
         "backend": backend.current(), "rows": record}, indent=1))
    print(f"wrote {out / 'gallery.png'}")


if __name__ == "__main__":
    main()
