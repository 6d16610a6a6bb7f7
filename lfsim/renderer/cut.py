"""The in-core cut of the octree and how it changes from frame to frame (SPEC §5 "Working set",
"Visibility feedback", "Several views per process").

The cut is a set of inner nodes closed under "parent of" (see :mod:`.spatial_index`); its leaves
partition the volume. Each frame (:meth:`Cut.step`):

1. **holes**: a node whose brick is needed but not resident (after a transfer-function change, say)
   is removed by making its parent a leaf, so the index never points at missing data;
2. **coarsen** inner nodes whose children are all leaves and no longer needed: not too coarse for
   any view, or hidden (not all empty, yet invisible for ``invisible_frames`` frames); their
   bricks stay cached, unpinned;
3. **refine** leaves that were visible in the last frame, are too coarse for some view and are
   non-empty under the transfer function: split a leaf only once every child that needs data is
   resident (``EMPTY``, ``CONSTANT``, TF-empty and outside-the-volume children need none), so while
   a brick is missing its parent is drawn instead: never a hole, never a stall;
4. **request** the missing children of the leaves that could not split yet, most urgent first,
   as many as fit beside the cut in the cache.

*Too coarse* (the desktop criterion, "N voxels per pixel"): a node of level ``L`` is too coarse for
a view if ``2^L · voxel_size > footprint / voxels_per_pixel``, with the view's
:class:`~.rays.Footprint` taken at the node box's nearest point: distance from the eye for
``depth='ray'``, ``|z|`` from the screen plane ``z = 0`` for ``depth='screen'``. The finest any view
needs wins. Node boxes are the world-space bounding boxes of their voxel boxes (clipped to the
volume), so for rotated volumes the distance is a lower bound and the test errs on the fine side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LfsimError
from ..store.bricking import CONSTANT, STORED
from ..store.reader import BrickStore
from .rays import Footprint, VolumeGeometry
from .spatial_index import NONE, pack_keys, unpack_keys
from .tf_emptiness import tf_empty

PRIORITY_VISIBLE = 1000.0         # priority terms: visible ≫ levels too coarse ≫ nearness


@dataclass(frozen=True)
class View:
    """What one view needs from the cut: its pixel footprint and, for ``depth='ray'``, the eye.

    footprint : pixel size along the rays (:class:`~.rays.Footprint`).
    origin : (x, y, z) metres of the eye (the rays' common origin); required for ``depth='ray'``.
    """

    footprint: Footprint
    origin: tuple[float, float, float] | None = None

    def __post_init__(self):
        if self.origin is not None:
            o = np.asarray(self.origin, float)
            if o.shape != (3,) or not np.isfinite(o).all():
                raise LfsimError(f"view origin {self.origin} must be three finite numbers (metres)")
            object.__setattr__(self, "origin", tuple(float(v) for v in o))
        elif self.footprint.depth == "ray":
            raise LfsimError("a view with a depth='ray' footprint needs its eye position (origin)")

    @staticmethod
    def of_camera(camera) -> "View":
        """The view of a :class:`~.camera.PinholeCamera`."""
        return View(camera.footprint, tuple(camera.position))


class NodeTable:
    """Per-brick store metadata of every level, flattened, and node geometry, for node arrays.

    ``lookup(level, z, y, x)`` gathers over arrays of nodes (any level mix) without per-level
    Python work; nodes outside a level's brick grid report ``inside = False`` and flag 0.
    """

    def __init__(self, store: BrickStore):
        lay = store.layout
        self.levels, self.brick, self.shape_zyx = lay.levels, lay.brick, np.array(lay.shape)
        self.grids = [lay.grid(level) for level in range(lay.levels)]
        sizes = [int(np.prod(g)) for g in self.grids]
        self.base = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        self.grid_arr = np.array(self.grids, np.int64)
        idx = store.index
        self.flags = np.concatenate([idx[lv].flags.ravel() for lv in range(self.levels)])
        self.occupancy = np.concatenate([idx[lv].occupancy.ravel() for lv in range(self.levels)])
        self.offset = np.concatenate([idx[lv].offset.ravel() for lv in range(self.levels)])
        self.scale = np.concatenate([idx[lv].scale.ravel() for lv in range(self.levels)])

    @property
    def root(self) -> int:
        return int(pack_keys(self.levels - 1, 0, 0, 0))

    def flat(self, keys) -> tuple[np.ndarray, np.ndarray]:
        """``(flat index, inside)`` of packed keys; the index is 0 where not inside."""
        level, z, y, x = (v.astype(np.int64) for v in unpack_keys(keys))
        g = self.grid_arr[np.minimum(level, self.levels - 1)]
        inside = (level < self.levels) & (z < g[:, 0]) & (y < g[:, 1]) & (x < g[:, 2])
        flat = self.base[np.minimum(level, self.levels - 1)] + (z * g[:, 1] + y) * g[:, 2] + x
        return np.where(inside, flat, 0), inside

    def box_voxels(self, keys) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` (n, 3) of the nodes' boxes in level-0 voxel units, (x, y, z), clipped to
        the volume."""
        level, z, y, x = (v.astype(np.int64) for v in unpack_keys(keys))
        size = (self.brick << level)[:, None]
        lo = np.stack([x, y, z], axis=1) * size
        hi = np.minimum(lo + size, self.shape_zyx[::-1])
        return lo.astype(np.float64), np.maximum(hi, lo).astype(np.float64)


def children_of(keys) -> np.ndarray:
    """(n, 8) keys of the children of nodes of level >= 1, octant order ``ox + 2 oy + 4 oz``."""
    level, z, y, x = unpack_keys(keys)
    o = np.arange(8, dtype=np.uint32)
    return pack_keys(level[:, None] - 1, 2 * z[:, None] + (o >> 2), 2 * y[:, None] + ((o >> 1) & 1),
                     2 * x[:, None] + (o & 1))


def layout_tree(inner, table: NodeTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`.spatial_index.build_tree`: the same ``(keys, child, parent)`` (breadth
    first, 8 consecutive children per inner node), one NumPy pass per depth instead of per node.
    """
    inner = np.unique(np.asarray(inner, np.uint32))
    level = unpack_keys(inner)[0]
    inside = table.flat(inner)[1]
    parent_ok = np.isin(parent_of(inner), inner) | (inner == table.root)
    bad = np.flatnonzero((level == 0) | ~inside | ~parent_ok)
    if len(bad):
        lv, z, y, x = (int(v[bad[0]]) for v in unpack_keys(inner))
        why = "cannot be inner" if level[bad[0]] == 0 or not inside[bad[0]] else \
            "has no parent in the cut (the cut is not a tree)"
        raise LfsimError(f"cut node (level {lv}, z {z}, y {y}, x {x}) {why}")
    keys, child, parent = [np.array([table.root], np.uint32)], [np.zeros(1, np.uint32)], \
        [np.array([NONE], np.uint32)]
    front, total = np.zeros(1, np.int64), 1                 # indices of the deepest nodes so far
    front_keys = keys[0]
    while len(front):
        split = np.isin(front_keys, inner)
        n = int(split.sum())
        firsts = total + 8 * np.arange(n, dtype=np.int64)
        child_of_front = np.zeros(len(front), np.uint32)
        child_of_front[split] = firsts
        child[-1] = child_of_front
        front_keys = children_of(front_keys[split]).ravel()
        keys.append(front_keys)
        parent.append(np.repeat(front[split], 8).astype(np.uint32))
        child.append(np.zeros(8 * n, np.uint32))
        front = total + np.arange(8 * n, dtype=np.int64)
        total += 8 * n
    return np.concatenate(keys), np.concatenate(child), np.concatenate(parent)


def parent_of(keys) -> np.ndarray:
    level, z, y, x = unpack_keys(keys)
    return pack_keys(level + 1, z >> 1, y >> 1, x >> 1)


# -- level of detail ------------------------------------------------------------------------------
def coarseness(keys, table: NodeTable, geometry: VolumeGeometry, views, *,
               voxels_per_pixel: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """How many levels too coarse each node is for the most demanding view, and its distance.

    Returns ``(c, d)``: ``c = log2(2^L · voxel_size · voxels_per_pixel / footprint)`` at the node's
    nearest point, maximised over views (``> 0``: too coarse; ``inf`` where the footprint is 0,
    e.g. the eye inside the box), and ``d``, the smallest depth (metres) that footprint was taken
    at. Arrays (n,).
    """
    keys = np.asarray(keys, np.uint32)
    lo, hi = table.box_voxels(keys)
    m = np.asarray(geometry.voxel_to_world, np.float64)
    centre = (lo + hi) / 2 @ m[:3, :3].T + m[:3, 3]
    half = (hi - lo) / 2 @ np.abs(m[:3, :3]).T
    wlo, whi = centre - half, centre + half
    node_size = (geometry.voxel_size * voxels_per_pixel) * np.exp2(unpack_keys(keys)[0].astype(np.float64))
    c = np.full(len(keys), -np.inf)
    d = np.full(len(keys), np.inf)
    for view in views:
        fp = view.footprint
        if view.origin is not None:
            p = np.asarray(view.origin)
            t = np.linalg.norm(np.maximum(np.maximum(wlo - p, p - whi), 0.0), axis=1)
        else:
            t = np.zeros(len(keys))
        zd = np.maximum(np.maximum(wlo[:, 2], -whi[:, 2]), 0.0)
        size = fp.size(t, zd)
        with np.errstate(divide="ignore"):
            c = np.maximum(c, np.log2(node_size / size))
        d = np.minimum(d, t if fp.depth == "ray" else zd)
    return c, d


# -- the cut ----------------------------------------------------------------------------------------
PRESSURE = 0.75   # fraction of the cache the cut may fill before hidden subtrees are coarsened


@dataclass
class StepResult:
    """What one :meth:`Cut.step` did and wants."""

    split: int                  # leaves split
    coarsened: int              # inner nodes turned into leaves (holes included)
    holes: int                  # nodes removed because their needed brick was not resident
    requests: np.ndarray        # uint32 keys of missing bricks, most urgent first
    priority: np.ndarray        # float64 priority of each request (larger first)
    keep: np.ndarray            # uint32 keys of resident bricks waiting for their siblings
    visible: np.ndarray         # bool per node of the new tree: visible in the last frame

    @property
    def changed(self) -> bool:
        return bool(self.split or self.coarsened)


class Cut:
    """The in-core cut of a store's octree, starting from the root alone.

    Parameters
    ----------
    store : the brick store (its per-brick index; no bricks are read here).
    geometry : where the volume sits in the world.
    voxels_per_pixel : level-of-detail target (1: one level-0-sized voxel per pixel footprint).
    invisible_frames : an inner node whose children were all invisible this many frames in a row
        is coarsened.
    """

    def __init__(self, store: BrickStore, geometry: VolumeGeometry, *, voxels_per_pixel: float = 1.0,
                 invisible_frames: int = 3):
        if not (np.isfinite(voxels_per_pixel) and voxels_per_pixel > 0):
            raise LfsimError(f"voxels_per_pixel {voxels_per_pixel} must be a positive number")
        if invisible_frames < 1:
            raise LfsimError(f"invisible_frames {invisible_frames} must be >= 1")
        if tuple(geometry.shape_zyx) != tuple(store.layout.shape):
            raise LfsimError(f"geometry shape {tuple(geometry.shape_zyx)} is not the store's "
                             f"{tuple(store.layout.shape)} (z, y, x)")
        self.table = NodeTable(store)
        self.geometry = geometry
        self.voxels_per_pixel, self.invisible_frames = float(voxels_per_pixel), int(invisible_frames)
        self.inner = np.zeros(0, np.uint32)            # sorted keys of the inner nodes
        self.frame = 0
        self._seen_keys = np.zeros(0, np.uint32)       # last frame each node was visible, by key
        self._seen_frame = np.zeros(0, np.int64)
        self._build()
        self.needs = self.empty = None                 # per node of the tree, after a step

    def __repr__(self) -> str:
        return (f"Cut[{len(self.keys)} nodes, {len(self.inner)} inner, "
                f"voxels_per_pixel={self.voxels_per_pixel:g}, "
                f"invisible_frames={self.invisible_frames}]")

    # -- tree and per-node data -------------------------------------------------------------
    def _build(self) -> None:
        """Lay out the tree of ``self.inner``: ``keys``, ``child``, ``parent`` in index order."""
        self.keys, self.child, self.parent = layout_tree(self.inner, self.table)

    def needs_data(self, keys, mask: int) -> tuple[np.ndarray, np.ndarray]:
        """``(needs a brick, empty)`` per node: a stored, TF-non-empty node inside the volume needs
        its brick; ``empty`` nodes (outside, ``EMPTY`` or TF-empty) are skipped by the ray."""
        flat, inside = self.table.flat(keys)
        empty = ~inside | tf_empty(self.table.occupancy[flat], self.table.flags[flat], mask)
        return inside & ~empty & (self.table.flags[flat] == STORED), empty

    def brick_of(self, slot_of, mask: int):
        """A ``brick_of(level, z, y, x)`` for :func:`.spatial_index.build_index`: atlas slot
        (``slot_of(keys)``) for stored bricks, 0 for constant ones, ``NONE`` for empty nodes."""
        def brick_of(level, z, y, x):
            keys = pack_keys(level, z, y, x)
            flat, inside = self.table.flat(keys)
            needs, empty = self.needs_data(keys, mask)
            slot = np.where(needs, slot_of(keys), np.where(empty, NONE, 0)).astype(np.uint32)
            if (slot[needs] == NONE).any():
                raise RuntimeError("cut holds a node whose brick is not resident (a bug)")
            const = ~empty & (self.table.flags[flat] == CONSTANT)
            offset = np.where(empty, 0.0, self.table.offset[flat]).astype(np.float32)
            scale = np.where(empty | const, 0.0, self.table.scale[flat]).astype(np.float32)
            return slot, offset, scale
        return brick_of

    # -- one frame ------------------------------------------------------------------------
    def step(self, views, mask: int, visible, resident, *, capacity: int) -> StepResult:
        """Advance the cut by one frame.

        Parameters
        ----------
        views : list of :class:`View`; the finest need of any of them wins.
        mask : transfer-function bin mask (:func:`.tf_emptiness.tf_mask`).
        visible : bool per node of the current tree (``self.keys``, the index the last frame was
            rendered with), pulled up; ``None``: unknown, every node counts as visible.
        resident : ``resident(keys) -> bool array``: which bricks are in the cache now.
        capacity : bricks the cache holds; requests are limited to what fits beside the cut.
        """
        if not views:
            raise LfsimError("the working set needs at least one view")
        keys = self.keys
        visible = np.ones(len(keys), bool) if visible is None else np.asarray(visible, bool)
        if len(visible) != len(keys):
            raise LfsimError(f"visibility has {len(visible)} nodes, the cut {len(keys)}")
        last_seen = _lookup(self._seen_keys, self._seen_frame, keys, self.frame)
        last_seen[visible] = self.frame
        inner_before = len(self.inner)
        needs, empty = self.needs_data(keys, mask)

        # -- holes: needed bricks that are not resident (e.g. after a TF change) ------------------
        missing = needs & ~resident(keys)
        missing[0] = False                                   # the working set keeps the root
        if missing.any():
            self._remove_subtrees(parent_of(keys[missing]))
            in_tree = np.isin(parent_of(keys), self.inner)
            in_tree[0] = True
            is_leaf = in_tree & ~np.isin(keys, self.inner)
        else:
            in_tree, is_leaf = np.ones(len(keys), bool), self.child == 0

        # -- coarsen: inner nodes with leaf children that nobody needs --------------------------
        inner_idx = np.flatnonzero(in_tree & ~is_leaf)
        kids_idx = self.child[inner_idx].astype(np.int64)[:, None] + np.arange(8)
        all_leaves = is_leaf[kids_idx].all(axis=1)
        leafy = inner_idx[all_leaves]
        # children that are all empty are not hidden, they are nothing: coarsening would bring
        # back the parent's (coarser, non-empty) data and split it again next frame
        # Hidden subtrees are coarsened only under cache pressure: a parent whose blurred data
        # is visible while its children's is not would otherwise split and merge forever.
        pressure = int(needs.sum()) > PRESSURE * capacity
        hidden = (~empty[kids_idx[all_leaves]]).any(axis=1) & pressure & \
            (self.frame - last_seen[leafy] >= self.invisible_frames)
        c_leafy, _ = self._coarseness(keys[leafy], views)
        unneeded = (c_leafy <= 0) | hidden
        self.inner = np.setdiff1d(self.inner, keys[leafy[unneeded]])

        # -- refine: visible, too coarse, TF-non-empty leaves whose children are resident --------
        cand = np.flatnonzero(is_leaf & visible & ~empty & (unpack_keys(keys)[0] > 0))
        cand = cand[np.isin(parent_of(keys[cand]), self.inner) | (cand == 0)]
        c, dist = self._coarseness(keys[cand], views)
        cand, c, dist = cand[c > 0], c[c > 0], dist[c > 0]
        kids = children_of(keys[cand])                                     # (n, 8)
        kid_needs = self.needs_data(kids.ravel(), mask)[0].reshape(kids.shape)
        kid_res = resident(kids.ravel()).reshape(kids.shape) & kid_needs
        ready = (kid_res == kid_needs).all(axis=1)
        self.inner = np.union1d(self.inner, keys[cand[ready]]).astype(np.uint32)

        # -- the new tree -------------------------------------------------------------------------
        by_key = np.argsort(keys)
        self._seen_keys, self._seen_frame = keys[by_key], last_seen[by_key]
        self._build()
        self.frame += 1
        split = int(ready.sum())
        self.needs, self.empty = self.needs_data(self.keys, mask)
        room = capacity - 1 - int(self.needs.sum())                             # 1: the root's

        # -- requests: missing children of the waiting leaves, most urgent first, as fit ---------
        wait = ~ready
        kids, kid_needs, kid_res = kids[wait], kid_needs[wait], kid_res[wait]
        prio = (PRIORITY_VISIBLE + np.floor(np.minimum(c[wait], 100.0))
                + 0.999 * (1.0 - dist[wait] / (np.max(dist[wait], initial=0.0) + 1e-30)))
        order = np.argsort(-prio, kind="stable")
        sel = order[np.cumsum(kid_needs[order].sum(axis=1)) <= max(room, 0)]
        todo = kid_needs[sel] & ~kid_res[sel]
        return StepResult(
            split=split, coarsened=inner_before + split - len(self.inner), holes=int(missing.sum()),
            requests=kids[sel][todo], priority=np.broadcast_to(prio[sel][:, None], todo.shape)[todo],
            keep=kids[sel][kid_res[sel]],
            visible=_lookup(keys[by_key], visible[by_key], self.keys, False).astype(bool))

    def _coarseness(self, keys, views) -> tuple[np.ndarray, np.ndarray]:
        return coarseness(keys, self.table, self.geometry, views,
                          voxels_per_pixel=self.voxels_per_pixel)

    def _remove_subtrees(self, tops: np.ndarray) -> None:
        """Make the nodes ``tops`` leaves: drop them and every inner node below them."""
        tops = np.unique(np.asarray(tops, np.uint32))
        inner = self.inner
        drop = np.isin(inner, tops)
        anc = inner.copy()
        for _ in range(self.table.levels):
            anc = parent_of(anc)
            drop |= np.isin(anc, tops)
        self.inner = inner[~drop]


def _lookup(sorted_keys: np.ndarray, values: np.ndarray, keys: np.ndarray, default) -> np.ndarray:
    """``values`` of ``keys`` in the table ``sorted_keys`` (ascending), ``default`` where absent."""
    out = np.full(len(keys), default, dtype=np.result_type(values, np.asarray(default)))
    if len(sorted_keys) == 0:
        return out
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    hit = sorted_keys[pos] == keys
    out[hit] = values[pos[hit]]
    return out
