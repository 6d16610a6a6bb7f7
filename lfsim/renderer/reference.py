"""Dense in-core reference ray caster: the slow, obvious oracle of :mod:`.raycaster`.

Same optical model as the octree renderer — same world → voxel mapping and clipping, samples at
``t_near + k · step`` level-0 voxels up to ``t_far``, pre-integrated segments (Eq. 2, the same
:class:`~.preintegration.PreintegratedTF`), gradient by central differences (h = 1 voxel) at the
segment midpoint, Blinn–Phong, front-to-back compositing with early termination — but no octree,
no bricks, no levels: one dense level-0 volume in a flat Dr.Jit array, sampled trilinearly with
edge clamping (what the bricks' aprons reproduce at the volume border).
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from ._device import to_device
from .kernel.compositing import FrontToBack
from .tf.preintegration import PreintegratedTF
from .rays import Rays, VolumeGeometry
from .kernel.shading import Material, blinn_phong, flat_threshold
from .kernel.traversal import affine_coefficients, apply_affine, module_of, voxel_rays


class DenseVolume:
    """A ``(z, y, x)`` float volume on the device with trilinear, edge-clamped lookups at level-0
    voxel positions ``p`` (Array3f ``(x, y, z)``, voxel ``i``'s centre at ``i + 0.5``)."""

    def __init__(self, volume_zyx: np.ndarray, m):
        v = np.asarray(volume_zyx, np.float32)
        if v.ndim != 3 or min(v.shape) < 2:
            raise ValueError(f"reference volume must be 3-D with every side >= 2, got {v.shape}")
        self.m, self.shape_xyz = m, v.shape[::-1]
        self.data = to_device(m.Float, v)

    def value(self, p):
        m = self.m
        n = m.Array3f(*(float(s) for s in self.shape_xyz))
        q = dr.clip(p - 0.5, 0.0, n - 1.0)
        i0 = m.Array3i(dr.minimum(dr.floor(q), n - 2.0))
        f = q - m.Array3f(i0)
        nx, ny = self.shape_xyz[0], self.shape_xyz[1]
        out = m.Float(0)
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    at = m.UInt32(((i0.z + dz) * ny + i0.y + dy) * nx + i0.x + dx)
                    w = (f.x if dx else 1 - f.x) * (f.y if dy else 1 - f.y) * (f.z if dz else 1 - f.z)
                    out += w * dr.gather(m.Float, self.data, at)
        return out

    def gradient(self, p):
        m = self.m
        axes = (m.Array3f(1, 0, 0), m.Array3f(0, 1, 0), m.Array3f(0, 0, 1))
        return m.Array3f(*[0.5 * (self.value(p + e) - self.value(p - e)) for e in axes])


def render_reference(rays: Rays, volume_zyx: np.ndarray, tf: PreintegratedTF,
                     geometry: VolumeGeometry, settings, *, t_max=None):
    """Reference image (Array4f per lane, as :attr:`RenderOutput.rgba`) and samples (UInt32).

    ``volume_zyx`` : level-0 scalars (source units), shape ``geometry.shape_zyx``, or a
    :class:`DenseVolume` already on the device.
    ``settings`` : :class:`~.raycaster.RenderSettings` (``multilevel``, ``lod_bias`` and
    ``traversal`` do not apply).
    """
    m = module_of(rays.direction.x)
    vol = volume_zyx if isinstance(volume_zyx, DenseVolume) else DenseVolume(volume_zyx, m)
    op = lambda v: dr.opaque(m.Float, float(v))  # noqa: E731
    ray = voxel_rays(rays, affine_coefficients(m, geometry.world_to_voxel),
                     tuple(op(v) for v in geometry.shape_xyz), t_max)
    edges = np.linalg.norm(geometry.voxel_to_world[:3, :3], axis=0) * np.array(geometry.shape_xyz)
    per_metre = op(1.0 / edges.max())
    a_t = np.concatenate([np.asarray(geometry.world_to_voxel)[:3, :3].T, np.zeros((3, 1))], 1)
    to_world = tuple(op(v) for v in a_t.ravel())
    material = Material(*(op(getattr(settings, k)) for k in ("ambient", "diffuse", "specular",
                                                             "shininess")))
    flat = flat_threshold(tf.scale, op(geometry.voxel_size))
    light = None if settings.light is None else m.Array3f(
        *(op(c) for c in np.asarray(settings.light) / np.linalg.norm(settings.light)))
    comp = FrontToBack(settings.early_termination)
    n = dr.width(rays.direction)
    dt = op(settings.step)

    def cond(k, t, s_prev, state, samples):
        return (t < ray.t_far) & ~comp.done(state)

    def body(k, t, s_prev, state, samples):
        t_next = dr.minimum(dr.fma(m.Float(k), dt, ray.t_near), ray.t_far)
        d = t_next - t
        s = vol.value(ray.at(t_next))
        c_alpha, alpha, importance, _ = tf.segment(s_prev, s, d * ray.metres * per_metre)
        if settings.shaded:
            grad = apply_affine(to_world, vol.gradient(ray.at(t_next - 0.5 * d)), translate=False)
            view = -ray.world_direction
            c_alpha = blinn_phong(c_alpha, alpha, grad, view if light is None else light, view,
                                  material, flat)
        state = comp.step(state, c_alpha, alpha, importance, m.Bool(True))
        return k + 1, t_next, s, state, samples + 1

    start = (m.UInt32(1) + dr.zeros(m.UInt32, n), m.Float(ray.t_near),
             vol.value(ray.at(ray.t_near)), comp.init(m, n), dr.zeros(m.UInt32, n))
    hit = ray.hits
    k, t, s, state, samples = dr.while_loop(
        state=start, cond=lambda *a: hit & cond(*a), body=body, label="dense_reference")
    background = m.Array3f(*(op(c) for c in settings.background))
    rgba = comp.finish(state, background)
    dr.eval(rgba, samples)
    return rgba, samples
