"""Visibility feedback after a frame (SPEC §5 "Visibility feedback").

The ray caster writes one ``UInt8`` per node of the spatial index, set when a non-empty leaf
contributed to some pixel. After the frame it is read back and *pulled up*: an inner node is visible
iff any of its children is. The tree is laid out breadth first with the 8 children of an inner node
consecutive (:mod:`.spatial_index`), so the pull-up is one vectorised gather per level, deepest
level first.
"""

from __future__ import annotations

import numpy as np

from ...errors import LfsimError
from .spatial_index import IndexArrays, unpack_keys


def read_back(visibility) -> np.ndarray:
    """The per-node visibility as a uint8 NumPy array: a Dr.Jit array is evaluated first."""
    if not isinstance(visibility, np.ndarray):
        import drjit as dr
        dr.eval(visibility)
    return np.asarray(visibility).astype(np.uint8, copy=False).ravel()


class PullUp:
    """Pull-up plan of one index: its inner nodes grouped by level, deepest first.

    Build it once per index (when the index is built) so the per-frame pull-up is only the
    gathers: ``PullUp(arrays)(visibility) -> bool (N,)``.
    """

    def __init__(self, arrays: IndexArrays):
        self.size = arrays.size
        inner = np.flatnonzero(arrays.child != 0)
        level = unpack_keys(arrays.key[inner])[0]
        self._groups = []
        for lv in np.unique(level):            # ascending level = deepest inner nodes first
            nodes = inner[level == lv]
            self._groups.append((nodes, arrays.child[nodes].astype(np.int64)[:, None] + np.arange(8)))

    def __call__(self, visibility) -> np.ndarray:
        v = read_back(visibility) != 0
        if len(v) != self.size:
            raise LfsimError(f"visibility has {len(v)} entries but the index has {self.size} nodes; "
                             "pass the visibility of the frame rendered with the last index")
        v = v.copy()
        for nodes, children in self._groups:
            v[nodes] |= v[children].any(axis=1)
        return v


def pull_up_reference(arrays: IndexArrays, visibility) -> np.ndarray:
    """Slow, obvious reference: a node is visible iff it or any node below it is marked."""
    v = read_back(visibility) != 0
    out = v.copy()
    for n in range(arrays.size):
        if v[n]:
            p = n
            while p != 0:
                p = int(arrays.parent[p])
                out[p] = True
    return out
