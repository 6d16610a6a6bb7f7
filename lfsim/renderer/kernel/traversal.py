"""Walking rays through the leaves of the in-core octree cut (SPEC §5 "Stackless traversal").

The walker knows the tree and nothing about optics: it visits, along each ray, the leaves of the
cut in order and hands every one to a *per-leaf integrator* (the ray caster's sampling, shading
and compositing, :mod:`.raycaster`) inside one ``dr.while_loop``. Two walks visit the same leaves:

``'stackless'``
    descend from the root to the leaf holding the entry point once; at every leaf exit follow the
    exit face's neighbour pointer (the deepest tree node across that face) and descend from there
    to the leaf holding the exit point.
``'kd_restart'``
    re-descend from the root at every leaf exit (no neighbour pointers): the baseline the seed
    compared against.

Coordinates: level-0 voxel units ``(x, y, z)``, the volume spans ``[0, shape]``; ``t`` is the
distance along the unit voxel-space direction (level-0 voxels), not metres.

Ties. An exit point lies on a face, often exactly on a child boundary of the node across it; the
descent therefore looks at the exit point nudged a hair (``_NUDGE`` × the root size) along the ray
in every axis, which selects the leaf the ray actually enters. A ray grazing an edge within that
hair may enter a leaf it only touches (a zero-length visit) — harmless: samples up to two voxels
outside a brick still read its apron.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr
import numpy as np

from ...backend import module_of
from ...errors import LfsimError
from ..octree.keys import unpack_keys
from ..octree.spatial_index import NONE, SpatialIndex

MODES = ("stackless", "kd_restart")
_NUDGE = 1e-5          # of the root box edge: tie-break towards the leaf the ray enters
_TINY_DIR = 1e-20      # replaces zero direction components (no 0 · ∞)


# =============================================================================================
# Rays in voxel space
# =============================================================================================
@dataclass
class VoxelRay:
    """A world ray mapped into level-0 voxel space and clipped to the volume (one per lane).

    origin, direction : Array3f voxel coordinates / unit voxel-space direction.
    inv_dir : Array3f ``1 / direction`` (zero components replaced by ±1e-20).
    t_near, t_far : Float, the clipped extent (voxel units; ``t_far <= t_near``: misses).
    metres : Float, world metres per unit of ``t``.
    world_origin, world_direction : Array3f, the ray as given (metres, unit).
    """

    origin: Any
    direction: Any
    inv_dir: Any
    t_near: Any
    t_far: Any
    metres: Any
    world_origin: Any
    world_direction: Any

    @property
    def hits(self):
        return self.t_far > self.t_near

    def at(self, t):
        return dr.fma(self.direction, t, self.origin)


def affine_coefficients(m, matrix: np.ndarray) -> tuple:
    """The top 3 × 4 of a 4 × 4 affine as 12 opaque Floats (row major): changing the matrix
    (moving the model) reuses the kernel."""
    a = np.asarray(matrix, np.float64)[:3, :4]
    return tuple(dr.opaque(m.Float, float(v)) for v in a.ravel())


def apply_affine(coef, p, translate: bool = True):
    """``A p (+ b)`` for the 12 coefficients of :func:`affine_coefficients`."""
    rows = [coef[4 * r] * p.x + coef[4 * r + 1] * p.y + coef[4 * r + 2] * p.z
            + (coef[4 * r + 3] if translate else 0.0) for r in range(3)]
    return type(p)(*rows)


def voxel_rays(rays, world_to_voxel: tuple, shape_xyz: tuple, t_max=None) -> VoxelRay:
    """Map world rays into voxel space and clip them to the box ``[0, shape]`` and to ``t_max``.

    Parameters
    ----------
    rays : :class:`~lfsim.renderer.rays.Rays` (metres, unit directions).
    world_to_voxel : 12 opaque coefficients (:func:`affine_coefficients`).
    shape_xyz : three opaque Floats, the volume's size in level-0 voxels.
    t_max : optional Float per lane, world metres along the ray beyond which nothing is seen.
    """
    m = module_of(rays.direction.x)
    o = apply_affine(world_to_voxel, m.Array3f(rays.origin))
    dv = apply_affine(world_to_voxel, m.Array3f(rays.direction), translate=False)
    length = dr.norm(dv)                                  # voxel units per metre
    d = dv / length
    d = dr.select(dr.abs(d) < _TINY_DIR, dr.copysign(_TINY_DIR, d), d)
    inv = dr.rcp(d)
    lo_t, hi_t = (m.Array3f(0.0) - o) * inv, (m.Array3f(*shape_xyz) - o) * inv
    t_near = dr.maximum(dr.max(dr.minimum(lo_t, hi_t)), 0.0)
    t_far = dr.min(dr.maximum(lo_t, hi_t))
    if t_max is not None:
        if isinstance(t_max, (int, float)):
            t_max = dr.opaque(m.Float, float(t_max))     # a number must not become a literal
        t_far = dr.minimum(t_far, m.Float(t_max) * length)
    return VoxelRay(origin=o, direction=d, inv_dir=inv, t_near=t_near, t_far=t_far,
                    metres=dr.rcp(length), world_origin=m.Array3f(rays.origin),
                    world_direction=m.Array3f(rays.direction))


# =============================================================================================
# The walker
# =============================================================================================
@dataclass
class Leaf:
    """The leaf a lane is in, as the integrator sees it.

    node : UInt32 index node. level : UInt32 octree level. lo : Array3f box corner (level-0
    voxels); size : Float box edge. slot : UInt32 atlas slot (NONE: empty, skip it).
    t_in, t_out : Float, the ray's extent in the leaf (clipped to the ray's ``t_far``).
    alive : Bool, the walk has not left the volume. entered : Bool, the lane has not stepped in
    this leaf yet (its first step takes the entry sample).
    """

    node: Any
    level: Any
    lo: Any
    size: Any
    slot: Any
    t_in: Any
    t_out: Any
    face: Any
    alive: Any
    entered: Any

    @property
    def empty(self):
        return self.slot == NONE


@dataclass
class LeafTrace:
    """Debug record of the leaves visited by the first ``rays`` lanes (``capacity`` each):
    ``node`` (UInt32, NONE-padded), ``t_in``, ``t_out`` (Float) at ``lane · capacity + k``."""

    node: Any
    t_in: Any
    t_out: Any
    rays: int
    capacity: int

    def numpy(self) -> list[list[tuple[int, float, float]]]:
        """Per traced lane, the visited leaves ``(node, t_in, t_out)`` in order."""
        n = np.asarray(self.node).reshape(self.rays, self.capacity)
        a = np.asarray(self.t_in).reshape(self.rays, self.capacity)
        b = np.asarray(self.t_out).reshape(self.rays, self.capacity)
        return [[(int(n[r, k]), float(a[r, k]), float(b[r, k])) for k in range(self.capacity)
                 if n[r, k] != NONE] for r in range(self.rays)]


class OctreeWalker:
    """Visits the leaves of ``index`` along rays; see the module docstring for ``mode``.

    ``trace=(rays, capacity)`` records the leaf sequence of the first ``rays`` lanes (tests).
    """

    def __init__(self, index: SpatialIndex, mode: str = "stackless", *, trace=None):
        if mode not in MODES:
            raise LfsimError(f"traversal {mode!r} is not one of {', '.join(MODES)}")
        self.index, self.mode = index, mode
        self.m = module_of(index.key)
        self.root_size = float(index.brick * 2 ** (index.levels - 1))
        self.trace = None
        if trace is not None:
            rays, cap = (int(v) for v in trace)
            m = self.m
            self.trace = LeafTrace(dr.full(m.UInt32, NONE, rays * cap), dr.zeros(m.Float, rays * cap),
                                   dr.zeros(m.Float, rays * cap), rays, cap)
            dr.make_opaque(self.trace.node, self.trace.t_in, self.trace.t_out)  # scatter targets

    def __repr__(self) -> str:
        return f"OctreeWalker(mode={self.mode!r}, levels={self.index.levels}, brick={self.index.brick})"

    # -- the loop ---------------------------------------------------------------------------
    def walk(self, ray: VoxelRay, integrator, state):
        """Run ``integrator`` over the leaves along ``ray``; returns ``(state, leaves)``, its final
        state and the number of leaves each lane visited (UInt32).

        The integrator (duck-typed) provides ``step(state, ray, leaf, active) -> state`` (one unit
        of work in ``leaf``: a sample, or skipping an empty leaf), ``leaf_done(state, leaf) ->
        Bool`` and ``terminated(state) -> Bool`` (early ray termination). One ``dr.while_loop``.
        """
        m = self.m
        leaf = self.first(ray)
        lane = dr.arange(m.UInt32, dr.width(ray.t_near))
        leaves = dr.select(leaf.alive, m.UInt32(1), m.UInt32(0))
        self._record(leaf, leaf.alive, lane, m.UInt32(0))

        def cond(leaf, state, leaves):
            return leaf.alive & ~integrator.terminated(state)

        def body(leaf, state, leaves):
            return self.advance(ray, leaf, state, leaves, lane, integrator)

        leaf, state, leaves = dr.while_loop(state=(leaf, state, leaves), cond=cond, body=body,
                                            labels=("leaf", "state", "leaves"), label="octree_walk")
        return state, leaves

    def advance(self, ray: VoxelRay, leaf: Leaf, state, leaves, lane, integrator):
        """One loop iteration: move to the next leaf where the current one is done, then let the
        integrator take one step in the (new) leaf. Returns ``(leaf, state, leaves)``."""
        move = integrator.leaf_done(state, leaf)
        leaf = self.next(ray, leaf, move)
        entered = move & leaf.alive
        self._record(leaf, entered, lane, leaves)
        leaves = dr.select(entered, leaves + 1, leaves)
        state = integrator.step(state, ray, leaf, leaf.alive)
        leaf.entered = self.m.Bool(False)               # the leaf has had its first step
        return leaf, state, leaves

    def first(self, ray: VoxelRay) -> Leaf:
        """The leaf holding each ray's entry point."""
        m = self.m
        root = dr.zeros(m.UInt32, dr.width(ray.t_near))
        return self._enter(ray, root, ray.t_near, ray.hits)

    def next(self, ray: VoxelRay, leaf: Leaf, move) -> Leaf:
        """Lanes in ``move`` go on to the next leaf along the ray (or leave: ``alive`` false)."""
        m = self.m
        if self.mode == "stackless":
            start = dr.gather(m.UInt32, self.index.neighbour, 6 * leaf.node + leaf.face, move)
        else:
            start = dr.zeros(m.UInt32, dr.width(leaf.node))
        go = move & (leaf.t_out < ray.t_far) & (start != NONE)
        new = self._enter(ray, dr.select(go, start, 0), leaf.t_out, go)
        new.alive = dr.select(move, go, leaf.alive)
        new.entered = move | leaf.entered
        for name in ("node", "level", "lo", "size", "slot", "t_in", "t_out", "face"):
            setattr(new, name, dr.select(go, getattr(new, name), getattr(leaf, name)))
        return new

    # -- descent and exit ---------------------------------------------------------------------
    def _enter(self, ray: VoxelRay, start, t, active) -> Leaf:
        """Descend from node ``start`` to the leaf holding ``ray.at(t)``; its exit and face."""
        m, idx = self.m, self.index
        node, level, lo, size = self._box(start)
        p = ray.at(t) + dr.copysign(_NUDGE * self.root_size, ray.direction)
        child = dr.gather(m.UInt32, idx.child, node, active)

        def cond(node, child, level, lo, size):
            return active & (child != 0)

        def body(node, child, level, lo, size):
            half = size * 0.5
            upper = p >= lo + half                      # which octant holds p
            octant = (dr.select(upper.x, 1, 0) + dr.select(upper.y, 2, 0)
                      + dr.select(upper.z, 4, 0))
            node = child + m.UInt32(octant)
            lo = lo + dr.select(upper, half, 0.0)
            child = dr.gather(m.UInt32, idx.child, node, active)
            return node, child, level - 1, lo, half

        node, child, level, lo, size = dr.while_loop(
            state=(node, child, level, lo, size), cond=cond, body=body, label="descend")
        t_out, face = self._exit(ray, lo, size)
        slot = dr.gather(m.UInt32, idx.slot, node, active)
        return Leaf(node=node, level=level, lo=lo, size=size, slot=slot, t_in=m.Float(t),
                    t_out=dr.maximum(dr.minimum(t_out, ray.t_far), t), face=face,
                    alive=m.Bool(active), entered=m.Bool(True))

    def _box(self, node):
        """Level, box corner and edge (level-0 voxels) of ``node`` from its key."""
        m, idx = self.m, self.index
        key = dr.gather(m.UInt32, idx.key, node)
        level, z, y, x = unpack_keys(key)
        size = m.Float(m.UInt32(idx.brick) << level)
        lo = m.Array3f(m.Float(x), m.Float(y), m.Float(z)) * size
        return node, level, lo, size

    @staticmethod
    def _exit(ray: VoxelRay, lo, size):
        """Distance to the exit of the box and its face (0..5: -x, +x, -y, +y, -z, +z)."""
        m = module_of(ray.t_near)
        positive = ray.direction >= 0.0
        far = dr.select(positive, lo + size, lo)
        t = (far - ray.origin) * ray.inv_dir
        face = [dr.select(positive[a], m.UInt32(2 * a + 1), m.UInt32(2 * a)) for a in range(3)]
        x_min = (t.x <= t.y) & (t.x <= t.z)
        return dr.min(t), dr.select(x_min, face[0], dr.select(t.y <= t.z, face[1], face[2]))

    # -- debug trace ----------------------------------------------------------------------------
    def _record(self, leaf: Leaf, mask, lane, k):
        """Write the ``k``-th visited leaf of traced lanes (a scatter: no read inside the loop)."""
        if self.trace is None:
            return
        tr = self.trace
        ok = mask & (lane < tr.rays) & (k < tr.capacity)
        at = lane * tr.capacity + k
        dr.scatter(tr.node, leaf.node, at, ok)
        dr.scatter(tr.t_in, leaf.t_in, at, ok)
        dr.scatter(tr.t_out, leaf.t_out, at, ok)
