"""The front end's re-planning loop (SPEC §5 "Cluster"): from each frame's per-node reports to
the next frame's assignment. Pure (no MPI): :func:`lfsim.cluster.run.sequence` drives it.

The dynamic strategy models ``node time = speed × Σ view costs``:

* per-view cost (:func:`view_costs`): samples + leaf visits of each view in one trace (the
  node's last renderer frame; + one per pixel), counted by the kernel per lane. A node traces
  all its views in one launch, so no per-view *time* exists; the counts are its time proxy, and
  they belong to the view and the pose, not to the node, so they move with a view to its new
  node.
* per-node speed (:func:`node_speeds`): the node's measured time (``busy``: wall, what the
  frame waits for; ``cpu``: its process's CPU time, the node's load where ranks share cores and
  wall time is the scheduler's; ``work``: none, all nodes alike) over its summed cost. It folds
  in what the counts miss: cut updates and brick loads, a converging node's extra renderer
  frames (a cut refining over several frames reads as a node slow for a frame, which the
  hysteresis below filters, not as views grown costly), a slower or busier host. At a fixed
  assignment the prediction ``speed × cost`` *is* the measured time, so a re-plan that no
  longer moves anything has balanced the measured time itself, not a model of it.

Both are exponential moving averages over frames, weight ``smoothing`` for costs (they move with
the model) and ``speed_smoothing`` for speeds (a property of the node: on this shared CPU one
node frame's time scatters by ≈ 17 % around a fit to its work, its speed does not), so one
noisy frame does not move views. Speeds start from the pooled speed of all nodes (the prior that
nodes are alike) and move to a node's own as its frames accumulate. A node's first frame
(kernels compiled, its cut built from the root) and a frame in which its views changed do not
update its speed: that time holds one-off costs which would read as a slow node and send the
views straight back.

Moving views has a price, measured here: the frame after a move takes longer than predicted (new
rays and a new recording of the frozen kernel for a ray count that node has not rendered before —
no compilation since the tile order's row count became an opaque input, where it once cost
0.2–0.3 s CPU; the node's culled cut refining for what it had not seen). A re-plan is adopted only if
(:meth:`Planner.next`) its predicted max/avg is lower by more than the hysteresis *and* the time
it saves per frame, over ``payback`` frames, exceeds the last measured price of a move (none
measured yet: one frame's time, the order of new rays and a cut refining; the first move made
teaches the real price). Costs lag the rotating model by a frame.

The hysteresis is ``gain`` or, if larger, what the measured noise allows: each frame's relative
residual ``r_j = t_j / (speed_j cost_j) − 1`` of the nodes that kept their views gives the noise
``σ`` (an EMA of ``r²``, weight ``speed_smoothing``); an EMA of weight ``b`` keeps
``σ √(b / (2 − b))`` of it in the speed estimate, so a predicted drop of max/avg below ``z`` times
that (``z = 2``) is not told apart from noise. On this shared CPU ``σ`` ≈ 0.15–0.2, which puts
the hysteresis near 0.15: identical nodes are left alone, a node twice as slow is not.
"""

from __future__ import annotations

import numpy as np

from ..errors import LfsimError
from . import assign

TIME_SOURCES = ("busy", "cpu", "work")
NOISE_Z = 2.0           # how many standard errors of the speed estimate a predicted gain must beat


def view_costs(stats, n_views: int, pixels: int) -> np.ndarray:
    """Per-view cost from one frame's NodeStats, shape ``(n_views,)``: ``view_work`` (samples +
    leaf visits) plus one per pixel (every ray is set up and tested against the box even when
    it misses, so a view facing empty space is not free: the floor keeps a node's speed finite)."""
    c = np.zeros(n_views)
    for s in stats:
        c[list(s.views)] = np.asarray(s.view_work, dtype=np.float64) + pixels
    return c


def node_speeds(stats, costs: np.ndarray, time: str) -> np.ndarray:
    """Each node's measured time per unit of :func:`view_costs`, shape ``(n_nodes,)``: its
    ``busy_ms`` or ``cpu_ms`` over the sum of its views' costs (ms per unit); ``time='work'``
    gives all 1 (nodes assumed alike, time ∝ cost)."""
    if time == "work":
        return np.ones(len(stats))
    t = np.array([getattr(s, f"{time}_ms") for s in stats], dtype=np.float64)
    w = np.array([costs[list(s.views)].sum() for s in stats])
    return np.maximum(t, 1e-3) / np.maximum(w, 1.0)


class Planner:
    """Per frame: :meth:`next` gives the assignment, :meth:`observe` takes the frame's
    NodeStats (in node order). ``block`` and ``interleaved`` never change; ``dynamic`` starts as
    ``block`` and re-plans from the smoothed costs and speeds.

    pixels : pixels per view (the cost floor). time : one of :data:`TIME_SOURCES`.
    smoothing, speed_smoothing : EMA weights of the newest frame for costs and speeds, in
    (0, 1]. gain : the least hysteresis, a predicted drop of max/avg (:attr:`hysteresis`).
    payback : frames within which a move must save its measured price (``None``: moves are
    free)."""

    def __init__(self, strategy: str, n_views: int, n_nodes: int, *, pixels: int = 0,
                 time: str = "busy", smoothing: float = 0.5, speed_smoothing: float = 0.3,
                 gain: float = 0.05, payback: float | None = 24):
        if time not in TIME_SOURCES:
            raise LfsimError(f"time {time!r} is not one of {', '.join(TIME_SOURCES)}")
        for name, w in (("smoothing", smoothing), ("speed_smoothing", speed_smoothing)):
            if not 0 < w <= 1:
                raise LfsimError(f"{name} {w:g} must be in (0, 1]")
        self.strategy, self.n_views, self.n_nodes = strategy, int(n_views), int(n_nodes)
        self.pixels, self.time, self.gain, self.payback = int(pixels), time, gain, payback
        self.smoothing, self.speed_smoothing = smoothing, speed_smoothing
        self.costs = self.speeds = None
        self.seen = 0                               # frames observed
        self.price = 0.0                            # price of a move (time units; see observe)
        self.price_measured = False
        self.noise2 = 0.0                           # EMA of the squared relative residual
        self.assignment = assign.plan(strategy, self.n_views, self.n_nodes)
        self.changed = [False] * self.n_nodes       # which nodes' views changed in `next`
        self.moved = 0                              # views that changed node in `next`

    def _speeds(self) -> np.ndarray:
        return np.ones(self.n_nodes) if self.speeds is None else self.speeds

    @property
    def hysteresis(self) -> float:
        """The smallest predicted drop of max/avg that moves views: ``gain`` or the noise's."""
        b = self.speed_smoothing
        return max(self.gain, NOISE_Z * float(np.sqrt(self.noise2 * b / (2 - b))))

    def next(self) -> assign.Assignment:
        """This frame's assignment (re-planned from what :meth:`observe` saw so far)."""
        before = self.assignment
        if self.strategy == "dynamic" and self.costs is not None:
            speeds = self._speeds()
            proposal = assign.rebalance(before, self.costs, speeds, gain=self.hysteresis)
            saving = (assign.node_loads(before, self.costs, speeds).max()
                      - assign.node_loads(proposal, self.costs, speeds).max())
            if self.payback is None or saving * self.payback >= self.price:
                self.assignment = proposal
        self.changed = [set(b) != set(a) for b, a in zip(before, self.assignment)]
        self.moved = assign.moved(before, self.assignment)
        return self.assignment

    def observe(self, stats) -> None:
        """Fold one frame's NodeStats (node ``j`` rendered ``assignment[j]``) into the EMAs and,
        after a move, measure its price: the frame's time beyond what the model predicted."""
        a = self.smoothing
        c = view_costs(stats, self.n_views, self.pixels)
        v = node_speeds(stats, c, self.time)
        w = np.array([c[list(s.views)].sum() for s in stats])
        t = v * w                                   # the measured node times
        if any(self.changed) and self.speeds is not None:
            self.price = max(float(t.max() - (self.speeds * w).max()), 0.0)
            self.price_measured = True
        elif not self.price_measured:
            self.price = float(t.max())             # the prior: a move costs about a frame
        self.costs = c if self.costs is None else a * c + (1 - a) * self.costs
        if self.seen == 1:
            # frame 0 compiled kernels and built the cut; then start from "all nodes alike" (the
            # pooled speed) and let each node's own measurements pull it away, frame by frame
            self.speeds = np.full(self.n_nodes, float((v * w).sum() / max(w.sum(), 1.0)))
        elif self.seen > 1:
            b = self.speed_smoothing
            kept = ~np.asarray(self.changed)
            if kept.any() and self.time != "work":
                r = t[kept] / np.maximum(self.speeds[kept] * w[kept], 1e-12) - 1.0
                self.noise2 = b * float(np.mean(r * r)) + (1 - b) * self.noise2
            self.speeds = np.where(self.changed, self.speeds, b * v + (1 - b) * self.speeds)
        self.seen += 1
