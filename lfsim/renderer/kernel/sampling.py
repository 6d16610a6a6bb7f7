"""Sampling the scalar and its gradient in the bricks of the cut (SPEC §3 "Multilevel sampling").

A sample inside a leaf of level ``L`` reads the leaf's brick and, with multilevel sampling on, its
parent's brick (level ``L + 1``), and blends the two by the fractional level of detail
``λ = log2(footprint / voxel_size) + lod_bias``: the parent's weight is ``clamp(λ − L, 0, 1)``
(quadrilinear filtering — trilinear in each level, linear across levels), so a border between
leaves of different levels does not show as a step. A missing or empty parent gets weight 0.

The level of detail is the cut's: ``λ = log2(footprint / (voxel_size · voxels_per_pixel)) +
lod_bias`` (:func:`lfsim.display_model.resolution.level_of_detail`), and the cut refines a leaf
until its level ``L ≤ λ`` at the leaf's nearest point (:mod:`.cut`). So the sampled level,
``L + clamp(λ − L, 0, 1) = min(λ, L + 1)`` for ``λ ≥ L``, falls with ``λ`` everywhere: a larger
``voxels_per_pixel`` or a more negative ``lod_bias`` sharpens monotonically, down to level 0. (It
once took ``voxels_per_pixel`` for the cut only: the cut refined one level deeper at 2, and the
blend, seeing ``λ − L ≥ 1``, drew the parent, i.e. the same level as before at three times the
bricks; a negative ``lod_bias`` reached the blend only, whose leaves were already at ``floor(λ)``.)

Gradients are central differences at the sampled level with ``h`` = one voxel of that level,
expressed per level-0 voxel so the two levels blend in the same units.

Brick coordinates: level-0 voxel ``p`` lies at level-``L`` voxel ``p / 2^L``; node ``(L, z, y, x)``
holds level-``L`` voxels ``[x B, (x + 1) B)`` at padded-brick coordinates ``+ a`` (the apron), so
``p_pad = p / 2^L − (x B − a)``. Values: ``offset + code · scale`` with the atlas's code in
[0, 255].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import drjit as dr

from ..octree.atlas import BrickAtlas, GradientAtlas
from ..octree.keys import unpack_keys
from ..octree.spatial_index import NONE, SpatialIndex
from .traversal import VoxelRay, module_of


@dataclass
class Brick:
    """Where one node's brick is and how to decode it (per lane).

    where : the atlas's handle of the brick's slot (:meth:`~.atlas.BrickAtlas.locate`; the zero
    slot's for a missing brick); valid : Bool.
    inv_size : Float ``2^-L``; origin : Array3f ``x B − a`` per axis (level-``L`` voxels);
    offset, scale : Float dequantisation (source units).
    """

    where: Any
    valid: Any
    inv_size: Any
    origin: Any
    offset: Any
    scale: Any


@dataclass
class BrickCodes:
    """The part of a node's :class:`Brick` read from the index (per lane): ``where`` (the atlas's
    handle of its slot, the zero slot's where not ``valid``), ``valid``, ``offset``, ``scale``.
    The ray caster gathers it once per leaf, at the leaf's entry, and rebuilds the rest (the
    brick's origin and voxel size) from the leaf's box."""

    where: Any
    valid: Any
    offset: Any
    scale: Any


class BrickSampler:
    """Trilinear value and central-difference gradient in the brick of one node."""

    def __init__(self, index: SpatialIndex, atlas: BrickAtlas):
        self.index, self.atlas = index, atlas
        self.m = module_of(index.key)

    def brick(self, node, active) -> Brick:
        """The brick of ``node`` (UInt32; NONE allowed: invalid)."""
        m, idx = self.m, self.index
        ok = active & (node != NONE)
        key = dr.gather(m.UInt32, idx.key, node, ok)
        slot = dr.gather(m.UInt32, idx.slot, node, ok)
        valid = ok & (slot != NONE)
        level, z, y, x = unpack_keys(key)
        corner = m.Array3f(m.Float(x), m.Float(y), m.Float(z))
        return Brick(where=self.atlas.locate(dr.select(valid, slot, 0)), valid=valid,
                     inv_size=dr.rcp(m.Float(m.UInt32(1) << level)),
                     origin=corner * float(idx.brick) - float(idx.apron),
                     offset=dr.gather(m.Float, idx.offset, node, valid),
                     scale=dr.gather(m.Float, idx.scale, node, valid))

    def codes(self, node, active) -> BrickCodes:
        """The index entries of ``node``'s brick (UInt32; NONE allowed: invalid)."""
        m, idx = self.m, self.index
        ok = active & (node != NONE)
        slot = dr.gather(m.UInt32, idx.slot, node, ok)
        valid = ok & (slot != NONE)
        return BrickCodes(where=self.atlas.locate(dr.select(valid, slot, 0)), valid=valid,
                          offset=dr.gather(m.Float, idx.offset, node, valid),
                          scale=dr.gather(m.Float, idx.scale, node, valid))

    def in_box(self, codes: BrickCodes, level, lo) -> Brick:
        """The :class:`Brick` of a node of ``level`` whose box starts at level-0 voxel ``lo``."""
        inv_size = dr.rcp(self.m.Float(self.m.UInt32(1) << level))
        return Brick(where=codes.where, valid=codes.valid, inv_size=inv_size,
                     origin=lo * inv_size - float(self.index.apron),     # = corner · B − a
                     offset=codes.offset, scale=codes.scale)

    def value(self, b: Brick, p):
        """Scalar (source units) at level-0 voxel position ``p`` (Array3f)."""
        code = self.atlas.sample_at(b.where, dr.fma(p, b.inv_size, -b.origin))
        return dr.fma(code, b.scale, b.offset)

    def gradient(self, b: Brick, p):
        """∇s (source units per level-0 voxel), central differences with h = 1 voxel of the
        brick's level: the atlas's stored differences on a :class:`~.atlas.GradientAtlas` (8
        reads), :meth:`gradient_shared` on a flat array atlas (32), else
        :meth:`gradient_reference` (48)."""
        if type(self.atlas) is GradientAtlas:
            d = self.atlas.gradient_at(b.where, dr.fma(p, b.inv_size, -b.origin))
            return d * (b.scale * b.inv_size)
        if type(self.atlas) is BrickAtlas:
            return self.gradient_shared(b, p)
        return self.gradient_reference(b, p)

    def gradient_shared(self, b: Brick, p):
        """:meth:`gradient_reference` from 32 voxel reads instead of 48 (flat array atlas).

        The six trilinear lookups at ``q ± e_a`` read 8 voxels each, but together only the 32
        voxels of a 4×4×4 block around ``q`` that lie in one of the three 4×2×2 "bars" (the
        2×2×2 core is in all three): with ``i = ⌊q − ½⌋`` and ``f = q − ½ − i``, the lookup at
        ``q + e_x`` is the trilinear blend with weights ``f`` of the voxels ``i + (1..2, 0..1,
        0..1)``, the one at ``q − e_x`` of ``i + (−1..0, 0..1, 0..1)``, and so on. Each voxel is
        gathered once and the six blends are summed in :meth:`~.atlas.BrickAtlas.sample_at`'s
        order. Equal to the reference up to float rounding of ``f`` (``q ± 1`` is rounded there)
        wherever ``q`` is at least 1.5 voxels inside the padded brick, i.e. everywhere a leaf
        or its parent is sampled with an apron of ≥ 2; nearer the edge the block is clamped
        inside the brick (the reference clamps each lookup instead).
        """
        m, P, data = self.m, self.atlas.padded, self.atlas.data
        q = dr.fma(p, b.inv_size, -b.origin) - 0.5
        i = dr.clip(m.Array3i(dr.floor(q)), 1, P - 3)
        f = dr.clip(q - m.Array3f(i), 0.0, 1.0)
        corner = b.where + m.UInt32(((i.z - 1) * P + (i.y - 1)) * P + (i.x - 1))
        voxels = {}

        def voxel(x, y, z):                    # offsets 0..3 from the block's corner i − 1
            if (x, y, z) not in voxels:
                voxels[x, y, z] = m.Float(dr.gather(m.UInt8, data, corner + (z * P + y) * P + x))
            return voxels[x, y, z]

        def lookup(ox, oy, oz):               # trilinear at q + (ox, oy, oz), ox etc. in −1, 0, 1
            out = m.Float(0)
            for dz in (0, 1):
                wz = f.z if dz else 1.0 - f.z
                for dy in (0, 1):
                    wy = f.y if dy else 1.0 - f.y
                    z, y, x = 1 + oz + dz, 1 + oy + dy, 1 + ox
                    out += wz * wy * dr.lerp(voxel(x, y, z), voxel(x + 1, y, z), f.x)
            return out

        diff = [lookup(*e) - lookup(*(-v for v in e)) for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
        return m.Array3f(*diff) * (0.5 * b.scale * b.inv_size)

    def gradient_reference(self, b: Brick, p):
        """Central differences from six :meth:`~.atlas.BrickAtlas.sample_at` lookups (any
        atlas)."""
        m = self.m
        q = dr.fma(p, b.inv_size, -b.origin)
        axes = (m.Array3f(1, 0, 0), m.Array3f(0, 1, 0), m.Array3f(0, 0, 1))
        diff = [self.atlas.sample_at(b.where, q + e) - self.atlas.sample_at(b.where, q - e)
                for e in axes]
        return m.Array3f(*diff) * (0.5 * b.scale * b.inv_size)


class LevelOfDetail:
    """Fractional level of detail along rays:
    ``λ = log2(footprint / (voxel_size · voxels_per_pixel)) + lod_bias``.

    ``footprint = s0 + slope · depth`` with depth the world distance along the ray (``'ray'``) or
    ``|z_world|`` of the sample (``'screen'``), see :class:`~lfsim.renderer.rays.Footprint`; with
    a vertical part, the smaller of that and ``pitch − (pitch / distance) · z_world``.
    All numbers are opaque: new values reuse the kernel; the depth mode (and whether there is a
    vertical part) selects it. ``voxel_size``: metres, an opaque Float.
    """

    def __init__(self, m, footprint, voxel_size, lod_bias: float,
                 voxels_per_pixel: float = 1.0):
        self.depth = footprint.depth
        self.s0 = dr.opaque(m.Float, float(footprint.s0))
        self.slope = dr.opaque(m.Float, float(footprint.slope))
        # voxel_size is the kernel's placement input (moving the model records nothing new):
        # its log is taken in the kernel, once per lane
        shift = float(lod_bias) - math.log2(float(voxels_per_pixel))
        self.offset = dr.opaque(m.Float, shift) - dr.log2(voxel_size)
        self.vertical = None
        if footprint.vertical is not None:
            pitch, distance = footprint.vertical
            self.vertical = (dr.opaque(m.Float, float(pitch)),
                             dr.opaque(m.Float, float(pitch) / float(distance)))

    def __call__(self, ray: VoxelRay, t):
        metres = t * ray.metres
        if self.depth == "ray":
            return dr.log2(dr.fma(self.slope, metres, self.s0)) + self.offset
        z = dr.fma(ray.world_direction.z, metres, ray.world_origin.z)
        size = dr.fma(self.slope, dr.abs(z), self.s0)
        if self.vertical is not None:
            pitch, k = self.vertical
            size = dr.minimum(size, dr.maximum(dr.fma(-k, z, pitch), 1e-12))
        return dr.log2(size) + self.offset


@dataclass
class ScalarSample:
    """The blended scalar (source units) and gradient (per level-0 voxel; zero if not taken)."""

    value: Any
    gradient: Any


class MultilevelSampler:
    """Samples of a leaf blended with its parent by the fractional level of detail.

    multilevel : off → the leaf alone. gradients : off → no gradient lookups (unshaded kernels).
    """

    def __init__(self, index: SpatialIndex, atlas: BrickAtlas, *, multilevel: bool = True,
                 gradients: bool = True):
        self.bricks = BrickSampler(index, atlas)
        self.index, self.multilevel, self.gradients = index, bool(multilevel), bool(gradients)
        self.m = module_of(index.key)

    def bricks_of(self, node, level, lod, active):
        """(leaf brick, parent brick, parent weight) for a sample at level of detail ``lod``."""
        m = self.m
        leaf = self.bricks.brick(node, active)
        if not self.multilevel:
            return leaf, None, m.Float(0.0)
        parent = self.bricks.brick(dr.gather(m.UInt32, self.index.parent, node, active), active)
        w = dr.clip(lod - m.Float(level), 0.0, 1.0)
        return leaf, parent, dr.select(parent.valid, w, 0.0)

    def leaf_codes(self, node, active):
        """``(leaf codes, parent codes or None)`` of leaf ``node``: gathered once per leaf."""
        leaf = self.bricks.codes(node, active)
        if not self.multilevel:
            return leaf, None
        return leaf, self.bricks.codes(dr.gather(self.m.UInt32, self.index.parent, node, active),
                                       active)

    def bricks_in(self, codes, level, lo, size, lod):
        """:meth:`bricks_of` from the leaf's :meth:`leaf_codes` and its box (``lo``, edge
        ``size``, level-0 voxels): no index reads."""
        m = self.m
        leaf = self.bricks.in_box(codes[0], level, lo)
        if codes[1] is None:
            return leaf, None, m.Float(0.0)
        up = size * 2.0                                 # the parent's box: lo rounded down
        parent = self.bricks.in_box(codes[1], level + 1, dr.floor(lo / up) * up)
        w = dr.clip(lod - m.Float(level), 0.0, 1.0)
        return leaf, parent, dr.select(parent.valid, w, 0.0)

    def value(self, leaf: Brick, parent, w, p):
        s = self.bricks.value(leaf, p)
        if parent is None:
            return s
        return self._blend(s, w, lambda: self.bricks.value(parent, p))

    def gradient(self, leaf: Brick, parent, w, p):
        if not self.gradients:
            return dr.zeros(self.m.Array3f, dr.width(w))
        g = self.bricks.gradient(leaf, p)
        if parent is None:
            return g
        return self._blend(g, w, lambda: self.bricks.gradient(parent, p))

    def level_gradients(self, leaf: Brick, parent, node, active, p):
        """∇s of the leaf's level and of its parent's (per level-0 voxel), unblended, for
        multilevel shading (unsharp masking, exaggerated shading); the parent's is the leaf's
        where the node has no parent brick."""
        fine = self.bricks.gradient(leaf, p)
        if parent is None:
            parent = self.bricks.brick(dr.gather(self.m.UInt32, self.index.parent, node, active),
                                       active)
        return fine, dr.select(parent.valid, self.bricks.gradient(parent, p), fine)

    @staticmethod
    def _blend(fine, w, coarse):
        """``lerp(fine, coarse(), w)``, the parent's lookups only in lanes (packets) with w > 0."""
        return dr.if_stmt(args=(fine, w), cond=w > 0.0,
                          true_fn=lambda f, w: dr.lerp(f, coarse(), w),
                          false_fn=lambda f, w: f)
