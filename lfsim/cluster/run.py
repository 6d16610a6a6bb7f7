"""The front end's jobs: a still light field (the command) and a sequence of poses (the
load-balance benchmark), each as a list of stages over :class:`~.front.Front`.

    Job (store, display, TF, renderer settings) ──► Front.start: every node opens the store,
        digests compared (refused before the first frame)
    per frame: Planner.next: assignment (block | interleaved | dynamic, re-planned from the
        measured per-view costs and node speeds) ──► Front.render ──► images by view +
        NodeStats per rank ──► Planner.observe
    still: one frame ──► the multi-part EXR (atomic) + stats JSON
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import assign
from .front import Front, assemble
from .planner import Planner
from .protocol import Setup


@dataclass
class Job:
    """What every frame shares. renderer : LightFieldRenderer keyword arguments (resolution,
    settings, working_set, culling). placement : the still pose (or a sequence's first)."""

    store: object
    display: object
    tf: object
    renderer: dict
    placement: object
    n_nodes: int
    tf_spec: str = ""
    timeout: float = 600.0
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_args(cls, args, n_nodes: int) -> "Job":
        """From ``lfsim cluster lightfield``'s arguments, checked before any work: the display
        and transfer function with their ``-D`` overrides, the projector size (the CPU default of
        :func:`lfsim.commands.lightfield.projector_size`)."""
        from .. import backend
        from ..commands._args import display_from_args, tf_from_args
        from ..commands.cluster import check
        from ..commands.lightfield import _with_flags, projector_size, resolve_placement
        from ..renderer.kernel.raycaster import RenderSettings
        from ..renderer.octree.working_set import WorkingSetSettings
        from ..store.reader import BrickStore

        check(args)
        display = _with_flags(display_from_args(args), h=args.h)
        tf_spec = args.tf or "moderately_opaque"
        tf = tf_from_args(args, tf_spec)
        resolution = projector_size(args.projector_size, display, backend.current())
        store = BrickStore(args.store)
        placement = resolve_placement(store, display, args.position, args.rotation,
                                      args.model_size)
        ws = WorkingSetSettings(cache_bytes=int(args.cache_mb * 2**20),
                                voxels_per_pixel=args.voxels_per_pixel)
        renderer = dict(resolution=resolution, settings=RenderSettings(), working_set=ws,
                        culling=not args.no_culling)
        return cls(store, display, tf, renderer, placement, n_nodes, tf_spec, args.rank_timeout)

    def start(self, comm) -> Front:
        front = Front(comm, timeout=self.timeout)
        front.start(Setup(str(self.store.path), self.display, self.tf, self.renderer),
                    str(self.store.manifest["content_digest"]))
        return front


def load_tf(spec: str):
    """A transfer function preset or TOML file."""
    from ..renderer.tf.transfer_function import TransferFunction

    if spec.endswith(".toml") or Path(spec).is_file():
        return TransferFunction.from_toml(spec)
    return TransferFunction.preset(spec)


def still(comm, job: Job, args) -> dict:
    """One light field (converged, or ``--frames`` renderer frames), written as the EXR; returns
    the summary record (``--json`` prints it, ``--stats`` adds the assignment and per-rank stats)."""
    from .. import backend
    from ..display_model.exr import write_lightfield
    from ..display_model.provenance import RenderRecord
    from ..store.format import write_json_atomic

    front = job.start(comm)
    n = job.display.projector_count
    assignment = assign.plan(args.strategy, n, job.n_nodes)
    images, stats, wall = front.render(0, assignment, job.placement, args.frames)
    front.stop()
    lf, views = assemble(images, n)
    frames = max(s.renderer_frames for s in stats)
    record = RenderRecord.of(job.store, job.placement, job.tf, job.renderer["settings"],
                             job.renderer["working_set"], culling=job.renderer["culling"],
                             frames=frames)
    write_lightfield(args.output, lf, job.display, views, render=record,
                     extra={"backend": backend.current(), "tf_spec": job.tf_spec,
                            "cluster": {"ranks": comm.Get_size(), "strategy": args.strategy}},
                     dtype="float16" if args.half else "float32")
    bricks = [s.bricks for s in stats]
    summary = {"output": str(args.output), "backend": backend.current(),
               "ranks": comm.Get_size(), "strategy": args.strategy, "views": [int(v) for v in views],
               "resolution": list(lf.shape[2:0:-1]), "frames": frames,
               "frame_ms": round(wall, 3), "bricks_max_over_avg": assign.imbalance(bricks),
               "busy_max_over_avg": assign.imbalance([s.busy_ms for s in stats])}
    if args.json:
        print(json.dumps(summary, indent=1))
    else:
        print(f"{args.output}: {n} views from {job.n_nodes} render ranks ({args.strategy}), "
              f"bricks per rank max/avg {assign.imbalance(bricks):.2f}, frame {wall:.0f} ms")
    if args.stats:
        write_json_atomic(Path(args.stats), {**summary, "assignment": assignment,
                                             "nodes": [s.to_dict() for s in stats]})
    return summary


def sequence(comm, job: Job, placements, strategy: str, *, max_frames: int = 1,
             warmup: int = 0, time: str = "busy", smoothing: float = 0.5,
             gain: float = 0.05, payback: float | None = 24) -> list[dict]:
    """Render the poses ``placements`` in order with ``strategy``, re-planned each frame from
    the last frames' per-node reports (:class:`.planner.Planner`: ``time``, ``smoothing``,
    ``gain``, ``payback``). Returns one record per frame (``frame``, ``wall_ms``, ``assignment``, ``moved``:
    views that changed node since the last frame, ``nodes``: NodeStats dicts); the first
    ``warmup`` frames are rendered (and observed) but not returned. The nodes are stopped at the
    end."""
    n = job.display.projector_count
    planner = Planner(strategy, n, job.n_nodes, pixels=int(np.prod(job.renderer["resolution"])),
                      time=time, smoothing=smoothing, gain=gain, payback=payback)
    front = job.start(comm)
    out = []
    for k, placement in enumerate(placements):
        assignment = planner.next()
        _, stats, wall = front.render(k, assignment, placement, max_frames)
        planner.observe(stats)
        if k >= warmup:
            out.append({"frame": k - warmup, "wall_ms": round(wall, 3), "assignment": assignment,
                        "moved": planner.moved, "nodes": [s.to_dict() for s in stats]})
    front.stop()
    return out
