"""The dynamic strategy's re-planning loop (no MPI): node times simulated as an independent
model ``time_j = speed_j × Σ (work_v + pixels)`` (+ a one-off price when a node's views change),
fed back as NodeStats; the planner must move views off a costly view or a slow node and reach
the contiguous bound of :mod:`lfsim.cluster.assign`, and must not chase noise."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lfsim.cluster import assign
from lfsim.cluster.planner import Planner
from lfsim.cluster.protocol import NodeStats
from lfsim.errors import LfsimError

PIXELS = 10


def _frame(assignment, work, speed, price=0.0, changed=None):
    """NodeStats of one frame of the model (busy = cpu = the model's time, ms)."""
    out = []
    for j, views in enumerate(assignment):
        t = speed[j] * sum(work[v] + PIXELS for v in views)
        if changed is not None and changed[j]:
            t += price
        out.append(NodeStats(rank=j + 1, frame=0, views=list(views), bricks=0, loaded=0,
                             samples=0, leaves=0, render_ms=t, busy_ms=t, renderer_frames=1,
                             cpu_ms=t, view_work=[int(work[v]) for v in views]))
    return out


def _run(planner, work, speed, frames=6, price=0.0):
    """Frames of the loop; returns the true max/avg time of each frame (without the price)."""
    ratios = []
    for _ in range(frames):
        a = planner.next()
        planner.observe(_frame(a, work, speed, price, planner.changed))
        true = [speed[j] * sum(work[v] + PIXELS for v in views) for j, views in enumerate(a)]
        ratios.append(assign.imbalance(true))
    return ratios


def test_one_costly_view_is_isolated_and_the_bound_is_met():
    work = np.full(24, 100.0)
    work[3] = 1500.0                                     # one view sees the whole dense core
    p = Planner("dynamic", 24, 4, pixels=PIXELS, time="busy")
    ratios = _run(p, work, np.ones(4))
    cost = work + PIXELS
    assert ratios[0] == pytest.approx(assign.imbalance(assign.node_loads(assign.block(24, 4),
                                                                         cost)))
    assert ratios[0] > 1.9                               # block: 2100 against a mean of 1100
    assert p.assignment[0] != assign.block(24, 4)[0]     # views moved off the costly node
    assert ratios[-1] <= 1 + 4 * cost.max() / cost.sum() + 1e-9     # the contiguous bound
    optimum = assign.imbalance(assign.node_loads(assign.dynamic(cost, 4), cost))
    assert ratios[-1] == pytest.approx(optimum)          # and the optimal cut, reached at once
    assert p.next() == p.assignment and p.moved == 0     # converged: stays


def test_a_slow_node_gets_fewer_views_until_the_measured_times_balance():
    work, speed = np.full(48, 200.0), np.array([1.0, 1.0, 2.0, 1.0])   # node 2 half as fast
    p = Planner("dynamic", 48, 4, pixels=PIXELS, time="cpu")
    ratios = _run(p, work, speed, frames=20)         # speeds are learnt at speed_smoothing 0.2
    assert ratios[0] == pytest.approx(2 / 1.25)          # block: 2 × 12 views against 1.25
    sizes = [len(v) for v in p.assignment]
    assert sizes[2] < min(sizes[:2] + sizes[3:])
    tau = (work + PIXELS).sum() / (1 / speed).sum()      # all finishing together
    worst = tau + speed.max() * (work + PIXELS).max()    # bound of assign's docstring
    true = assign.node_loads(p.assignment, work + PIXELS, speed)
    assert true.max() <= worst and assign.imbalance(true) <= 1.10


def test_the_price_of_a_move_is_not_read_as_a_slow_node():
    """Receiving views costs once (a kernel for the new ray count, the cut refining): a node
    keeps its speed for that frame, so the views do not go straight back."""
    work = np.full(24, 100.0)
    work[:3] = 800.0
    p = Planner("dynamic", 24, 4, pixels=PIXELS, time="busy")
    _run(p, work, np.ones(4), frames=1)
    first = p.next()                                     # the move
    assert p.moved > 0
    p.observe(_frame(first, work, np.ones(4), price=5000.0, changed=p.changed))
    assert p.next() == first and p.moved == 0


@pytest.mark.parametrize("time", ["busy", "work"])
def test_noise_below_the_gain_moves_nothing(time):
    rng = np.random.default_rng(3)
    p = Planner("dynamic", 72, 4, pixels=PIXELS, time=time, gain=0.05)
    for _ in range(10):
        work = 100.0 * (1 + rng.uniform(-0.02, 0.02, 72))
        a = p.next()
        p.observe(_frame(a, work, np.ones(4) * (1 + rng.uniform(-0.01, 0.01, 4))))
        assert a == assign.block(72, 4)


@pytest.mark.parametrize("strategy", ["block", "interleaved"])
def test_static_strategies_never_move(strategy):
    work = np.arange(24, dtype=float) ** 2
    p = Planner(strategy, 24, 3, pixels=PIXELS)
    _run(p, work, np.array([1.0, 3.0, 1.0]), frames=3)
    assert p.assignment == assign.STRATEGIES[strategy](24, 3) and p.moved == 0


def _brute_force(costs, speeds):
    n, k, best = len(costs), len(speeds), np.inf
    for cuts in itertools.combinations(range(1, n), k - 1):
        edges = (0, *cuts, n)
        best = min(best, max(s * sum(costs[a:b])
                             for s, a, b in zip(speeds, edges[:-1], edges[1:])))
    return best


@pytest.mark.parametrize("seed", range(4))
def test_dynamic_with_speeds_is_the_optimal_contiguous_partition(seed):
    rng = np.random.default_rng(seed)
    costs, speeds = rng.exponential(1.0, 10), rng.uniform(0.5, 2.0, 3)
    a = assign.dynamic(costs, 3, speeds)
    assert assign.node_loads(a, costs, speeds).max() == pytest.approx(_brute_force(costs, speeds))


def test_bad_settings_are_refused():
    with pytest.raises(LfsimError, match="not one of"):
        Planner("dynamic", 8, 2, time="wall")
    with pytest.raises(LfsimError, match="smoothing"):
        Planner("dynamic", 8, 2, smoothing=0.0)
    with pytest.raises(LfsimError, match="speeds"):
        assign.dynamic(np.ones(8), 2, [1.0, -1.0])


@pytest.mark.parametrize("payback,moves", [(24, False), (None, True)])
def test_a_move_must_pay_back_its_measured_price(payback, moves):
    """The first move teaches the price; a later re-plan saving less than a 24th of it per frame
    is then not worth it, unless moves are free."""
    work = np.full(24, 100.0)
    work[:3] = 800.0
    p = Planner("dynamic", 24, 4, pixels=PIXELS, time="busy", payback=payback)
    p.observe(_frame(p.next(), work, np.full(4, 9.0)))   # frame 0 (compiles): not a speed
    p.gain = np.inf                                      # hold the blocks for one more frame
    p.observe(_frame(p.next(), work, np.ones(4)))
    p.gain = 0.05
    first = p.next()
    assert p.moved > 0
    p.observe(_frame(first, work, np.ones(4), price=1e5, changed=p.changed))
    assert p.price == pytest.approx(1e5)
    skew = np.full(24, 100.0)
    skew[20:] = 900.0                                     # the model turned: costs moved
    saving = (assign.node_loads(first, skew + PIXELS).max()
              - assign.node_loads(assign.dynamic(skew + PIXELS, 4), skew + PIXELS).max())
    assert 0 < saving * 24 < 1e5
    for _ in range(3):
        a = p.next()
        p.observe(_frame(a, skew, np.ones(4)))
    assert (p.assignment != first) is moves


@pytest.mark.parametrize("speed,moves", [([1.0, 1.0, 1.0, 1.0], False),
                                         ([1.0, 1.0, 2.0, 1.0], True)])
def test_node_time_noise_raises_the_hysteresis_but_a_slow_node_still_moves(speed, moves):
    """Node times ×(1 + 0.15 N(0, 1)) per frame (this shared CPU's scale): identical nodes keep
    their blocks; a node twice as slow sheds views until max/avg ≤ 1.10 (noise-free truth)."""
    rng = np.random.default_rng(0)
    speed = np.array(speed)
    work = np.full(72, 500.0)
    p = Planner("dynamic", 72, 4, pixels=PIXELS, time="busy")
    for _ in range(40):
        p.observe(_frame(p.next(), work, speed * (1 + 0.15 * rng.standard_normal(4))))
    assert p.hysteresis > 0.1                            # the noise was measured
    assert (p.assignment != assign.block(72, 4)) is moves
    assert assign.imbalance(assign.node_loads(p.assignment, work + PIXELS, speed)) <= 1.10
