"""The spatial index of the in-core cut, rebuilt every frame (SPEC §5 "Working set").

The *cut* is the subtree of the octree that is in core: a set of inner nodes, closed under
"parent of", whose children are all in the tree (each inner node has exactly 8 children, in octant
order ``ox + 2 oy + 4 oz``; children outside the volume are empty leaves). Leaves partition the
volume. Per node the index holds::

    child      first of the 8 children (0 for a leaf: the root is nobody's child)
    parent     parent node (NONE for the root)
    neighbour  6 face neighbours, faces (-x, +x, -y, +y, -z, +z): the deepest tree node that
               contains the same-level cell across the face (same level or coarser), NONE outside
    key        level << 27 | z << 18 | y << 9 | x (brick-grid coordinates at the node's level;
               the layout lives in :mod:`.keys`)
    slot       brick-atlas slot, or NONE when the node is empty (under the store's threshold or
               the current transfer function): the ray skips it analytically
    offset, scale   dequantisation: value = offset + code · scale, code in [0, 255] (atlas.sample)

That is 10 × 32 bits + 2 float32 = 384 bits per node (the seed: 192, without the per-node value
mapping and the explicit parent/key, which its kernel tracked during descent).

Coordinates: the kernel works in level-0 voxel units, ``(x, y, z)``, voxel ``i``'s centre at
``i + 0.5``; node ``(L, z, y, x)`` spans ``[x, x + 1) · B · 2^L`` etc.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import LfsimError
from .._device import to_device
from .keys import COORD_BITS, LEVEL_SHIFT, pack_keys, unpack_keys  # noqa: F401  (re-exported)

NONE = 0xFFFFFFFF
FACES = ((0, 0, -1), (0, 0, 1), (0, -1, 0), (0, 1, 0), (-1, 0, 0), (1, 0, 0))  # (dz, dy, dx)


@dataclass
class IndexArrays:
    """The index as NumPy arrays (node 0 is the root), before upload."""

    child: np.ndarray       # uint32 (N,)
    parent: np.ndarray      # uint32 (N,)
    neighbour: np.ndarray   # uint32 (N, 6)
    key: np.ndarray         # uint32 (N,)
    slot: np.ndarray        # uint32 (N,)
    offset: np.ndarray      # float32 (N,)
    scale: np.ndarray       # float32 (N,) source units per code

    @property
    def size(self) -> int:
        return len(self.key)

    def is_leaf(self) -> np.ndarray:
        return self.child == 0


def build_tree(inner: np.ndarray, levels: int, grids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lay out the tree of the cut: keys, first-child and parent indices.

    Parameters
    ----------
    inner : uint32 packed keys of the inner nodes (empty: the cut is the root alone).
    levels : number of octree levels; the root is ``(levels - 1, 0, 0, 0)``.
    grids : brick grid (z, y, x) of every level, to reject nodes outside the octree.

    Nodes are numbered breadth first; the children of an inner node are 8 consecutive entries.
    """
    root = int(pack_keys(levels - 1, 0, 0, 0))
    inner_set = set(int(k) for k in np.asarray(inner, np.uint32).ravel())
    for k in inner_set:
        level, z, y, x = (int(v) for v in unpack_keys(np.uint32(k)))
        if level == 0 or level >= levels or not (z < grids[level][0] and y < grids[level][1]
                                                 and x < grids[level][2]):
            raise LfsimError(f"cut node (level {level}, z {z}, y {y}, x {x}) cannot be inner")
        if k != root and int(_parent_key(np.uint32(k))) not in inner_set:
            raise LfsimError(f"cut is not a tree: the parent of node (level {level}, z {z}, y {y}, "
                             f"x {x}) is not in it")
    keys, child, parent = [root], [0], [NONE]
    frontier = [0]
    while frontier:
        nxt = []
        for n in frontier:
            if keys[n] not in inner_set:
                continue
            level, z, y, x = (int(v) for v in unpack_keys(np.uint32(keys[n])))
            child[n] = len(keys)
            for o in range(8):
                ox, oy, oz = o & 1, (o >> 1) & 1, o >> 2
                keys.append(int(pack_keys(level - 1, 2 * z + oz, 2 * y + oy, 2 * x + ox)))
                child.append(0)
                parent.append(n)
                nxt.append(len(keys) - 1)
        frontier = nxt
    return (np.array(keys, np.uint32), np.array(child, np.uint32), np.array(parent, np.uint32))


def _parent_key(keys: np.ndarray) -> np.ndarray:
    level, z, y, x = unpack_keys(keys)
    return pack_keys(level + 1, z >> 1, y >> 1, x >> 1)


def face_neighbours(keys: np.ndarray, grids, child: np.ndarray | None = None) -> np.ndarray:
    """(N, 6) index of the deepest tree node across each face of each node (NONE outside).

    With ``child`` (the tree's first-child array, breadth first with 8 consecutive children as
    :func:`build_tree` lays it out) the answer is derived top down from the parents' neighbours,
    a few array operations per tree depth; without it every face searches the keys, level by level.
    """
    level, z, y, x = unpack_keys(keys)
    g = np.array(grids, np.uint32)[level]
    # the cell across face f is inside its level's grid: inside along the face's axis after the
    # step, inside along the other two (a node itself may lie outside: an empty leaf)
    fits = [(c < g[:, 2 - a]) for a, c in enumerate((x, y, z))]
    inside = np.empty((len(keys), 6), bool)
    for a, c in enumerate((x, y, z)):
        others = fits[(a + 1) % 3] & fits[(a + 2) % 3]
        inside[:, 2 * a] = others & (c >= 1) & (c <= g[:, 2 - a])
        inside[:, 2 * a + 1] = others & (c + 1 < g[:, 2 - a])
    if child is None:
        return _searched_neighbours(keys, len(grids), inside)
    # The same-level cell across face f of the child in octant o is its sibling in octant o ^ bit
    # (bit: the face's axis) when o lies on the far side of that axis, else the cell across the
    # parent's face, mirrored: that is the child o ^ bit of the parent's neighbour when the
    # neighbour is an inner node of the parent's level, else the neighbour itself (coarser, leaf).
    child = np.asarray(child, np.uint32)
    o = np.arange(8, dtype=np.uint32)[:, None]
    bit = np.array([1, 1, 2, 2, 4, 4], np.uint32)                 # octant bit of each face's axis
    sibling = np.where(np.arange(6) % 2 == 0, (o & bit) != 0, (o & bit) == 0)   # (8, 6)
    mirrored = o ^ bit                                             # (8, 6)
    out = np.full((len(keys), 6), NONE, np.uint32)
    front = np.zeros(1, np.int64)                                  # the nodes of one tree depth
    while len(front):
        parents = front[child[front] != 0]
        first = child[parents]                                     # (m,)
        q = out[parents]                                           # (m, 6)
        qi = np.where(q == NONE, 0, q)
        q_inner = (q != NONE) & (level[qi] == level[parents][:, None]) & (child[qi] != 0)
        across = np.where(q_inner[:, None, :], child[qi][:, None, :] + mirrored, q[:, None, :])
        kids = first[:, None] + np.arange(8, dtype=np.uint32)      # (m, 8)
        out[kids] = np.where(sibling, first[:, None, None] + mirrored, across)
        front = kids.ravel()
    out[~inside] = NONE
    return out


def _searched_neighbours(keys, levels: int, inside) -> np.ndarray:
    """:func:`face_neighbours` of any node set: each face's cell, then its ancestors, searched."""
    order = np.argsort(keys)
    sorted_keys = keys[order]
    level, z, y, x = (v.astype(np.int64) for v in unpack_keys(keys))
    out = np.full((len(keys), 6), NONE, np.uint32)
    for f, (dz, dy, dx) in enumerate(FACES):
        cz, cy, cx = z + dz, y + dy, x + dx
        found = np.full(len(keys), NONE, np.uint32)
        cl = level.copy()
        todo = inside[:, f].copy()
        while todo.any():
            probe = pack_keys(cl[todo], cz[todo], cy[todo], cx[todo])
            pos = np.clip(np.searchsorted(sorted_keys, probe), 0, len(keys) - 1)
            hit = sorted_keys[pos] == probe
            idx = np.flatnonzero(todo)
            found[idx[hit]] = order[pos[hit]]
            todo[idx[hit]] = False
            cz, cy, cx, cl = cz >> 1, cy >> 1, cx >> 1, cl + 1
            todo &= cl < levels
        out[:, f] = found
    return out


def build_index(inner: np.ndarray, levels: int, grids, brick_of) -> IndexArrays:
    """The full index of a cut.

    ``brick_of(level, z, y, x)`` takes arrays of node coordinates and returns ``(slot, offset,
    scale)`` arrays: the atlas slot (NONE for an empty node), and the dequantisation of its brick.
    """
    keys, child, parent = build_tree(inner, levels, grids)
    slot, offset, scale = brick_of(*unpack_keys(keys))
    return IndexArrays(child=child, parent=parent, neighbour=face_neighbours(keys, grids), key=keys,
                       slot=np.asarray(slot, np.uint32), offset=np.asarray(offset, np.float32),
                       scale=np.asarray(scale, np.float32))


# -- upload ---------------------------------------------------------------------------------------
@dataclass
class SpatialIndex:
    """The index on the device: Dr.Jit arrays (a PyTree, so loops and ``dr.freeze`` walk it).

    ``neighbour`` is flattened: node ``n``'s face ``f`` at ``6 n + f``. ``brick`` (B), ``apron`` and
    ``levels`` are Python ints: they select a kernel, they don't change per frame.
    """

    child: object
    parent: object
    neighbour: object
    key: object
    slot: object
    offset: object
    scale: object
    brick: int
    apron: int
    levels: int
    shape_xyz: tuple[int, int, int]

    DRJIT_STRUCT = {"child": object, "parent": object, "neighbour": object, "key": object,
                    "slot": object, "offset": object, "scale": object}

    @staticmethod
    def upload(arrays: IndexArrays, module, *, brick: int, apron: int, levels: int,
               shape_zyx) -> "SpatialIndex":
        """Copy ``arrays`` to the backend whose array namespace is ``module`` (drjit.llvm/cuda)."""
        u, f = module.UInt32, module.Float
        return SpatialIndex(
            child=to_device(u, arrays.child), parent=to_device(u, arrays.parent),
            neighbour=to_device(u, arrays.neighbour), key=to_device(u, arrays.key),
            slot=to_device(u, arrays.slot), offset=to_device(f, arrays.offset),
            scale=to_device(f, arrays.scale),
            brick=int(brick), apron=int(apron), levels=int(levels),
            shape_xyz=tuple(int(n) for n in shape_zyx[::-1]))

    @property
    def bits_per_node(self) -> int:
        return 32 * 12
