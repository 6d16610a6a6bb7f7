"""View-dependent layers: a registered layer whose opacity is a function of view direction (SPEC §4).

A layer is a band of the scalar range, a trapezoid ``(s0 ≤ s1 ≤ s2 ≤ s3)`` in source units (the
material registered as one layer: skin, bone, a segmented structure given as a value range). Its
opacity is multiplied by ``f(θ)``, piecewise linear in the angle ``θ`` (degrees, 0–180) between the
view direction ``v`` and the layer's ``axis``, given as control points ``((θ_0, f_0), (θ_1, f_1),
…)`` with increasing angles and ``f ∈ [0, 1]``, constant beyond the first and last point. Samples
partly in the band (ramps) get ``lerp(1, f(θ), b(s))``. Several layers: several enhancers in the
chain (each is a plain value; the number of control points is part of the kernel).

Example: ``ViewLayer(band=skin, axis=(0, 0, -1), opacity=((0, 0), (30, 0), (60, 1)))`` — the skin
disappears while one looks at the face within 30°, and is back from 60° on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import drjit as dr

from ._registry import register
from .base import Enhancer, band4, check, finite, scale_opacity, trapezoid, vector3

_TOOL = "view_layer"


@dataclass(frozen=True)
class ViewLayer(Enhancer):
    """One view-dependent layer (see the module docstring).

    band : ``(s0, s1, s2, s3)`` source units. axis : unit direction (display space).
    opacity : ``((angle_deg, factor), ...)`` — at least one point, angles increasing in
    [0, 180], factors in [0, 1].
    """

    band: tuple = (0.4, 0.5, 0.6, 0.7)
    axis: tuple = (0.0, 0.0, -1.0)
    opacity: tuple = ((0.0, 0.0), (90.0, 1.0))

    def __post_init__(self):
        object.__setattr__(self, "band", band4(_TOOL, "band", self.band))
        object.__setattr__(self, "axis", vector3(_TOOL, "axis", self.axis, unit=True))
        pts = self.opacity
        ok = (isinstance(pts, (tuple, list)) and len(pts) >= 1
              and all(isinstance(p, (tuple, list)) and len(p) == 2 and finite(p[0]) and finite(p[1])
                      and 0 <= p[0] <= 180 and 0 <= p[1] <= 1 for p in pts)
              and all(a[0] < b[0] for a, b in zip(pts, pts[1:])))
        check(ok, _TOOL, "opacity", pts, "[[angle_deg, factor], ...] with increasing angles in "
              "[0, 180] and factors in [0, 1]")
        object.__setattr__(self, "opacity", tuple((float(a), float(f)) for a, f in pts))

    def bind(self, m):
        k = super().bind(m)
        # angles as cosines would make the table non-linear; keep θ and take acos in the kernel
        k.opacity = tuple((dr.opaque(m.Float, math.radians(a)), dr.opaque(m.Float, f))
                          for a, f in self.opacity)
        return k

    def step(self, k, record, state, active):
        theta = dr.acos(dr.clip(dr.dot(k.axis, record.direction), -1.0, 1.0))
        f = k.opacity[0][1]
        for (a0, f0), (a1, f1) in zip(k.opacity, k.opacity[1:]):   # telescoping clamped ramps
            f = f + dr.clip((theta - a0) / (a1 - a0), 0.0, 1.0) * (f1 - f0)
        b = trapezoid(record.scalar, k.band)
        return scale_opacity(record, dr.lerp(1.0, f, b)), state


register("view_layer", ViewLayer)
