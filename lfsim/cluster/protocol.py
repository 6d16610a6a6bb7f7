"""Messages between the front end (rank 0) and the render nodes (ranks 1..n): small records,
sent pickled over point-to-point MPI (never collectives: a dead rank must not hang anyone).

front → node (tag ``TO_NODE``): :class:`Setup` once, then a :class:`FrameState` per frame, the
last one with ``stop=True``.
node → front (tag ``TO_FRONT``): :class:`Hello` after opening the store, then per frame a
:class:`Result` or, if the node raised, a :class:`Failure` (its one-line error).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TO_NODE, TO_FRONT = 11, 12


@dataclass(frozen=True)
class Setup:
    """What every node builds its :class:`~lfsim.display_model.lightfield.LightFieldRenderer`
    from. renderer : keyword arguments of the renderer other than store, display, tf, views,
    placement (resolution, settings, working_set, culling)."""

    store: str
    display: object
    tf: object
    renderer: dict


@dataclass(frozen=True)
class Hello:
    """A node's answer to :class:`Setup`: where it runs and the store's content digest it opened,
    or the one-line reason it could not."""

    rank: int
    host: str
    pid: int
    store: str
    digest: str | None
    error: str | None = None


@dataclass(frozen=True)
class FrameState:
    """One frame for one node. views : the projectors it renders (sorted). placement : the
    model's pose. max_frames : 0 converges the working set (a still light field), ``m ≥ 1``
    renders ``m`` renderer frames (interactive: the cut refines once per frame)."""

    frame: int
    views: tuple = ()
    placement: object = None
    max_frames: int = 0
    stop: bool = False


@dataclass
class NodeStats:
    """One node's frame, as gathered into the stats JSON and the load-balance Dataset.

    bricks : working-set bricks of its cut; loaded : bricks loaded this frame; samples, leaves :
    summed over its views (the last renderer frame's); render_ms : the kernel's time; busy_ms :
    from receiving the frame state to sending the result (wall); cpu_ms : CPU time of the node's
    process (all its threads) over the same span (``time.process_time``): what the node computed,
    whoever else shared its cores, so the node's load where ranks oversubscribe the cores and wall
    time is the scheduler's; idle_ms : the front's frame time minus busy_ms (waiting at the frame
    barrier; filled by the front). view_work : samples + leaf visits of each view in one trace
    (the last renderer frame); work : samples + leaf visits over all views and all renderer
    frames of this frame (:func:`.node.total_work`); view_cost_ms : busy_ms split over the
    views by their share of view_work. The dynamic strategy's inputs are
    view_work (per view, independent of the node) and busy_ms or cpu_ms (per node: its speed,
    :func:`lfsim.cluster.run.sequence`)."""

    rank: int
    frame: int
    views: list
    bricks: int
    loaded: int
    samples: int
    leaves: int
    render_ms: float
    busy_ms: float
    renderer_frames: int
    cpu_ms: float = 0.0
    work: float = 0.0
    view_cost_ms: list = field(default_factory=list)
    view_work: list = field(default_factory=list)
    idle_ms: float = 0.0

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass
class Result:
    """A node's frame: images (n_views, H, W, 4) float32 in the order of ``stats.views``."""

    stats: NodeStats
    images: np.ndarray


@dataclass(frozen=True)
class Failure:
    """A node raised: its rank, the frame (-1 before the first), and the one-line error."""

    rank: int
    frame: int
    message: str


def one_line(exc: BaseException) -> str:
    """``ExcType: message`` on one line (what the front end prints for a rank that raised)."""
    text = " ".join(str(exc).split()) or "(no message)"
    return text if type(exc).__name__ == "LfsimError" else f"{type(exc).__name__}: {text}"
