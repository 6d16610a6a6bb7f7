"""Context-preserving probe: a sphere that opens the volume, keeping its contextual edges (SPEC §4).

Sphere of centre ``c`` and radius ``r`` (display metres), axis ``a`` (unit, the direction one looks
along to use it), view direction ``v``. For a sample at ``x`` inside the sphere:

    d   = (x − c)·v                  distance behind the plane through c facing the viewer
    w_d = max(0, 1 − (d / r)²)       quadratic: 1 on that plane, 0 at distance r from it
    w_a = smoothstep(a·v, axis_low, axis_high)        1 looking along a, 0 soon off it
    h   = w_a · smoothstep(i |∇s| / ∇max, g_low, g_high) · (1 − |∇s·v| / |∇s|)^4

``h`` marks contextual edges: important (``i``), strong (``|∇s|``) and seen edge-on (silhouettes,
``∇s ⊥ v``). SPEC §4 writes ``(1 − ∇s·v / |∇s|)^4``; we take the absolute value so that the factor
is in [0, 1] and two-sided like the shading. Front half (``d < 0``): opacity × ``w_d h``,
intensity × ``1 − h``; back half: opacity × ``lerp(h, 1, 1 − w_d)``, intensity ×
``lerp(1 − h, 1, 1 − w_d)``. So the material is transparent where the ray enters the probe and
regains full opacity at its back; looking along the axis the edges stay, dark (silhouette
darkening); looking elsewhere the probe is a plain cut-away.

``gradient_max`` (∇max) is in source units per metre, the record's gradient unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

from ._registry import register
from .base import Enhancer, check, finite, smoothstep, vector3

_TOOL = "probe"


@dataclass(frozen=True)
class Probe(Enhancer):
    """Context-preserving probe (see the module docstring for the formulas).

    centre : (x, y, z) metres. radius : metres (> 0). axis : unit direction.
    axis_low, axis_high : smoothstep of ``a·v`` for ``w_a``, ``-1 ≤ low < high ≤ 1``.
    gradient_max : ∇max, source units per metre (> 0). g_low, g_high : smoothstep edges of
    ``i |∇s| / ∇max``, ``0 ≤ g_low < g_high``.
    """

    needs_gradient = True

    centre: tuple = (0.0, 0.0, 0.0)
    radius: float = 0.25
    axis: tuple = (0.0, 0.0, -1.0)
    axis_low: float = 0.9
    axis_high: float = 0.98
    gradient_max: float = 1.0
    g_low: float = 0.05
    g_high: float = 0.3

    def __post_init__(self):
        object.__setattr__(self, "centre", vector3(_TOOL, "centre", self.centre))
        object.__setattr__(self, "axis", vector3(_TOOL, "axis", self.axis, unit=True))
        check(finite(self.radius) and self.radius > 0, _TOOL, "radius", self.radius, "> 0 metres")
        check(finite(self.axis_low) and finite(self.axis_high)
              and -1 <= self.axis_low < self.axis_high <= 1, _TOOL, "axis_low/axis_high",
              (self.axis_low, self.axis_high), "-1 <= axis_low < axis_high <= 1")
        check(finite(self.gradient_max) and self.gradient_max > 0, _TOOL, "gradient_max",
              self.gradient_max, "> 0 (source units per metre)")
        check(finite(self.g_low) and finite(self.g_high) and 0 <= self.g_low < self.g_high, _TOOL,
              "g_low/g_high", (self.g_low, self.g_high), "0 <= g_low < g_high")

    def step(self, k, record, state, active):
        v = record.direction
        rel = record.position - k.centre
        inside = dr.squared_norm(rel) < k.radius * k.radius
        d = dr.dot(rel, v)
        w_d = dr.maximum(0.0, 1.0 - dr.square(d / k.radius))
        w_a = smoothstep(dr.dot(k.axis, v), k.axis_low, k.axis_high)

        # ---- contextual edges: strong, important, seen edge-on -------------------------------
        g2 = dr.squared_norm(record.gradient)
        g = dr.sqrt(g2)
        strong = smoothstep(record.importance * g / k.gradient_max, k.g_low, k.g_high)
        cos = dr.abs(dr.dot(record.gradient, v)) * dr.rsqrt(dr.select(g2 > 0.0, g2, 1.0))
        edge_on = dr.square(dr.square(1.0 - dr.minimum(cos, 1.0)))
        h = dr.select(g2 > 0.0, w_a * strong * edge_on, 0.0)

        front = d < 0.0
        opacity = dr.select(front, w_d * h, dr.lerp(h, 1.0, 1.0 - w_d))
        intensity = dr.select(front, 1.0 - h, dr.lerp(1.0 - h, 1.0, 1.0 - w_d))
        opacity = dr.select(inside, opacity, 1.0)
        intensity = dr.select(inside, intensity, 1.0)
        record.alpha = record.alpha * opacity
        record.c_alpha = record.c_alpha * (opacity * intensity)
        return record, state


register("probe", Probe)
