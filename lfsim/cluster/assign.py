"""Which projectors each render node draws (SPEC §5 "Cluster"): pure functions, no MPI.

An assignment is a list with one entry per render node, each the sorted projector indices that
node owns; every view appears exactly once. Three strategies:

``block``        the seed's static assignment: contiguous runs of neighbouring projectors (72 over
                 18 nodes: 4 each; sizes differ by at most one when the count does not divide).
``interleaved``  view ``v`` on node ``v mod n``: every node sees the whole model from spread-out
                 angles, so its share of the work is even, but its working set is the union over
                 far-apart views (no cache coherence).
``dynamic``      contiguous runs again, but cut where the *measured* per-view costs balance: the
                 min-max contiguous partition of the cost vector (exact, dynamic programming on
                 prefix sums). Contiguous because neighbouring projectors see nearly the same
                 bricks (SPEC §5: the cut uses the finest resolution any of a node's views needs,
                 and one cache serves them all), so keeping them together keeps each node's
                 working set near a single view's; it rebalances only *where* the runs are cut.
                 Greedy LPT would balance time equally well but scatters views like
                 ``interleaved`` and loses that coherence.

Bound (used by the tests). With total cost ``T`` over ``k`` nodes and largest single cost
``c_max``, the optimal contiguous partition has ``max ≤ T/k + c_max``: cutting greedily as soon
as a run reaches ``T/k`` gives at most ``k`` runs each below ``T/k + c_max``. Hence
``max/avg ≤ 1 + k c_max / T``; 72 views of similar cost over 18 nodes (``k c_max / T ≈ 1/4``)
can stay up to 1.25 above the mean, the price of contiguity; the DP finds the best cut.
With node speeds ``s_j`` (time per unit cost, :func:`dynamic`'s ``speeds``) the same greedy
argument, cutting node ``j``'s run once its time reaches ``τ = T / Σ_j (1/s_j)`` (the time at
which all nodes would finish together), gives ``max ≤ τ + s_max c_max``. With a fixed part
``a_j`` per node as well (``offsets``: node time ``a_j + s_j Σ c``, the affine model of
:mod:`.planner`) ``τ`` solves ``Σ_j (τ − a_j) / s_j = T`` (with ``τ ≥ max a_j``: every node
renders at least one view, so it pays its fixed part whatever it is given), and the same
``max ≤ τ + s_max c_max`` holds.

The re-planning loop over frames (costs and speeds measured by the nodes, smoothed, with a
gain threshold against noise) is :class:`.planner.Planner`.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import LfsimError

Assignment = list[list[int]]


def _check(n_views: int, n_nodes: int) -> None:
    if int(n_nodes) < 1:
        raise LfsimError(f"{n_nodes} render nodes: need at least 1 (run with mpiexec -n 2 or more)")
    if int(n_views) < int(n_nodes):
        raise LfsimError(f"{n_nodes} render nodes for {n_views} projectors: every node needs at "
                         f"least one view; run with at most {n_views + 1} ranks")


def block(n_views: int, n_nodes: int) -> Assignment:
    """The seed's contiguous groups: node ``i`` owns views ``[⌊i N/n⌋, ⌊(i+1) N/n⌋)``."""
    _check(n_views, n_nodes)
    edges = [i * n_views // n_nodes for i in range(n_nodes + 1)]
    return [list(range(a, b)) for a, b in zip(edges[:-1], edges[1:])]


def interleaved(n_views: int, n_nodes: int) -> Assignment:
    """View ``v`` on node ``v mod n``."""
    _check(n_views, n_nodes)
    return [list(range(i, n_views, n_nodes)) for i in range(n_nodes)]


def _costs(costs) -> np.ndarray:
    c = np.asarray(costs, dtype=np.float64)
    if c.ndim != 1 or not np.isfinite(c).all() or (c < 0).any():
        raise LfsimError("per-view costs must be a 1-D array of finite values >= 0")
    return c


def _speeds(speeds, k: int) -> np.ndarray:
    if speeds is None:
        return np.ones(k)
    s = np.asarray(speeds, dtype=np.float64)
    if s.shape != (k,) or not np.isfinite(s).all() or (s <= 0).any():
        raise LfsimError(f"node speeds must be {k} finite values > 0 (time per unit of cost)")
    return s


def _offsets(offsets, k: int) -> np.ndarray:
    if offsets is None:
        return np.zeros(k)
    a = np.asarray(offsets, dtype=np.float64)
    if a.shape != (k,) or not np.isfinite(a).all() or (a < 0).any():
        raise LfsimError(f"node offsets must be {k} finite values >= 0 (fixed time per frame)")
    return a


def dynamic(costs, n_nodes: int, speeds=None, offsets=None) -> Assignment:
    """The contiguous partition of ``costs`` (one per view, any unit, ≥ 0) into ``n_nodes``
    non-empty runs, run ``j`` on node ``j``, whose largest node time is smallest (exact:
    ``O(k N²)`` dynamic programming over prefix sums; N = 72, k = 18 is 10⁵ steps).

    speeds : time per unit of cost of each node, shape ``(n_nodes,)`` (default all 1: node time
    is the sum of its views' costs). offsets : each node's fixed time per frame, shape
    ``(n_nodes,)``, ≥ 0 (default 0). Node ``j``'s time is ``offsets[j] + speeds[j] × Σ costs``
    of its run, so a node that measured slow (busier cores, a colder cache) is given a shorter
    run, and a node with a larger fixed part (one it pays whatever views it has) a shorter one
    still. The recursion is the same for any per-node time that grows with the run's cost."""
    c = _costs(costs)
    n, k = len(c), int(n_nodes)
    _check(n, k)
    speed, fixed = _speeds(speeds, k), _offsets(offsets, k)
    prefix = np.concatenate([[0.0], np.cumsum(c)])
    # best[j][i]: smallest max node time of views [0, i) on nodes 0..j-1; cut[j][i]: where the
    # last run starts
    best = np.full((k + 1, n + 1), np.inf)
    cut = np.zeros((k + 1, n + 1), dtype=np.int64)
    best[0, 0] = 0.0
    # run[i, s]: cost of views [s, i), the last run (inf where empty); best[j - 1, s] is inf
    # wherever j - 1 nodes cannot own views [0, s), so argmin over all s is the recursion's
    run = np.where(np.tri(n + 1, k=-1, dtype=bool), prefix[:, None] - prefix[None, :], np.inf)
    for j in range(1, k + 1):
        cand = np.maximum(best[j - 1][None, :], fixed[j - 1] + speed[j - 1] * run)
        rows = slice(j, n - (k - j) + 1)                        # views left for nodes j..k-1
        cut[j, rows] = np.argmin(cand[rows], axis=1)
        best[j, rows] = np.take_along_axis(cand[rows], cut[j, rows, None], axis=1)[:, 0]
    runs, i = [], n
    for j in range(k, 0, -1):
        s = int(cut[j, i])
        runs.append(list(range(s, i)))
        i = s
    return runs[::-1]


def node_loads(assignment: Assignment, costs, speeds=None, offsets=None) -> np.ndarray:
    """Each node's time: ``offsets[j] + speeds[j] ×`` the sum of ``costs`` over its views
    (speeds default to 1, offsets to 0), shape ``(n_nodes,)``."""
    c, k = np.asarray(costs, dtype=np.float64), len(assignment)
    return _offsets(offsets, k) + _speeds(speeds, k) * np.array([c[views].sum()
                                                                for views in assignment])


def imbalance(loads) -> float:
    """``max / mean`` of per-node loads (1 is perfect; the seed reports 2,087 / 1,549 ≈ 1.35)."""
    x = np.asarray(loads, dtype=np.float64)
    mean = x.mean() if x.size else 0.0
    return float(x.max() / mean) if mean > 0 else 1.0


def check_assignment(assignment: Assignment, n_views: int) -> None:
    """Raise :class:`LfsimError` unless every view ``0..n_views-1`` is owned exactly once."""
    flat = sorted(v for views in assignment for v in views)
    if flat != list(range(n_views)) or any(not views for views in assignment):
        raise LfsimError(f"assignment {assignment} does not give each of the {n_views} views to "
                         "exactly one node (and every node at least one)")


def rebalance(current: Assignment, costs, speeds=None, *, gain: float = 0.05,
              offsets=None) -> Assignment:
    """The dynamic strategy's step: the min-max contiguous partition of the measured ``costs``
    on nodes of the measured ``speeds`` and fixed parts ``offsets`` (:func:`dynamic`; node time
    ``offsets[j] + speeds[j] × Σ costs``), adopted only if its predicted ``max/avg`` node time
    is below ``current``'s by more than ``gain`` (hysteresis). Moving views costs the nodes new
    rays, a cut refined for other views and a new recording of the frozen kernel for a ray count
    not seen before (:mod:`.planner`), so measurement noise must not move them every frame."""
    proposal = dynamic(costs, len(current), speeds, offsets)
    now = imbalance(node_loads(current, costs, speeds, offsets))
    new = imbalance(node_loads(proposal, costs, speeds, offsets))
    return proposal if new < now - gain else current


def moved(before: Assignment, after: Assignment) -> int:
    """How many views changed node between two assignments of the same views."""
    owner = {v: j for j, views in enumerate(before) for v in views}
    return sum(owner.get(v) != j for j, views in enumerate(after) for v in views)


STRATEGIES: dict[str, Callable] = {"block": block, "interleaved": interleaved, "dynamic": dynamic}


def plan(strategy: str, n_views: int, n_nodes: int, costs=None, current=None,
         speeds=None) -> Assignment:
    """The assignment for this frame: ``dynamic`` starts as ``block`` and then
    re-plans ``current`` (:func:`rebalance`) from the measured per-view ``costs`` and per-node
    ``speeds``."""
    if strategy not in STRATEGIES:
        raise LfsimError(f"strategy {strategy!r} is not one of {', '.join(STRATEGIES)}")
    if strategy == "dynamic":
        if costs is None:
            return block(n_views, n_nodes)
        return rebalance(current or block(n_views, n_nodes), costs, speeds)
    return STRATEGIES[strategy](n_views, n_nodes)
