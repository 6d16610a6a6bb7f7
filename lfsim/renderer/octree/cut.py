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
   resident (``EMPTY``, ``CONSTANT``, TF-empty, hollow and outside-the-volume children need none),
   so while a brick is missing its parent is drawn instead: never a hole, never a stall;
4. **request** the missing children of the leaves that could not split yet, most urgent first,
   as many as fit beside the cut in the cache.

*Too coarse* (the desktop criterion, "N voxels per pixel"): a node of level ``L`` is too coarse for
a view if ``L > λ = log2(footprint / (voxel_size · voxels_per_pixel)) + lod_bias``, i.e.
``2^L · voxel_size > 2^lod_bias · footprint / voxels_per_pixel``, with the view's
:class:`~.rays.Footprint` at its smallest over the node's box (:meth:`~.rays.Footprint.smallest`:
distance from the eye for ``depth='ray'``, ``|z|`` from the screen plane ``z = 0`` for
``depth='screen'``, the largest ``z`` for a vertical part). ``λ`` is the ray caster's level of
detail (:class:`~.sampling.LevelOfDetail`, same formula), so the blend between a leaf and its
parent always has the leaf it needs. The finest any view needs wins. Node boxes are the world-space bounding boxes of their voxel boxes (clipped to the
volume), so for rotated volumes the distance is a lower bound and the test errs on the fine side.

*Hollow* nodes. A node's occupancy covers its subtree (FORMAT.md, format 4), its ``vmin, vmax``
only its own, averaged voxels. A node that is not TF-empty but whose own range lies wholly in bins
where the transfer function is zero (:meth:`NodeTable.own_bins`) draws nothing, although something
below it would: a thin bright feature (a stent's wire, a vessel) that the 2× box filter averaged
into transparency. Such a node cannot stand in for its subtree at any distance, so

- the index skips it like an empty node and it needs no brick; it is not blended as a parent
  either (its slot is ``NONE``: the sampler then uses the child alone);
- it is visible when a ray reaches it before terminating (the kernel's ``REACHED`` code on empty
  coarse leaves, :mod:`.visibility`), since its own data cannot contribute;
- it counts as at least one level too coarse (``c = max(c, 1)``): refined when visible, never
  coarsened for being too fine (only when hidden under cache pressure, like any node).

The own range is a superset of the own voxels' bins, so a node called hollow surely draws nothing.

*Lossy* nodes generalise this once bricks are read: a node whose own voxels keep less than half
of the visible mass of its children's (:mod:`.own_data`: level-0 volume of the voxels in bins the
transfer function shows; hollow: none) lost a feature thinner than its voxels to averaging — a
thick object keeps its mass (median ratio 0.9–1.1 per level on the embryo, MRI head and the
stent's soft tissue; the stent's wire under ``ct_bone`` keeps 0.44 at level 2, 0 at the root).
Such a node's children are the representation, and averaging one level finer is expected to lose
the feature again, so

- a node counts as at least one level too coarse if it or its parent is lossy (or it is hollow):
  below a lossy node the cut refines one level beyond the level of detail and stays there;
- a lossy or hollow inner node is not blended into its children's samples (its index slot is
  ``NONE``, :meth:`Cut.unblended`), so that they are drawn from their own data. Its brick stays
  pinned (it may become a leaf again when hidden).

Masses are known for bricks that were read (the loader's thread makes their histograms,
:meth:`Cut.histograms_of`; the working set files them, :meth:`Cut.record_bricks`): a node's ratio
once it and its children were read, which a split guarantees. A lossy node whose children were
never read is not found: only a hollow or lossy ancestor, or the level of detail, splits it
first. Without histograms only the hollow rule acts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...errors import LfsimError
from ...store.bricking import CONSTANT, STORED
from ...store.reader import BrickStore
from .keys import COORD_MASK, LEVEL_SHIFT, pack_keys, unpack_keys
from .own_data import OwnHistograms, brick_histograms, range_bins, voxels_inside
from ..rays import Footprint, VolumeGeometry
from .spatial_index import NONE
from ..tf.tf_emptiness import tf_empty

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
        lay = self.layout = store.layout
        self.value_range = store.value_range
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
        self.own_bins = range_bins(
            np.concatenate([idx[lv].vmin.ravel() for lv in range(self.levels)]),
            np.concatenate([idx[lv].vmax.ravel() for lv in range(self.levels)]), store.value_range)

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


# Children and parents in place on the packed keys (no unpack/pack: these run per tree depth).
_COORDS = np.uint32((1 << LEVEL_SHIFT) - 1)                       # the z, y, x bits of a key
_LEVEL_ONE = np.uint32(1 << LEVEL_SHIFT)
_OCTANTS = pack_keys(0, np.arange(8) >> 2, (np.arange(8) >> 1) & 1, np.arange(8) & 1)
_HALVED = pack_keys(0, *3 * (COORD_MASK & ~1,))      # what survives of z, y, x when halved


def children_of(keys) -> np.ndarray:
    """(n, 8) keys of the children of nodes of level >= 1, octant order ``ox + 2 oy + 4 oz``:
    every coordinate doubled (its field shifted left by one), plus the octant, one level down."""
    keys = np.asarray(keys, np.uint32)
    doubled = ((keys & _COORDS) << 1) | ((keys & ~_COORDS) - _LEVEL_ONE)
    return doubled[:, None] | _OCTANTS


def layout_tree(inner, table: NodeTable) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`.spatial_index.build_tree`: the same ``(keys, child, parent)`` (breadth
    first, 8 consecutive children per inner node), one NumPy pass per depth instead of per node.
    """
    inner = np.asarray(inner, np.uint32).ravel()
    if not (inner[1:] > inner[:-1]).all():                  # the cut passes sorted unique keys
        inner = np.unique(inner)
    level = unpack_keys(inner)[0]
    inside = table.flat(inner)[1]
    parent_ok = _member(inner, parent_of(inner)) | (inner == table.root)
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
        split = _member(inner, front_keys)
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
    """Keys of the parents: every coordinate halved (its field, lowest bit dropped, shifted right
    by one), one level up."""
    keys = np.asarray(keys, np.uint32)
    return ((keys & ~_COORDS) + _LEVEL_ONE) | ((keys & _HALVED) >> 1)


# -- level of detail ------------------------------------------------------------------------------
def coarseness(keys, table: NodeTable, geometry: VolumeGeometry, views, *,
               voxels_per_pixel: float = 1.0, lod_bias: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """How many levels too coarse each node is for the most demanding view, and its distance.

    Returns ``(c, d)``: ``c = L − λ = log2(2^L · voxel_size · voxels_per_pixel / footprint) −
    lod_bias`` with the footprint at its smallest over the node's box, maximised over views
    (``> 0``: too coarse; ``inf`` where the footprint is 0, e.g. the eye inside the box), and ``d``, the smallest depth (metres) that footprint was taken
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
        size = fp.smallest(t, wlo[:, 2], whi[:, 2])
        with np.errstate(divide="ignore"):
            c = np.maximum(c, np.log2(node_size / size) - lod_bias)
        d = np.minimum(d, t if fp.depth == "ray" else zd)
    return c, d


# -- the cut ----------------------------------------------------------------------------------------
PRESSURE = 0.75   # fraction of the cache the cut may fill before hidden subtrees are coarsened
LOSSY = 0.5       # a node keeping less than this of its children's visible mass is lossy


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
    lod_bias : levels added to the target (negative: finer), the ray caster's
        ``RenderSettings.lod_bias``: the cut must refine for what the blend asks.
    invisible_frames : an inner node whose children were all invisible this many frames in a row
        is coarsened.
    """

    def __init__(self, store: BrickStore, geometry: VolumeGeometry, *, voxels_per_pixel: float = 1.0,
                 invisible_frames: int = 3, lod_bias: float = 0.0):
        if not (np.isfinite(voxels_per_pixel) and voxels_per_pixel > 0):
            raise LfsimError(f"voxels_per_pixel {voxels_per_pixel} must be a positive number")
        if not np.isfinite(lod_bias):
            raise LfsimError(f"lod_bias {lod_bias} must be a finite number of levels")
        if invisible_frames < 1:
            raise LfsimError(f"invisible_frames {invisible_frames} must be >= 1")
        if tuple(geometry.shape_zyx) != tuple(store.layout.shape):
            raise LfsimError(f"geometry shape {tuple(geometry.shape_zyx)} is not the store's "
                             f"{tuple(store.layout.shape)} (z, y, x)")
        self.table = NodeTable(store)
        self.geometry = geometry
        self.voxels_per_pixel, self.invisible_frames = float(voxels_per_pixel), int(invisible_frames)
        self.lod_bias = float(lod_bias)
        self.inner = np.zeros(0, np.uint32)            # sorted keys of the inner nodes
        self.frame = 0
        self.needs = self.empty = self.hollow = None   # per node of the tree, after a step
        self.mask = None                               # the TF mask of the last step
        self.histograms = OwnHistograms()              # of the bricks read (record_bricks)
        self._lossy_last = None                        # (mask, version, keys, order, lossy)
        self._build()
        self._seen = np.zeros(1, np.int64)             # per node: last frame it was visible

    def __repr__(self) -> str:
        return (f"Cut[{len(self.keys)} nodes, {len(self.inner)} inner, "
                f"voxels_per_pixel={self.voxels_per_pixel:g}, lod_bias={self.lod_bias:g}, "
                f"invisible_frames={self.invisible_frames}]")

    # -- tree and per-node data -------------------------------------------------------------
    def _build(self) -> None:
        """Lay out the tree of ``self.inner``: ``keys``, ``child``, ``parent`` in index order, and
        forget what was derived from the previous tree."""
        self.keys, self.child, self.parent = layout_tree(self.inner, self.table)
        # A converged cut keeps its tree for many frames: what only depends on the tree (and the
        # mask, the views and the geometry) is computed once per tree, see _shape/_of_mask/_lod.
        # What depends on a node's key alone is carried over to the next tree by key instead
        # (the classification in step, lossy nodes in _lossy_tree): a moving view changes a
        # few nodes of the tree per frame, and recomputing every node made the update in motion
        # cost several times the still one (issue 17).
        self._memo_shape = self._memo_mask = self._memo_lod = self._memo_lossy = None
        self._memo_order = self._memo_flat = None

    def _order(self) -> np.ndarray:
        """``argsort(self.keys)``, once per tree (to find keys in it, :func:`find_keys`)."""
        if self._memo_order is None:
            self._memo_order = np.argsort(self.keys)
        return self._memo_order

    def _flat(self) -> np.ndarray:
        """:meth:`NodeTable.flat` index of every node of the tree, once per tree."""
        if self._memo_flat is None:
            self._memo_flat = self.table.flat(self.keys)[0]
        return self._memo_flat

    def _shape(self):
        """Node indices of the tree: ``(leafy, their (n, 8) children, leaves of level >= 1)``;
        leafy nodes are the inner nodes whose children are all leaves (coarsening candidates)."""
        if self._memo_shape is None:
            inner = np.flatnonzero(self.child != 0)
            kids = self.child[inner].astype(np.int64)[:, None] + np.arange(8)
            all_leaves = (self.child[kids] == 0).all(axis=1)
            leaves = np.flatnonzero((self.child == 0) & (unpack_keys(self.keys)[0] > 0))
            self._memo_shape = inner[all_leaves], kids[all_leaves], leaves
        return self._memo_shape

    def _of_mask(self, mask: int, known=None):
        """``(needs, empty, hollow, nodes that need a brick, leafy nodes with a non-empty child,
        non-empty leaves of level >= 1)`` of the tree under the TF mask ``mask``; ``known``:
        its ``(needs, empty, hollow)`` if at hand."""
        if self._memo_mask is None or self._memo_mask[0] != mask:
            needs, empty, hollow = self.classify(self.keys, mask) if known is None else known
            _, leafy_kids, leaves = self._shape()
            self._memo_mask = (mask, needs, empty, hollow, np.flatnonzero(needs),
                               (~empty[leafy_kids]).any(axis=1), leaves[~empty[leaves]])
        return self._memo_mask[1:]

    def _lod(self, nodes: np.ndarray, views, key) -> tuple[np.ndarray, np.ndarray]:
        """:func:`coarseness` of the tree's ``nodes``, each computed once per tree and ``key``
        (views, geometry, target: see :meth:`_lod_key`); the visible subset changes per frame."""
        if self._memo_lod is None or self._memo_lod[0] != key:
            n = len(self.keys)
            self._memo_lod = (key, np.zeros(n), np.zeros(n), np.zeros(n, bool))
        _, c, d, known = self._memo_lod
        todo = nodes[~known[nodes]]
        if len(todo):
            c[todo], d[todo] = self._coarseness(self.keys[todo], views)
            known[todo] = True
        return c[nodes], d[nodes]

    def _lod_key(self, views) -> tuple:
        """What :func:`coarseness` reads, by value: the views' footprints and eyes, the geometry,
        the target (a renderer passes new but equal objects every frame)."""
        geometry = np.asarray(self.geometry.voxel_to_world, np.float64).tobytes()
        return (tuple((v.footprint, None if v.origin is None else tuple(v.origin))
                      for v in views),
                geometry, self.voxels_per_pixel, self.lod_bias)

    def classify(self, keys, mask: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(needs a brick, empty, hollow)`` per node under the TF mask: ``empty`` nodes
        (outside, ``EMPTY`` or TF-empty by their subtree's occupancy) are skipped by the ray and
        never refined; ``hollow`` ones (not empty, own range TF-transparent: see the module
        docstring) are skipped by the ray but refined; a stored node that is neither needs its
        brick."""
        flat, inside = self.table.flat(keys)
        empty = ~inside | tf_empty(self.table.occupancy[flat], self.table.flags[flat], mask)
        hollow = ~empty & ((self.table.own_bins[flat] & np.uint64(mask)) == 0)
        return ~empty & ~hollow & (self.table.flags[flat] == STORED), empty, hollow

    def needs_data(self, keys, mask: int) -> tuple[np.ndarray, np.ndarray]:
        """``(needs a brick, empty)`` of :meth:`classify`."""
        return self.classify(keys, mask)[:2]

    # -- own data: hollow and lossy nodes (module docstring) ------------------------------------
    def histograms_of(self, keys, bricks) -> np.ndarray:
        """``(n, 64)`` :func:`.own_data.brick_histograms` of the bricks read for ``keys`` (uint8
        (n, P, P, P) codes); thread-safe (the loader calls it on its batches)."""
        keys = np.asarray(keys, np.uint32)
        flat, _ = self.table.flat(keys)
        return brick_histograms(self.table.layout, self.table.value_range, keys, bricks,
                                self.table.offset[flat], self.table.scale[flat])

    def record_bricks(self, keys, bricks=None, *, histograms=None) -> None:
        """Take note of what the bricks read for ``keys`` hold: their :meth:`histograms_of`,
        or the ``histograms`` already made from them."""
        keys = np.asarray(keys, np.uint32)
        if len(keys):
            self.histograms.add(keys, self.histograms_of(keys, bricks) if histograms is None
                                else histograms)

    def visible_mass(self, keys, mask: int) -> np.ndarray:
        """float64 (n,): the level-0 volume (voxels) the nodes' own voxels in bins the TF mask
        shows stand for: 0 for empty and hollow nodes, every voxel inside the volume for a
        constant one, from the histogram for a stored one (NaN where its brick was not read)."""
        keys = np.asarray(keys, np.uint32)
        needs, empty, hollow = self.classify(keys, mask)
        flat, _ = self.table.flat(keys)
        out = np.zeros(len(keys))
        const = ~empty & ~hollow & (self.table.flags[flat] == CONSTANT)
        out[const] = voxels_inside(self.table.layout, keys[const])
        out[needs] = self.histograms.visible(keys[needs], mask)
        return out * np.exp2(3.0 * unpack_keys(keys)[0])

    def lossy(self, keys, mask: int) -> np.ndarray:
        """bool (n,): nodes of level >= 1 whose own visible mass is less than half of their
        children's together (:meth:`visible_mass`); False where a mass is not known."""
        keys = np.asarray(keys, np.uint32)
        out = np.zeros(len(keys), bool)
        coarse = np.flatnonzero(unpack_keys(keys)[0] > 0)
        if len(coarse):
            kids = children_of(keys[coarse])                      # (n, 8), then the nodes:
            mass = self.visible_mass(np.concatenate([kids.ravel(), keys[coarse]]), mask)
            own, below = mass[kids.size:], mass[:kids.size].reshape(kids.shape).sum(axis=1)
            with np.errstate(invalid="ignore"):
                out[coarse] = own < LOSSY * below
        return out

    def _lossy_tree(self, mask: int) -> np.ndarray:
        """:meth:`lossy` per node of the tree, once per tree, mask and histograms.

        A node's answer depends on its key, the mask and the histograms of itself and its
        children alone, so it is carried over by key from the last tree it was computed for;
        only nodes new to the tree, and those whose own or a child's histogram was added since
        (:meth:`.own_data.OwnHistograms.added_since`), are computed again.
        """
        key = (mask, self.histograms.version)
        if self._memo_lossy is None or self._memo_lossy[0] != key:
            self._memo_lossy = (key, self._lossy_carried(mask))
        return self._memo_lossy[1]

    def _lossy_carried(self, mask: int) -> np.ndarray:
        keys, last = self.keys, self._lossy_last
        added = None if last is None or last[0] != mask else self.histograms.added_since(last[1])
        if added is None:
            out = self.lossy(keys, mask)
        else:
            at, found = (np.arange(len(keys)), np.ones(len(keys), bool)) if last[2] is keys \
                else find_keys(last[2], keys, order=last[3])          # same tree: no search
            out = found & last[4][at]
            stale = ~found
            if len(added):                  # the added nodes and their parents changed
                stale |= _member(np.union1d(added, parent_of(added)), keys)
            todo = np.flatnonzero(stale)
            if len(todo):
                out[todo] = self.lossy(keys[todo], mask)
        self._lossy_last = (mask, self.histograms.version, keys, self._order(), out)
        return out

    def _carry_lossy(self, memo, mask: int, old: np.ndarray, kept: np.ndarray,
                     new: np.ndarray) -> None:
        """After a step built a new tree: its :meth:`_lossy_tree` from the old tree's ``memo``
        (if of this mask and histograms) by the step's own key map (``old``, ``kept``), the
        ``new`` nodes computed: what :meth:`_lossy_carried` does, without a second key search."""
        key = (mask, self.histograms.version)
        if memo is None or memo[0] != key:
            return
        lossy = kept & memo[1][old]
        if len(new):
            lossy[new] = self.lossy(self.keys[new], mask)
        self._memo_lossy = (key, lossy)
        self._lossy_last = (mask, key[1], self.keys, self._order(), lossy)

    def _firm(self, hollow: np.ndarray, mask: int) -> tuple[np.ndarray, np.ndarray]:
        """``(firm, inherit)``, bool per node of the tree: *firm* nodes are at least one level
        too coarse whatever the distance (hollow, lossy, or the child of a lossy node); the
        children of a lossy node *inherit* its visibility (module docstring)."""
        lossy = self._lossy_tree(mask)
        inherit = lossy[np.where(self.parent == NONE, 0, self.parent)] & (self.parent != NONE)
        return hollow | lossy | inherit, inherit

    def unblended(self) -> np.ndarray:
        """bool per node of the tree after the last step: inner nodes whose data must not be
        blended into their children's samples (hollow or lossy); their index slot is ``NONE``."""
        return (self.child != 0) & (self.hollow | self._lossy_tree(self.mask))

    def brick_of(self, slot_of, mask: int):
        """A ``brick_of(level, z, y, x)`` for :func:`.spatial_index.build_index`: atlas slot
        (``slot_of(keys)``) for stored bricks, 0 for constant ones, ``NONE`` for empty nodes."""
        def brick_of(level, z, y, x):
            keys = pack_keys(level, z, y, x)
            needs, empty, hollow = self.classify(keys, mask)
            return self._brick_values(keys, self.table.flat(keys)[0], needs, empty | hollow,
                                      slot_of)
        return brick_of

    def index_bricks(self, slot_of) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(slot, offset, scale)`` of every node of the tree after the last step: what
        :meth:`brick_of` gives for ``self.keys`` under the step's mask (its slow reference), from
        the classification the step carried over by key instead of classifying every node
        again."""
        return self._brick_values(self.keys, self._flat(), self.needs, self.empty | self.hollow,
                                  slot_of)

    def _brick_values(self, keys, flat, needs, skip, slot_of):
        """``(slot, offset, scale)`` of nodes that need a brick (``slot_of`` is asked for these
        alone) or are skipped (drawn as nothing, blended as no parent: ``NONE``, 0, 0)."""
        slot = np.where(skip, NONE, 0).astype(np.uint32)
        slot[needs] = slot_of(keys[needs])
        if (slot[needs] == NONE).any():
            raise RuntimeError("cut holds a node whose brick is not resident (a bug)")
        const = ~skip & (self.table.flags[flat] == CONSTANT)
        offset = np.where(skip, 0.0, self.table.offset[flat]).astype(np.float32)
        scale = np.where(skip | const, 0.0, self.table.scale[flat]).astype(np.float32)
        return slot, offset, scale

    # -- one frame ------------------------------------------------------------------------
    def step(self, views, mask: int, visible, resident, *, capacity: int) -> StepResult:
        """Advance the cut by one frame.

        Parameters
        ----------
        views : list of :class:`View`; the finest need of any of them wins.
        mask : transfer-function bin mask (:func:`.tf_emptiness.tf_mask`).
        visible : bool per node of the current tree (``self.keys``, the index the last frame was
            rendered with), pulled up; a hollow leaf counts as visible where a ray reached it
            (:func:`.visibility.marked`); ``None``: unknown, every node counts as visible.
        resident : ``resident(keys) -> bool array``: which bricks are in the cache now.
        capacity : bricks the cache holds; requests are limited to what fits beside the cut.
        """
        if not views:
            raise LfsimError("the working set needs at least one view")
        keys = self.keys
        visible = np.ones(len(keys), bool) if visible is None else np.array(visible, bool)
        if len(visible) != len(keys):
            raise LfsimError(f"visibility has {len(visible)} nodes, the cut {len(keys)}")
        lod = self._lod_key(views)
        last_seen = self._seen.copy()
        last_seen[visible] = self.frame
        inner_before = len(self.inner)
        needs, empty, hollow, need_idx, kids_nonempty, nonempty_leaves = self._of_mask(mask)

        # -- holes: needed bricks that are not resident (e.g. after a TF change) ------------------
        missing = need_idx[~resident(keys[need_idx])]
        missing = missing[missing != 0]                      # the working set keeps the root
        if len(missing):
            self._remove_subtrees(parent_of(keys[missing]))
            inner = _member(self.inner, keys)                # per node: (still) inner
            in_tree = _member(self.inner, parent_of(keys))
            in_tree[0] = True
            is_leaf = in_tree & ~inner
            inner_idx = np.flatnonzero(in_tree & inner)
            kids_idx = self.child[inner_idx].astype(np.int64)[:, None] + np.arange(8)
            all_leaves = is_leaf[kids_idx].all(axis=1)
            leafy, kids_nonempty = inner_idx[all_leaves], (~empty[kids_idx[all_leaves]]).any(axis=1)
            nonempty_leaves = np.flatnonzero(is_leaf & ~empty & (unpack_keys(keys)[0] > 0))
        else:
            inner, leafy = self.child != 0, self._shape()[0]

        # -- coarsen: inner nodes with leaf children that nobody needs --------------------------
        # children that are all empty are not hidden, they are nothing: coarsening would bring
        # back the parent's (coarser, non-empty) data and split it again next frame
        # Hidden subtrees are coarsened only under cache pressure: a parent whose blurred data
        # is visible while its children's is not would otherwise split and merge forever.
        pressure = len(need_idx) > PRESSURE * capacity
        hidden = kids_nonempty & pressure & \
            (self.frame - last_seen[leafy] >= self.invisible_frames)
        # firm nodes are not coarsened: their children are needed at any distance, and a
        # hidden one would split again next frame (inheriting its lossy parent's visibility)
        firm, inherit = self._firm(hollow, mask)
        c_leafy = _at_least_one(self._lod(leafy, views, lod)[0], firm[leafy])
        drop = leafy[(c_leafy <= 0) | (hidden & ~firm[leafy])]
        inner[drop] = False

        # -- refine: visible, too coarse, TF-non-empty leaves whose children are resident --------
        cand = nonempty_leaves[visible[nonempty_leaves] | inherit[nonempty_leaves]]
        if len(drop) or len(missing):                        # leaves whose parent is gone
            cand = cand[(cand == 0) | inner[np.where(cand == 0, 0, self.parent[cand])]]
        c, dist = self._lod(cand, views, lod)
        c = _at_least_one(c, firm[cand])
        cand, c, dist = cand[c > 0], c[c > 0], dist[c > 0]
        kids = children_of(keys[cand])                                     # (n, 8)
        kid_needs = self.needs_data(kids.ravel(), mask)[0].reshape(kids.shape)
        kid_res = np.zeros_like(kid_needs)
        kid_res[kid_needs] = resident(kids[kid_needs])
        ready = (kid_res == kid_needs).all(axis=1)
        split = int(ready.sum())

        # -- the new tree (unchanged: keep the layout and everything derived from it) ------------
        if len(missing) or len(drop) or split:
            old_order, old_lossy = self._order(), self._memo_lossy
            self.inner = np.sort(np.concatenate([keys[inner], keys[cand[ready]]]))
            self._build()
            old, kept = find_keys(keys, self.keys, order=old_order)        # node in the old tree
            self._seen = np.where(kept, last_seen[old], self.frame + 1)    # new: seen "now"
            visible = kept & visible[old]
            needs, empty, hollow = needs[old], empty[old], hollow[old]     # per key: carried,
            new = np.flatnonzero(~kept)                                    # but for new nodes
            needs[new], empty[new], hollow[new] = self.classify(self.keys[new], mask)
            self._of_mask(mask, (needs, empty, hollow))
            self._carry_lossy(old_lossy, mask, old, kept, new)
        else:
            self._seen = last_seen
        self.frame += 1
        self.needs, self.empty, self.hollow, self.mask = needs, empty, hollow, mask
        room = capacity - 1 - int(needs.sum())                                  # 1: the root's

        # -- requests: missing children of the waiting leaves, most urgent first, as fit ---------
        wait = ~ready
        kids, kid_needs, kid_res = kids[wait], kid_needs[wait], kid_res[wait]
        prio = (PRIORITY_VISIBLE + np.floor(np.minimum(c[wait], 100.0))
                + 0.999 * (1.0 - dist[wait] / (np.max(dist[wait], initial=0.0) + 1e-30)))
        order = np.argsort(-prio, kind="stable")
        sel = order[np.cumsum(kid_needs[order].sum(axis=1)) <= max(room, 0)]
        todo = kid_needs[sel] & ~kid_res[sel]
        return StepResult(
            split=split, coarsened=inner_before + split - len(self.inner), holes=len(missing),
            requests=kids[sel][todo], priority=np.broadcast_to(prio[sel][:, None], todo.shape)[todo],
            keep=kids[sel][kid_res[sel]], visible=visible)

    def _coarseness(self, keys, views) -> tuple[np.ndarray, np.ndarray]:
        return coarseness(keys, self.table, self.geometry, views,
                          voxels_per_pixel=self.voxels_per_pixel, lod_bias=self.lod_bias)

    def _remove_subtrees(self, tops: np.ndarray) -> None:
        """Make the nodes ``tops`` leaves: drop them and every inner node below them."""
        tops = np.unique(np.asarray(tops, np.uint32))
        inner = self.inner
        drop = _member(tops, inner)
        anc = inner.copy()
        for _ in range(self.table.levels):
            anc = parent_of(anc)
            drop |= _member(tops, anc)
        self.inner = inner[~drop]


def _at_least_one(c: np.ndarray, firm: np.ndarray) -> np.ndarray:
    """Coarseness ``c`` with the ``firm`` nodes at least one level too coarse."""
    return np.where(firm, np.maximum(c, 1.0), c)


def find_keys(keys: np.ndarray, wanted: np.ndarray, *,
              order: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(index, found)``: where each ``wanted`` key sits in ``keys`` (unique, any order), and
    whether it is there at all (index 0 where not) — to carry per-node data from one tree to
    the next by key. ``order``: ``argsort(keys)`` if at hand."""
    if len(keys) == 0:
        return np.zeros(len(wanted), np.int64), np.zeros(len(wanted), bool)
    order = np.argsort(keys) if order is None else order
    at = order[np.minimum(np.searchsorted(keys[order], wanted), len(keys) - 1)]
    found = keys[at] == wanted
    return np.where(found, at, 0), found


def _member(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """``np.isin(keys, sorted_keys)`` for ascending ``sorted_keys``: a binary search per key
    (no sort or hash of ``keys``, which are mostly the larger array here)."""
    if len(sorted_keys) == 0:
        return np.zeros(np.shape(keys), bool)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return sorted_keys[pos] == keys
