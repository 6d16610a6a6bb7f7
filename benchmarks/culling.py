"""What visibility culling keeps, brick by brick (prints JSON).

On one store and view the renderer converges twice, culling off and on (same camera, TF and
settings), and the bricks of each converged working set (``FrameStats.working_set_bricks``: every
node of the cut that needs its brick) are split by what the kernel does with them, from the
last frame's per-leaf visibility (a non-empty leaf is visible when it contributed alpha > 0 to
some pixel, a hollow one when a ray reached it, :mod:`lfsim.renderer.octree.visibility`):

- ``visible_leaves``: leaves some ray took a non-zero contribution from;
- ``hidden_leaves``: leaves no ray took anything from (behind an opaque surface, or terminated
  before); ``hidden_leaves_beside_seen`` of them have a sibling with something seen in or below
  it (an octree node splits into all 8 children: these go only with that sibling);
- ``blend_parents``: inner nodes with a visible leaf child (the multilevel blend samples a leaf's
  parent too, so these are read by the kernel);
- ``hidden_inner``: inner nodes with nothing seen below them (a refinement no ray reaches: what
  culling could coarsen);
- ``ancestors``: the other inner nodes, seen below but with no visible leaf child, which the
  kernel never samples (the index needs the nodes, the cache keeps their bricks pinned).

Besides: ``hollow_nodes`` (nodes of the cut whose own data is TF-transparent although their subtree
is not, and which need no brick) and ``unblended_inner`` (inner nodes that are hollow or lossy, so
not blended into their children's samples; :mod:`lfsim.renderer.octree.cut`).

It also reports the converged images' PSNR (culling on against off): culling must not change
what is seen.

Usage::

    python benchmarks/culling.py [--volume data/embryo/embryo.slc]
        [--tf ct_bone] [--brick 16] [--size 1024x576] [--out benchmarks/results/culling_cpu.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from vtk_compare import volume_path  # noqa: E402  (this folder; VTK itself is imported lazily)


def breakdown(renderer, frame) -> dict:
    """Kept bricks of the renderer's converged cut, by kind (see the module docstring), from the
    visibility of ``frame``, rendered with that cut."""
    import drjit as dr

    from lfsim.renderer import CONTRIBUTED, PullUp

    cut = renderer.ws.cut
    needs, child = cut.needs, cut.child
    dr.eval(frame.output.visibility)
    codes = np.asarray(frame.output.visibility)          # per node, as the kernel wrote it
    raw = codes == CONTRIBUTED
    seen = PullUp(renderer.ws.arrays)(codes, reached=cut.hollow)   # something below was seen
    leaf = child == 0
    inner = np.flatnonzero(~leaf)
    kids = child[inner].astype(np.int64)[:, None] + np.arange(8)
    has_visible_leaf = (leaf[kids] & raw[kids]).any(axis=1)
    blend = np.zeros(len(needs), bool)
    blend[inner[has_visible_leaf]] = True
    hidden_inner = ~leaf & ~seen
    ancestor = ~leaf & ~blend & ~hidden_inner
    beside = np.zeros(len(needs), bool)                  # hidden leaves with a seen sibling
    beside[kids[seen[inner]].ravel()] = True
    beside &= leaf & ~raw
    count = lambda sel: int((needs & sel).sum())  # noqa: E731
    return {"working_set_bricks": int(needs.sum()), "nodes": len(needs),
            "visible_leaves": count(leaf & raw), "hidden_leaves": count(leaf & ~raw),
            "hidden_leaves_beside_seen": count(beside), "blend_parents": count(blend),
            "hidden_inner": count(hidden_inner), "ancestors": count(ancestor),
            "hollow_nodes": int(cut.hollow.sum()), "unblended_inner": int(cut.unblended().sum())}


def converged(store, tf, camera, m, culling: bool, invisible_frames: int,
              cache_mb: float) -> tuple[dict, np.ndarray]:
    from lfsim.renderer import View, VolumeRenderer, WorkingSetSettings

    ws = WorkingSetSettings(invisible_frames=invisible_frames, cache_bytes=int(cache_mb * 2**20))
    with VolumeRenderer(store, tf, working_set=ws, culling=culling, module=m) as r:
        rays, views = camera.rays(m), [View.of_camera(camera)]
        t0 = time.perf_counter()
        frames = r.converge(rays, views, max_frames=200)
        # converge stops at the first frame that changes nothing; hidden subtrees are coarsened
        # only after invisible_frames frames unseen: render those, then converge again
        frames += [r.frame(rays, views) for _ in range(invisible_frames + 1)]
        frames += r.converge(rays, views, max_frames=200)
        seconds = time.perf_counter() - t0
        last = r.frame(rays, views)                       # one more: its visibility is current
        out = {"culling": culling, "settled": not last.stats.changed, "cache_mb": cache_mb,
               "cache_bricks": r.ws.cache.capacity, "frames_to_converge": len(frames),
               "converge_s": round(seconds, 2), **breakdown(r, last)}
        return out, last.output.image(camera.width, camera.height)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default=str(REPO / "data" / "embryo" / "embryo.slc"),
                    help="a volume file, or a shared volume's name (e.g. vispy_mri_head)")
    ap.add_argument("--empty-below", type=float, default=12.0)
    ap.add_argument("--tf", default="ct_bone")
    ap.add_argument("--extinction-scale", type=float, default=1.0,
                    help="multiply the TF's extinction (e.g. 10: an almost opaque surface)")
    ap.add_argument("--brick", type=int, default=16, help="store brick size (voxels)")
    ap.add_argument("--size", default="1024x576")
    ap.add_argument("--eye", default="0.3,0.25,1.6")
    ap.add_argument("--invisible-frames", type=int, default=3)
    ap.add_argument("--cache-mb", default="600,8", help="cache sizes (MiB) to run culling on "
                    "with: hidden subtrees are coarsened only under cache pressure (cut.PRESSURE)")
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()

    from lfsim import backend
    from lfsim.observer import psnr
    from lfsim.renderer import PinholeCamera, TransferFunction
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import open_volume

    m = backend.array_module()
    store = Path(tempfile.mkdtemp()) / "volume.lfs"
    preprocess(open_volume(volume_path(args.volume)), store, BuildParams(brick=args.brick, empty_below=args.empty_below))
    tf = TransferFunction.load(args.tf)
    if args.extinction_scale != 1.0:
        d = tf.to_dict()
        d["extinction"] = [[u, v * args.extinction_scale] for u, v in tf.extinction]
        tf = TransferFunction.from_dict(d)
    w, h = (int(v) for v in args.size.split("x"))
    eye = tuple(float(v) for v in args.eye.split(","))
    camera = PinholeCamera(position=eye, target=(0, 0, 0), fov_y_deg=30, width=w, height=h)
    off, img_off = converged(store, tf, camera, m, False, args.invisible_frames, 600.0)
    runs = [off]
    for mb in (float(v) for v in args.cache_mb.split(",")):
        on, img_on = converged(store, tf, camera, m, True, args.invisible_frames, mb)
        on["removed_fraction"] = round(1 - on["working_set_bricks"] /
                                       max(off["working_set_bricks"], 1), 3)
        on["psnr_vs_culling_off_db"] = round(float(psnr(img_on[..., :3], img_off[..., :3],
                                                        data_range=1.0)), 2)
        runs.append(on)
    doc = {"benchmark": "culling", "backend": backend.current(), "volume": args.volume,
           "tf": args.tf, "extinction_scale": args.extinction_scale, "brick": args.brick, "size": [w, h], "eye": list(eye),
           "invisible_frames": args.invisible_frames, "machine": os.uname().nodename,
           "runs": runs}
    text = json.dumps(doc, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
