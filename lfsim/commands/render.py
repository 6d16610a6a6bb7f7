"""``lfsim render STORE -o IMAGE``: a store ray-cast from a pinhole camera (desktop mode)."""

from __future__ import annotations

import json
import sys

from ..errors import LfsimError
from ._args import (add_mesh_option, add_overrides, add_renderer_options, add_scene_option,
                    check_output, overrides, progress, renamed, scene_from_args, size, tf_help,
                    triple)


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render a store from a pinhole camera (desktop mode)",
                       description="Ray-cast an out-of-core store: the working set refines frame "
                       "by frame until it converges (or for --frames frames).")
    p.add_argument("store")
    p.add_argument("-o", "--output", required=True,
                   help="image to write (.png or .exr; its folder must exist)")
    p.add_argument("--size", type=size, default=(1024, 576),
                   help="width x height of the image written, pixels")
    p.add_argument("--tf", default=None, help=tf_help("moderately_opaque"))
    add_scene_option(p)
    add_overrides(p, "tf", "scene")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    g = p.add_argument_group("camera (world metres; the model is centred at the origin and turned "
                             "by its stored orientation: a patient-frame volume faces +z, "
                             "superior up, so the default camera sees it from the front)")
    g.add_argument("--eye", type=triple(float), default=(0.0, 0.0, 2.2), help="X,Y,Z")
    g.add_argument("--target", type=triple(float), default=(0.0, 0.0, 0.0), help="X,Y,Z")
    g.add_argument("--up", type=triple(float), default=(0.0, 1.0, 0.0), help="X,Y,Z")
    renamed(g, "--camera-fov", "--fov", type=float, default=30.0, metavar="DEG",
            help="vertical field of view of the camera, degrees")
    g.add_argument("--model-size", type=float, default=1.0,
                   help="longest edge of the volume in metres")
    add_mesh_option(p, "with the volume")
    g = add_renderer_options(p)
    g.add_argument("--benchmark", type=int, default=0, metavar="N",
                   help="after the frames, render N more of the unchanged view and report the "
                   "median frame time (a steady frame, not a convergence frame)")
    g.add_argument("--atlas", choices=("auto", "array", "gradient", "texture"), default="auto",
                   help="brick atlas layout (auto: hardware texture on CUDA; on LLVM 'gradient', "
                   "gathers with stored central differences, 5 bytes per voxel)")
    g.add_argument("--on-missing-brick", choices=("error", "parent"), default="error",
                   help="a missing or corrupt brick stops the render (error, default) or is "
                   "warned about, counted in the stats and drawn from its parent's data")
    g.add_argument("--stats", help="write per-frame stats to this JSON file (.json)")
    p.set_defaults(run=run)


def run(args) -> None:
    from .. import backend
    from ..imageio import save_image
    from ..renderer.camera import PinholeCamera, oriented, view_rotation
    from ..renderer.octree.cut import View
    from ..renderer.kernel.raycaster import RenderSettings
    from ..renderer.rays import VolumeGeometry
    from ..renderer.renderer import VolumeRenderer
    from ..renderer.octree.working_set import WorkingSetSettings
    from ..store.reader import BrickStore

    if args.frames < 0 or not args.model_size > 0 or not args.cache_mb > 0:
        raise LfsimError("--frames must be >= 0, --model-size and --cache-mb > 0")
    if args.benchmark < 0:
        raise LfsimError(f"--benchmark {args.benchmark} must be >= 0 (frames to time)")
    check_output("-o", args.output, (".png", ".exr"))      # fail before rendering, not after
    check_output("--stats", args.stats, (".json",))
    camera = PinholeCamera(position=args.eye, target=args.target, up=args.up,
                           fov_y_deg=args.camera_fov, width=args.size[0],
                           height=args.size[1])
    import numpy as np

    from ..display_model import index_to_model
    from ..display_model.meshes import compose, mesh_set, parse_mesh_spec

    scene = scene_from_args(args)                           # flags over the scene's keys
    meshes = scene.mesh_overlays() + [parse_mesh_spec(s) for s in args.mesh]   # checked now
    tf = scene.transfer_function(overrides(args, "tf"))
    if scene.cursor is not None:
        print("lfsim: note: the scene's cursor is drawn by lightfield and observe, not by render",
              file=sys.stderr)
    store = BrickStore(args.store)
    source = store.manifest["source"]
    geometry = oriented(VolumeGeometry.centred(store.layout.shape, source["spacing_xyz"],
                                               args.model_size),
                        view_rotation(source.get("orientation"), source.get("space")))
    # the desktop world is the display frame; 'model' meshes follow the volume, as it is oriented
    meshes = mesh_set(meshes, np.asarray(geometry.voxel_to_world, float) @ np.linalg.inv(
        index_to_model(store.layout.shape, source["spacing_xyz"])))
    settings = scene.render_settings(RenderSettings(step=args.step, traversal=args.traversal))
    ws = WorkingSetSettings(cache_bytes=int(args.cache_mb * 2**20),
                            voxels_per_pixel=args.voxels_per_pixel, atlas=args.atlas,
                            on_missing_brick=args.on_missing_brick)
    m = backend.array_module()
    with VolumeRenderer(store, tf, geometry, settings=settings, working_set=ws,
                        culling=not args.no_culling, enhancers=scene.chain(),
                        compositor=scene.compositor_object(settings.early_termination),
                        module=m) as renderer:
        rays, views = camera.rays(m), [View.of_camera(camera)]
        hits = meshes.trace(rays) if meshes else None          # occluding meshes cut the rays
        t_max = hits.t if hits is not None and meshes.occludes else None
        with progress(args, "render", args.frames or None) as bar:
            if args.frames:  # keep the last frame only (each holds its images) and the summaries
                summaries = []
                for _ in range(args.frames):
                    frame = renderer.frame(rays, views, t_max=t_max)
                    summaries.append(frame.summary())
                    bar.update()
            else:
                frames = renderer.converge(rays, views, t_max=t_max,
                                           on_frame=lambda f: bar.update())
                frame, summaries = frames[-1], [f.summary() for f in frames]
                del frames
        with progress(args, "benchmark", args.benchmark) as bar:
            steady = _time_frames(renderer, rays, views, t_max, args.benchmark, bar.update)
        image = frame.output.image(camera.width, camera.height)
        if hits is not None:
            image = compose(image, *(a[0] for a in hits.images(1, (camera.width, camera.height))))
        save_image(args.output, image)
    last = summaries[-1]
    result = {"output": str(args.output), "backend": backend.current(), "frames": len(summaries),
              "working_set_bricks": last["working_set_bricks"],
              "visible_bricks": last["visible_bricks"], "failed_bricks": last["failed_bricks"],
              "last_frame_ms": last["timings_ms"]["total"], "benchmark": steady,
              "scene": args.scene, "scene_overridden": list(scene.overridden)}
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(f"{args.output}: {len(summaries)} frames, {last['working_set_bricks']} bricks in the "
              f"working set ({last['visible_bricks']} visible), last frame "
              f"{last['timings_ms']['total']:.1f} ms on {backend.current()}")
        if steady:
            print(f"steady frame: median {steady['median_ms']:.2f} ms over {steady['frames']} "
                  f"frames (min {steady['min_ms']:.2f}, max {steady['max_ms']:.2f})")
    if last["failed_bricks"]:
        print(f"lfsim: warning: {last['failed_bricks']} bricks could not be read and were drawn "
              f"from their parents' data; run 'lfsim verify {args.store}'", file=sys.stderr)
    if args.stats:
        from pathlib import Path

        from ..store.format import write_json_atomic

        write_json_atomic(Path(args.stats), {"backend": backend.current(), "camera": repr(camera),
                                             "renderer": repr(renderer), "scene": scene.record(tf),
                                             "frames": summaries, "benchmark": steady})


def _time_frames(renderer, rays, views, t_max, n: int, tick=lambda: None) -> dict | None:
    """``n`` frames of the unchanged view after the render, timed by the wall clock (each frame
    ends with a device sync); median, min, max in ms. ``None`` for ``n = 0``."""
    import time

    import numpy as np

    if n == 0:
        return None
    ms = []
    for _ in range(n):
        t0 = time.perf_counter()
        renderer.frame(rays, views, t_max=t_max)
        ms.append((time.perf_counter() - t0) * 1e3)
        tick()
    return {"frames": n, "median_ms": float(np.median(ms)), "min_ms": float(min(ms)),
            "max_ms": float(max(ms)), "frame_ms": ms}
