"""Visibility feedback: read-back and pull-up against the per-node reference (speed:
``benchmarks/visibility.py``)."""

from __future__ import annotations

from types import SimpleNamespace

import drjit as dr
import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer._device import to_device
from lfsim.renderer.octree.cut import layout_tree
from lfsim.renderer.octree.spatial_index import IndexArrays, pack_keys, unpack_keys
from lfsim.renderer.octree.visibility import PullUp, pull_up_reference, read_back


def full_table(levels: int):
    """Node table of a cube octree with 2^(levels-1) bricks per axis at level 0."""
    def flat(keys):
        level, z, y, x = unpack_keys(keys)
        g = (1 << (levels - 1)) >> level.astype(np.int64)
        return np.zeros(len(keys), np.int64), (z < g) & (y < g) & (x < g) & (level < levels)
    return SimpleNamespace(root=int(pack_keys(levels - 1, 0, 0, 0)), flat=flat, levels=levels)


def random_tree(levels: int, p: float, seed: int) -> IndexArrays:
    """A random cut (each node of level >= 1 inner with probability p, the root always)."""
    table, rng = full_table(levels), np.random.default_rng(seed)
    keys = layout_tree(np.zeros(0, np.uint32), table)[0]
    inner = np.zeros(0, np.uint32)
    for _ in range(levels - 1):
        leaves = keys[(unpack_keys(keys)[0] > 0) & ~np.isin(keys, inner)]
        pick = leaves[(rng.random(len(leaves)) < p) | (leaves == table.root)]
        inner = np.union1d(inner, pick).astype(np.uint32)
        keys = layout_tree(inner, table)[0]
    keys, child, parent = layout_tree(inner, table)
    return IndexArrays(child=child, parent=parent, neighbour=None, key=keys, slot=None, offset=None,
                       scale=None)


@pytest.mark.parametrize("p", [0.0, 0.4, 1.0])
def test_pull_up_matches_reference(p):
    arrays = random_tree(5, p, 1)
    marks = (np.random.default_rng(2).random(arrays.size) < 0.1) & arrays.is_leaf()
    np.testing.assert_array_equal(PullUp(arrays)(marks.astype(np.uint8)),
                                  pull_up_reference(arrays, marks.astype(np.uint8)))
    with pytest.raises(LfsimError, match="nodes"):
        PullUp(arrays)(np.zeros(arrays.size + 1, np.uint8))


def test_read_back_and_pull_up_from_the_device(backend_name):
    from lfsim import backend
    m = backend.array_module()
    arrays = random_tree(5, 1.0, 0)                      # complete: 4681 nodes
    assert arrays.size == 4681
    marks = ((np.arange(arrays.size) % 7) == 0) & arrays.is_leaf()
    dev = to_device(m.UInt8, marks.astype(np.uint8))
    dr.eval(dev)
    np.testing.assert_array_equal(PullUp(arrays)(dev), pull_up_reference(arrays, marks))
    assert read_back(dev).dtype == np.uint8


def test_reached_counts_only_where_asked():
    """Codes: CONTRIBUTED marks a node, REACHED only where ``reached`` says so (the cut's hollow
    nodes), anything else never; against marks worked out by hand per node."""
    from lfsim.renderer.octree.visibility import CONTRIBUTED, REACHED, marked

    arrays = random_tree(4, 0.5, 3)
    leaf = arrays.is_leaf()
    rng = np.random.default_rng(4)
    codes = np.where(leaf, rng.choice([0, CONTRIBUTED, REACHED], arrays.size), 0).astype(np.uint8)
    hollow = rng.random(arrays.size) < 0.5
    want = np.array([c == 1 or (c == 2 and h) for c, h in zip(codes, hollow)])
    np.testing.assert_array_equal(marked(codes, hollow), want)
    np.testing.assert_array_equal(marked(codes), codes == 1)
    np.testing.assert_array_equal(PullUp(arrays)(codes, reached=hollow),
                                  pull_up_reference(arrays, want.astype(np.uint8)))
    assert (PullUp(arrays)(codes, reached=hollow) >= PullUp(arrays)(codes)).all()
    with pytest.raises(LfsimError, match="reached"):
        PullUp(arrays)(codes, reached=hollow[:-1])
