"""The affine node model of the dynamic strategy (no MPI): nodes simulated as
``time_j = a_j + s_j × Σ (work_v + pixels)`` (a fixed part per frame that moving views cannot
equalise, and a speed), with optional relative noise and a one-off price on a node whose views
changed, fed back as NodeStats. The fit is checked against NumPy's least squares, the partition
against a brute-force oracle and the bound of :mod:`lfsim.cluster.assign`, and the loop against
the true (noise-free) node times."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.optimize import brentq

from lfsim.cluster import assign
from lfsim.cluster.planner import Planner, fit_affine, prediction_se
from lfsim.cluster.protocol import NodeStats
from lfsim.errors import LfsimError

PIXELS = 10


def _true_times(assignment, work, speed, fixed):
    return np.array([fixed[j] + speed[j] * sum(work[v] + PIXELS for v in views)
                     for j, views in enumerate(assignment)])


def _frame(assignment, work, speed, fixed, rng=None, noise=0.0, price=0.0, changed=None):
    """NodeStats of one frame (busy = cpu = the model's time × (1 + noise N(0, 1)), + ``price``
    times the time on a node whose views changed)."""
    t = _true_times(assignment, work, speed, fixed)
    if noise:
        t = t * (1 + noise * rng.standard_normal(len(t)))
    if changed is not None:
        t = t + price * t * np.asarray(changed)
    return [NodeStats(rank=j + 1, frame=0, views=list(views), bricks=0, loaded=0, samples=0,
                      leaves=0, render_ms=float(t[j]), busy_ms=float(max(t[j], 1e-3)),
                      renderer_frames=1, cpu_ms=float(max(t[j], 1e-3)),
                      view_work=[int(work[v]) for v in views])
            for j, views in enumerate(assignment)]


def _brute_force(costs, speeds, fixed):
    """Smallest max node time over every contiguous partition (the oracle)."""
    n, k = len(costs), len(speeds)
    return min(max(a + s * costs[lo:hi].sum() for a, s, lo, hi in
                   zip(fixed, speeds, (0, *cuts), (*cuts, n)))
               for cuts in itertools.combinations(range(1, n), k - 1))


def _any_assignment(costs, speeds, fixed):
    """Smallest max node time over every assignment, contiguous or not (k^n of them)."""
    n, k = len(costs), len(speeds)
    owner = np.array(list(itertools.product(range(k), repeat=n)))       # (k^n, n)
    used = np.stack([(owner == j).any(1) for j in range(k)], 1).all(1)   # every node a view
    loads = np.stack([fixed[j] + speeds[j] * ((owner == j) @ costs) for j in range(k)], 1)
    return loads[used].max(1).min()


# ---------------------------------------------------------------- the fit


def test_fit_is_weighted_least_squares():
    rng = np.random.default_rng(0)
    cost = rng.uniform(50, 150, 9)
    time = 7.0 + 0.3 * cost + rng.normal(0, 1.0, 9)
    w = 0.7 ** np.arange(9)[::-1]
    s, a = np.polyfit(cost, time, 1, w=np.sqrt(w))          # NumPy weighs residuals, not squares
    assert fit_affine(cost, time, w) == pytest.approx((a, s), rel=1e-6)    # (the 1e-9 ridge)
    assert fit_affine(cost, 7.0 + 0.3 * cost) == pytest.approx((7.0, 0.3), rel=1e-6)
    # batched: one fit per row, a shorter history padded with zero weights at the front
    rows = fit_affine(np.stack([cost, cost]), np.stack([time, time]),
                      np.stack([w, np.where(np.arange(9) < 3, 0.0, w)]))
    assert rows[0] == pytest.approx([a, np.polyfit(cost[3:], time[3:], 1, w=np.sqrt(w[3:]))[1]])


def test_prediction_se_is_one_over_root_n_eff_at_the_mean_cost():
    w = 0.85 ** np.arange(12)[::-1]
    d = np.linspace(-20, 20, 12)
    d[-1] = 0.0
    d[:-1] -= np.average(d[:-1], weights=w[:-1])
    cost = 100 + d                                                  # the last frame's at the mean
    n_eff = w.sum() ** 2 / (w * w).sum()
    assert prediction_se(cost, w) == pytest.approx(1 / np.sqrt(n_eff), rel=1e-6)
    assert prediction_se(cost, w, free_fixed=False) == pytest.approx(
        np.sqrt((w * w * cost ** 2).sum()) * cost[-1] / (w * cost ** 2).sum(), rel=1e-9)
    far = np.linspace(80, 160, 12)[::-1]                            # last frame far below the mean
    assert prediction_se(far, w) > 1 / np.sqrt(n_eff)


def test_fit_without_spread_is_the_proportional_line():
    """A node whose cost never changed: a and s are not separable; the ridge picks a = 0 and
    the line through the mean point, whatever the noise in the times."""
    time = np.array([11.0, 9.0, 10.5, 9.5])
    a, s = fit_affine(np.full(4, 200.0), time, ridge=0.02)
    assert a == 0.0 and s == pytest.approx(time.mean() / 200.0)


def test_fit_keeps_the_fixed_part_in_range():
    cost = np.array([100.0, 200.0, 300.0])
    a, s = fit_affine(cost, 0.5 * cost - 20.0)                  # intercept < 0: a = 0
    assert a == 0.0 and s == pytest.approx(np.linalg.lstsq(cost[:, None], 0.5 * cost - 20.0,
                                                          rcond=None)[0][0])
    a, s = fit_affine(cost, np.full(3, 10.0), fixed_max=0.9)    # all fixed: capped at 0.9 min t
    assert a == pytest.approx(9.0) and s == pytest.approx(600 / 140_000)  # Σ C (t − a) / Σ C²
    assert fit_affine(cost, 1 + 0.5 * cost, fixed_max=0.0)[0] == 0.0      # the proportional model


def test_a_robust_fit_ignores_an_outlier_frame():
    cost = np.linspace(100, 300, 10)
    time = 20.0 + 0.1 * cost
    time[4] *= 10                                               # a compile, another job
    a, s = fit_affine(cost, time, huber=0.02)
    assert (a, s) == pytest.approx((20.0, 0.1), rel=0.02)
    assert fit_affine(cost, time)[1] > 2 * 0.1                   # squares: twice the slope


# ---------------------------------------------------------------- the partition


@pytest.mark.parametrize("seed", range(3))
def test_dynamic_with_offsets_is_the_min_max_partition_and_meets_the_bound(seed):
    rng = np.random.default_rng(seed)
    costs, speeds, fixed = rng.exponential(1.0, 12), rng.uniform(0.5, 2.0, 3), rng.uniform(0, 3, 3)
    a = assign.dynamic(costs, 3, speeds, fixed)
    best = assign.node_loads(a, costs, speeds, fixed).max()
    assert best == pytest.approx(_brute_force(costs, speeds, fixed))
    # the bound of assign's docstring: Σ (τ − a_j) / s_j = T, τ ≥ max a_j; max ≤ τ + s_max c_max
    tau = max(brentq(lambda x: np.sum((x - fixed) / speeds) - costs.sum(), 0, 1e3), fixed.max())
    assert best <= tau + speeds.max() * costs.max()


def test_the_contiguity_price_is_within_the_bound():
    """Against every assignment of 9 views to 3 nodes: the fluid time τ is a lower bound,
    contiguity costs at most ``s_max c_max`` above it."""
    rng = np.random.default_rng(7)
    costs, speeds, fixed = rng.exponential(1.0, 9), rng.uniform(0.5, 2.0, 3), rng.uniform(0, 3, 3)
    best = assign.node_loads(assign.dynamic(costs, 3, speeds, fixed), costs, speeds, fixed).max()
    anything = _any_assignment(costs, speeds, fixed)
    tau = max(brentq(lambda x: np.sum((x - fixed) / speeds) - costs.sum(), 0, 1e3), fixed.max())
    assert tau <= anything + 1e-9 and anything <= best + 1e-12
    assert best <= tau + speeds.max() * costs.max()


def test_offsets_are_checked():
    with pytest.raises(LfsimError, match="offsets"):
        assign.dynamic(np.ones(8), 2, [1.0, 1.0], [0.0, -1.0])
    with pytest.raises(LfsimError, match="model"):
        Planner("dynamic", 8, 2, model="quadratic")


# ---------------------------------------------------------------- the loop


def _still(model, seed, frames=30):
    """12 views on 3 nodes, each with its own fixed part and speed, the pose held, no gain
    threshold and free moves (the model alone decides); returns the planner and the true max
    node time over the oracle's."""
    rng = np.random.default_rng(seed)
    work = rng.uniform(50, 400, 12)
    speed, fixed = np.array([1.0, 2.0, 0.7]), np.array([300.0, 900.0, 100.0])
    p = Planner("dynamic", 12, 3, pixels=PIXELS, time="busy", gain=0.0, payback=None,
                model=model)
    for _ in range(frames):
        p.observe(_frame(p.next(), work, speed, fixed, changed=p.changed, price=0.2))
    worst = _true_times(p.assignment, work, speed, fixed).max()
    return p, worst / _brute_force(work + PIXELS, speed, fixed)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_planner_converges_to_the_oracle_at_a_still_pose(seed):
    """The first move uses the proportional fallback (the costs have not varied yet); the
    frames after it separate a from s and the loop ends on the brute-force optimum, and stays.
    The proportional model stops where its own prediction is balanced: above the optimum."""
    p, ratio = _still("affine", seed)
    assert ratio == pytest.approx(1.0)
    assert p.next() == p.assignment and p.moved == 0
    assert _still("proportional", seed)[1] > 1.1


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("still", [True, False])
def test_noise_alone_moves_nothing(seed, still):
    """Identical nodes with a fixed part, views of equal cost, node times ×(1 + 0.15 N(0, 1))
    (this shared CPU's scale), 40 frames of a still or zooming pose: the blocks stay."""
    rng = np.random.default_rng(seed)
    p = Planner("dynamic", 72, 4, pixels=PIXELS, time="busy")
    for k in range(40):
        zoom = 1.0 if still else (1 + 0.5 * np.sin(2 * np.pi * k / 24)) ** 2
        a = p.next()
        p.observe(_frame(a, np.full(72, 500.0 * zoom), np.ones(4), np.full(4, 2000.0), rng,
                         noise=0.15))
        assert a == assign.block(72, 4)
    assert p.hysteresis > p.gain                                        # the noise was measured


def test_one_slow_frame_moves_nothing():
    """A node taking 20× its time for one frame (on a shared CPU: a compile, another job)
    neither moves views nor leaves the noise estimate, and so the hysteresis, raised."""
    rng = np.random.default_rng(0)
    p = Planner("dynamic", 72, 2, pixels=PIXELS, time="busy")
    for k in range(16):
        stats = _frame(p.next(), np.full(72, 500.0), np.ones(2), np.full(2, 4000.0), rng,
                       noise=0.05)
        if k == 5:
            stats[0].busy_ms *= 20
        p.observe(stats)
        assert p.assignment == assign.block(72, 2)
    assert np.sqrt(p.noise2) < 0.1


def _inspection(model, seed, n_nodes=2, frames=24, noise=0.05):
    """The benchmark's sequence in miniature: the model turns once and zooms, scale
    ``1 + 0.5 sin 2πk/N`` (view cost ∝ scale², with a ±10 % bump turning with the model), node 1
    twice as slow in both parts, a fixed part of 20 % of a node's frame at the mean cost, a
    move costing the receiving node 30 % of its frame once. Returns the true (noise-free)
    max/avg node time of each frame after the first."""
    rng = np.random.default_rng(seed)
    views = np.arange(72)

    def work(k):
        return (500 * (1 + 0.5 * np.sin(2 * np.pi * k / frames)) ** 2
                * (1 + 0.1 * np.cos(2 * np.pi * (views / 72 - k / frames))))

    speed = np.ones(n_nodes)
    speed[1] = 2.0
    mean_cost = np.mean([(work(k) + PIXELS).sum() for k in range(frames)])
    tau = mean_cost / (1 / speed).sum()          # a node's frame, all finishing together
    fixed = 0.25 * tau * speed                   # = 20 % of (fixed + variable) at that cost
    p = Planner("dynamic", 72, n_nodes, pixels=PIXELS, time="busy", model=model)
    ratios = []
    for k in range(-1, frames):                   # frame -1: the warm-up (kernels compiled)
        a = p.next()
        w = work(max(k, 0))
        p.observe(_frame(a, w, speed, fixed, rng, noise=noise, price=0.3, changed=p.changed))
        if k >= 0:
            ratios.append(assign.imbalance(_true_times(a, w, speed, fixed)))
    return np.array(ratios)


def test_a_twice_slower_node_with_a_fixed_part_settles_within_1_10():
    """The issue's target on the simulated inspection sequence, 5 runs (noise seeds): settled
    (second half) time max/avg ≤ 1.10 in each with the affine model; the proportional model,
    which reads the fixed part as speed, stays above it in each, and is worse over the whole
    sequence on average (the affine model's first move waits for a second frame's spread)."""
    affine = np.array([_inspection("affine", seed) for seed in range(5)])
    proportional = np.array([_inspection("proportional", seed) for seed in range(5)])
    assert affine[:, 0] == pytest.approx(4 / 3, rel=0.02)       # block: 2 × 36 against 1.5 × 36
    assert (affine[:, 12:].mean(1) <= 1.10).all()
    assert (proportional[:, 12:].mean(1) > 1.10).all()
    assert affine.mean() < proportional.mean()
