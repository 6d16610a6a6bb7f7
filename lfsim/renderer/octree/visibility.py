"""Visibility feedback after a frame (SPEC §5 "Visibility feedback").

The ray caster writes one ``UInt8`` code per node of the spatial index when a ray leaves a leaf:

- :data:`CONTRIBUTED` on a non-empty leaf some ray took a non-zero opacity from;
- :data:`REACHED` on an empty leaf (slot ``NONE``) of level ≥ 1 that a ray entered before it
  terminated. Most such leaves are empty under the transfer function and the code means nothing
  for them; the cut's *hollow* leaves (:mod:`.cut`: their own averaged voxels are transparent,
  but their subtree is not TF-empty, so the index skips them like empty ones) are visible when
  reached: what a ray reaches unoccluded is seen once the leaf is refined into what it averages.

A node is empty or not for the whole frame, so every ray writes the same code to it and plain
scatters suffice (no atomics). After the frame the codes are read back and *pulled up*: a node is
visible iff it is a marked leaf that counts (:data:`CONTRIBUTED`, or :data:`REACHED` where
``reached`` says so) or any of its children is visible. The tree is laid out breadth first with
the 8 children of an inner node consecutive (:mod:`.spatial_index`), so the pull-up is one
vectorised gather per level, deepest level first.
"""

from __future__ import annotations

import numpy as np

from ...errors import LfsimError
from .spatial_index import IndexArrays, unpack_keys

CONTRIBUTED = 1     # a non-empty leaf drew (alpha > 0)
REACHED = 2         # an empty leaf of level >= 1 was entered by a ray that had not terminated


def read_back(visibility) -> np.ndarray:
    """The per-node visibility codes as a uint8 NumPy array: a Dr.Jit array is evaluated first."""
    if not isinstance(visibility, np.ndarray):
        import drjit as dr
        dr.eval(visibility)
    return np.asarray(visibility).astype(np.uint8, copy=False).ravel()


def marked(codes: np.ndarray, reached=None) -> np.ndarray:
    """bool (N,): nodes whose own code makes them visible: :data:`CONTRIBUTED`, or
    :data:`REACHED` on the nodes where ``reached`` (bool (N,), the cut's hollow nodes) is set."""
    v = codes == CONTRIBUTED
    if reached is not None:
        reached = np.asarray(reached, bool)
        if reached.shape != v.shape:
            raise LfsimError(f"reached has {reached.size} entries but the visibility {v.size}")
        v |= (codes == REACHED) & reached
    return v


class PullUp:
    """Pull-up plan of one index: its inner nodes grouped by level, deepest first.

    Build it once per index (when the index is built) so the per-frame pull-up is only the
    gathers: ``PullUp(arrays)(visibility, reached) -> bool (N,)`` (see :func:`marked`).
    """

    def __init__(self, arrays: IndexArrays):
        self.size = arrays.size
        inner = np.flatnonzero(arrays.child != 0)
        level = unpack_keys(arrays.key[inner])[0]
        self._groups = []
        for lv in np.unique(level):            # ascending level = deepest inner nodes first
            nodes = inner[level == lv]
            self._groups.append((nodes, arrays.child[nodes].astype(np.int64)[:, None] + np.arange(8)))

    def __call__(self, visibility, reached=None) -> np.ndarray:
        codes = read_back(visibility)
        if len(codes) != self.size:
            raise LfsimError(f"visibility has {len(codes)} entries but the index has {self.size} "
                             "nodes; pass the visibility of the frame rendered with the last index")
        v = marked(codes, reached)
        for nodes, children in self._groups:
            v[nodes] |= v[children].any(axis=1)
        return v


def pull_up_reference(arrays: IndexArrays, visibility, reached=None) -> np.ndarray:
    """Slow, obvious reference: a node is visible iff it or any node below it counts as marked
    (:func:`marked`)."""
    v = marked(read_back(visibility), reached)
    out = v.copy()
    for n in range(arrays.size):
        if v[n]:
            p = n
            while p != 0:
                p = int(arrays.parent[p])
                out[p] = True
    return out
