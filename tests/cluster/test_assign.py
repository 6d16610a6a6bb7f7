"""Projector assignments: coverage, the seed's blocks, and the dynamic strategy's balance against
a brute-force optimum and the bound derived in :mod:`lfsim.cluster.assign`."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lfsim.cluster import assign
from lfsim.errors import LfsimError


@pytest.mark.parametrize("n_views,n_nodes", [(72, 18), (8, 3), (8, 8), (5, 1), (71, 4)])
@pytest.mark.parametrize("strategy", ["block", "interleaved", "dynamic"])
def test_every_view_exactly_once(strategy, n_views, n_nodes):
    costs = np.random.default_rng(n_views).uniform(0.1, 2.0, n_views)
    a = assign.plan(strategy, n_views, n_nodes, costs if strategy == "dynamic" else None)
    assert len(a) == n_nodes
    assign.check_assignment(a, n_views)


def test_block_is_the_seeds_groups_of_four_neighbours():
    a = assign.block(72, 18)
    assert a == [[4 * i, 4 * i + 1, 4 * i + 2, 4 * i + 3] for i in range(18)]


def test_interleaved_strides_the_views():
    assert assign.interleaved(8, 3) == [[0, 3, 6], [1, 4, 7], [2, 5]]


def _brute_force(costs, k):
    """Smallest max-run over every placement of k - 1 cuts (the oracle)."""
    n, best = len(costs), np.inf
    for cuts in itertools.combinations(range(1, n), k - 1):
        edges = (0, *cuts, n)
        best = min(best, max(sum(costs[a:b]) for a, b in zip(edges[:-1], edges[1:])))
    return best


@pytest.mark.parametrize("seed", range(6))
def test_dynamic_is_the_optimal_contiguous_partition(seed):
    rng = np.random.default_rng(seed)
    costs = rng.exponential(1.0, 11)
    a = assign.dynamic(costs, 4)
    assert all(v == list(range(v[0], v[-1] + 1)) for v in a)          # contiguous runs
    assert assign.node_loads(a, costs).max() == pytest.approx(_brute_force(costs, 4))


def test_dynamic_meets_the_bound_and_beats_blocks_on_a_skewed_cost():
    # 72 views whose cost peaks where the model faces the projectors (a cos² bump + noise)
    x = np.linspace(-1, 1, 72)
    costs = 0.2 + np.cos(x * np.pi / 2) ** 2 * 3 + np.random.default_rng(1).uniform(0, 0.2, 72)
    k = 18
    dyn = assign.imbalance(assign.node_loads(assign.dynamic(costs, k), costs))
    blk = assign.imbalance(assign.node_loads(assign.block(72, k), costs))
    assert dyn <= 1 + k * costs.max() / costs.sum() + 1e-12             # the derived bound
    assert dyn < blk


def test_uniform_costs_balance_exactly():
    assert assign.imbalance(assign.node_loads(assign.dynamic(np.ones(72), 18), np.ones(72))) == 1


def test_bad_input_is_refused():
    with pytest.raises(LfsimError, match="at most 9 ranks"):
        assign.block(8, 9)
    with pytest.raises(LfsimError, match="finite"):
        assign.dynamic([1.0, np.nan, 1.0], 2)
    with pytest.raises(LfsimError, match="not one of"):
        assign.plan("random", 8, 2)
    with pytest.raises(LfsimError, match="exactly one"):
        assign.check_assignment([[0, 1], [1, 2]], 3)


def test_rebalance_moves_views_only_for_a_predicted_gain():
    current = assign.block(8, 2)
    even = np.ones(8)
    assert assign.rebalance(current, even) == current                   # balanced: stays
    assert assign.rebalance(current, even + np.array([0.04] + [0] * 7)) == current  # noise: stays
    skewed = np.array([5.0, 3, 1, 1, 1, 1, 1, 1])            # block: 10 vs 4
    moved = assign.rebalance(current, skewed)
    assert moved == [[0, 1], [2, 3, 4, 5, 6, 7]]
    assert assign.imbalance(assign.node_loads(moved, skewed)) == pytest.approx(8 / 7)
