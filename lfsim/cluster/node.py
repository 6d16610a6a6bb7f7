"""A render node (ranks 1..n): the single-process light-field renderer restricted to its views.

Each node has its own loader, cache, cut, spatial index and kernel over the full store
(:class:`~lfsim.display_model.lightfield.LightFieldRenderer`), exactly as one process of the seed's
cluster. It answers :class:`~.protocol.Setup` with a :class:`~.protocol.Hello` (its store
digest, or why it could not open the store), then renders each :class:`~.protocol.FrameState`.
Views that migrate to it (dynamic strategy) reuse its working set (``set_views``). Anything it
raises goes to the front end as one line (:class:`~.protocol.Failure`), then the node waits to be
stopped (or aborted).

``LFSIM_CLUSTER_STORE`` overrides the store path on a node: a node-local copy on a real cluster
(the digest check makes sure it is the same store).
"""

from __future__ import annotations

import os
import signal
import socket
import time

import numpy as np

from .protocol import TO_FRONT, TO_NODE, Failure, FrameState, Hello, NodeStats, Result, one_line


def _open(setup, rank: int):
    from ..store.reader import BrickStore

    path = os.environ.get("LFSIM_CLUSTER_STORE", setup.store)
    try:
        store = BrickStore(path)
        return store, Hello(rank, socket.gethostname(), os.getpid(), path,
                            str(store.manifest["content_digest"]))
    except Exception as e:                                  # reported, refused by the front
        return None, Hello(rank, socket.gethostname(), os.getpid(), path, None, one_line(e))


def total_work(lf) -> float:
    """Samples + leaf visits over every view and every renderer frame of this displayed frame
    (a converging node renders several, each tracing all its views): the node's work."""
    return float(sum(sum(f.totals()) for f in lf.frames))


def _stats(rank: int, state: FrameState, lf, busy_ms: float, cpu_ms: float) -> NodeStats:
    frames = lf.frames
    last = frames[-1].stats
    # one trace of each view (the last renderer frame's): the dynamic strategy's per-view cost,
    # a property of the view and the pose; how many renderer frames the node needed (its cut
    # refining) belongs to the node, and shows in its time (lfsim.cluster.planner)
    work = np.array([v["samples"] + v["leaves"] for v in lf.per_view], dtype=np.float64)
    share = work / work.sum() if work.sum() > 0 else np.full(len(work), 1.0 / len(work))
    return NodeStats(rank=rank, frame=state.frame, views=list(lf.views),
                     bricks=int(last.working_set_bricks),
                     loaded=int(sum(f.stats.loaded for f in frames)),
                     samples=int(sum(v["samples"] for v in lf.per_view)),
                     leaves=int(sum(v["leaves"] for v in lf.per_view)),
                     render_ms=round(float(sum(f.timings_ms.get("render", 0.0) for f in frames)), 3),
                     busy_ms=round(busy_ms, 3), cpu_ms=round(cpu_ms, 3),
                     renderer_frames=len(frames),
                     view_cost_ms=[round(float(busy_ms * s), 4) for s in share],
                     view_work=[int(w) for w in work], work=total_work(lf))


def _inject_fault(rank: int, frame: int) -> None:
    """Test hook: ``LFSIM_CLUSTER_FAULT=kill:RANK:FRAME`` SIGKILLs this node in the middle of that
    frame, ``raise:RANK:FRAME`` makes it raise (what the fault tests of :mod:`lfsim.cluster` use)."""
    spec = os.environ.get("LFSIM_CLUSTER_FAULT", "")
    kind, _, where = spec.partition(":")
    if where != f"{rank}:{frame}":
        return
    if kind == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    if kind == "raise":
        raise RuntimeError(f"injected fault (LFSIM_CLUSTER_FAULT={spec})")


def _slowdown(rank: int) -> float:
    """Benchmark hook: ``LFSIM_CLUSTER_SLOW=RANK:FACTOR[,RANK:FACTOR…]`` makes those nodes
    ``FACTOR`` times slower in wall time (each frame sleeps ``FACTOR − 1`` times its work): a
    heterogeneous cluster (an older GPU, a busier host) on one machine. CPU time is unchanged,
    so only busy-time balancing sees it."""
    for item in filter(None, os.environ.get("LFSIM_CLUSTER_SLOW", "").split(",")):
        r, _, factor = item.partition(":")
        if r.strip() == str(rank):
            return max(float(factor), 1.0)
    return 1.0


def _render(renderer, state: FrameState):
    if list(state.views) != renderer.views:
        renderer.set_views(state.views)
    if state.placement != renderer.placement:
        # the placement is an input of the frozen kernel: a moving model replays it
        renderer.set_placement(state.placement)
    if state.max_frames == 0:
        return renderer.converge()
    outs = [renderer.frame() for _ in range(state.max_frames)]
    outs[-1].frames = [f for o in outs for f in o.frames]
    return outs[-1]


def serve(comm) -> int:
    """The node's loop; returns its exit status (0 when stopped normally)."""
    from ..display_model.lightfield import LightFieldRenderer

    rank = comm.Get_rank()
    setup = comm.recv(source=0, tag=TO_NODE)
    store, hello = _open(setup, rank)
    comm.send(hello, dest=0, tag=TO_FRONT)
    renderer, frame, status = None, -1, 0
    slow = _slowdown(rank)
    while True:
        state = comm.recv(source=0, tag=TO_NODE)
        if state.stop:
            break
        if status:                                          # failed already: wait to be stopped
            continue
        t0, c0, frame = time.perf_counter(), time.process_time(), state.frame
        try:
            if renderer is None:
                renderer = LightFieldRenderer(store, setup.display, setup.tf, views=state.views,
                                              placement=state.placement, **setup.renderer)
            _inject_fault(rank, frame)
            lf = _render(renderer, state)
            if slow > 1:
                time.sleep((slow - 1) * (time.perf_counter() - t0))
            busy = (time.perf_counter() - t0) * 1e3
            cpu = (time.process_time() - c0) * 1e3        # all threads of this process
            comm.send(Result(_stats(rank, state, lf, busy, cpu), lf.images), dest=0,
                      tag=TO_FRONT)
        except Exception as e:
            comm.send(Failure(rank, frame, one_line(e)), dest=0, tag=TO_FRONT)
            status = 1
    if renderer is not None:
        renderer.close()
    return status
