"""Continuous refraction: Snell's law at every step, and the walker that follows bent rays (SPEC §3).

Bending. After the segment ``i`` (refraction index ``n_i``, the TF's ``n`` pre-integrated over
the segment, Eq. 2) the ray direction ``d`` is refracted at a virtual interface from ``n_{i−1}``
to ``n_i`` whose normal is the normalised gradient ``N = ∇s / |∇s|`` (oriented against ``d``)::

    η = n_{i−1} / n_i,   cos θ_i = −N·d,   k = 1 − η² (1 − cos² θ_i)
    d' = η d + (η cos θ_i − √k) N                      (k ≥ 0)
    d' = d + 2 cos θ_i N                               (k < 0: total internal reflection)

Where ``n`` does not change (``|n_i − n_{i−1}| ≤ 1e-5 n_{i−1}``: a constant ``n`` in the TF comes
out of pre-integration with float32 rounding of that order) or the gradient is flat the direction
is kept bit for bit, so constant ``n`` renders the unrefracted image exactly. Across
parallel layers the discrete rule keeps ``n sin θ`` invariant, as Snell's law does.

Walking a bent ray (the design choice). The octree walker follows a straight ray through each leaf.
A bent ray is a polyline; after every bend :class:`RefractingWalker` re-aims the straight ray from
the current point instead of restarting the walk: the point stays in the same leaf, so only that
leaf's exit distance and face are recomputed (no descent), and the stackless neighbour pointers
take over at the exit as usual. The arc length ``t`` stays continuous (the new origin is the
current point minus ``t`` times the new direction), so the sample grid, the record's ``t`` and the
compositor's state carry on; the volume exit ``t_far`` is recomputed for the new direction. Lanes
whose direction did not change keep their ray exactly. Refracted rays ignore ``t_max`` (SPEC §5:
overlay depth does not clip refracted rays), and the walk is capped at
``16 · (X + Y + Z) / step`` iterations because a ray reflected back and forth could otherwise loop.
For an anisotropic voxel grid the metres per unit of ``t`` change with direction, so the record's
``t`` (metres) is exact only along the current straight piece.
"""

from __future__ import annotations

import drjit as dr

from .traversal import _TINY_DIR, OctreeWalker, VoxelRay, apply_affine, module_of

_SAME_INDEX = 1e-5     # relative |Δn| below which two indices are one (pre-integration rounding)


def refract(direction, gradient, n1, n2, flat_below):
    """Direction after crossing from index ``n1`` to ``n2`` at a surface of normal ``∇s``.

    Parameters
    ----------
    direction : Array3f unit direction of travel (world).
    gradient : Array3f ∇s (world, any positive scale): the surface normal up to sign.
    n1, n2 : Float refraction indices before / after (> 0).
    flat_below : Float, ``|∇s|`` at or below which there is no surface (direction kept).

    Returns
    -------
    (direction, reflected) : the new unit direction (Array3f; ``direction`` itself, bit for bit,
        where ``n1 ≈ n2`` (relative 1e-5) or the gradient is flat) and a Bool, total internal
        reflection.
    """
    g2 = dr.squared_norm(gradient)
    bends = (g2 > flat_below * flat_below) & (dr.abs(n2 - n1) > _SAME_INDEX * n1)
    normal = gradient * dr.rsqrt(dr.select(bends, g2, 1.0))
    c = dr.dot(normal, direction)
    normal = dr.select(c > 0.0, -normal, normal)                  # facing against the ray
    cos_i = dr.abs(c)
    eta = n1 / n2
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    reflected = bends & (k < 0.0)
    through = dr.fma(eta, direction, (eta * cos_i - dr.sqrt(dr.maximum(k, 0.0))) * normal)
    mirror = dr.fma(2.0 * cos_i, normal, direction)
    out = dr.normalize(dr.select(reflected, mirror, through))
    return dr.select(bends, out, direction), reflected


class RefractingWalker(OctreeWalker):
    """The stackless walk of :class:`~.traversal.OctreeWalker` for rays that change direction.

    Parameters
    ----------
    index : the spatial index. world_to_voxel : 12 opaque coefficients of the world → voxel
    affine. shape_xyz : three opaque Floats, the volume in level-0 voxels. step : the sample
    spacing (voxels), for the iteration cap. trace : as for the base class.

    The integrator's state must carry ``t`` (voxel arc length of the last sample) and
    ``direction`` (Array3f world direction to follow next).
    """

    def __init__(self, index, world_to_voxel: tuple, shape_xyz: tuple, *, step: float,
                 trace=None):
        super().__init__(index, "stackless", trace=trace)
        self.world_to_voxel, self.shape_xyz = world_to_voxel, shape_xyz
        self.cap = int(16 * sum(index.shape_xyz) / float(step)) + 64

    def __repr__(self) -> str:
        return f"RefractingWalker(levels={self.index.levels}, brick={self.index.brick})"

    def walk(self, ray: VoxelRay, integrator, state):
        """As :meth:`OctreeWalker.walk`, with the ray in the loop state, re-aimed after each step."""
        m = self.m
        leaf = self.first(ray)
        lane = dr.arange(m.UInt32, dr.width(ray.t_near))
        leaves = dr.select(leaf.alive, m.UInt32(1), m.UInt32(0))
        self._record(leaf, leaf.alive, lane, m.UInt32(0))
        cap = dr.opaque(m.UInt32, self.cap)

        def cond(ray, leaf, state, leaves, it):
            return leaf.alive & ~integrator.terminated(state) & (it < cap)

        def body(ray, leaf, state, leaves, it):
            leaf, state, leaves = self.advance(ray, leaf, state, leaves, lane, integrator)
            ray, leaf = self.turn(ray, leaf, state.t, state.direction, leaf.alive)
            return ray, leaf, state, leaves, it + 1

        ray, leaf, state, leaves, _ = dr.while_loop(
            state=(ray, leaf, state, leaves, dr.zeros(m.UInt32, dr.width(ray.t_near))),
            cond=cond, body=body, labels=("ray", "leaf", "state", "leaves", "it"),
            label="refracting_walk")
        return state, leaves

    def turn(self, ray: VoxelRay, leaf, t, world_direction, active):
        """Re-aim ``ray`` along ``world_direction`` from its point at ``t``; the leaf's exit
        distance and face follow. Lanes whose direction is unchanged keep everything."""
        m = module_of(t)
        bent = active & dr.any(world_direction != ray.world_direction)
        dv = apply_affine(self.world_to_voxel, world_direction, translate=False)
        length = dr.norm(dv)
        d = dv / length
        d = dr.select(dr.abs(d) < _TINY_DIR, dr.copysign(_TINY_DIR, d), d)
        inv = dr.rcp(d)
        metres = dr.rcp(length)
        p = ray.at(t)
        origin = p - d * t
        here = dr.fma(ray.world_direction, t * ray.metres, ray.world_origin)
        lo_t, hi_t = (m.Array3f(0.0) - origin) * inv, (m.Array3f(*self.shape_xyz) - origin) * inv
        t_far = dr.maximum(dr.min(dr.maximum(lo_t, hi_t)), t)
        new = VoxelRay(origin=origin, direction=d, inv_dir=inv, t_near=ray.t_near, t_far=t_far,
                       metres=metres, world_origin=here - world_direction * (t * metres),
                       world_direction=m.Array3f(world_direction))
        t_out, face = self._exit(new, leaf.lo, leaf.size)
        leaf.t_out = dr.select(bent, dr.maximum(dr.minimum(t_out, t_far), t), leaf.t_out)
        leaf.face = dr.select(bent, face, leaf.face)
        for name in ("origin", "direction", "inv_dir", "t_far", "metres", "world_origin",
                     "world_direction"):
            setattr(new, name, dr.select(bent, getattr(new, name), getattr(ray, name)))
        return new, leaf
