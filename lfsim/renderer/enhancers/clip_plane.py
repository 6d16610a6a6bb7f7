"""Clip plane with view-dependent context (SPEC §4).

Signed distance ``d = n·(x − point)`` (metres, display space), ``v`` the view direction:

- ``d > 0`` (the side the normal points to): opacity × ``m = smoothstep(1 − max(0, −n·v), f_l,
  f_h)``. Facing the viewer (``n·v = −1``) ``m = 0``: what is in front of the plane is removed; as
  the view turns parallel to the plane (``n·v → 0``) ``m → 1`` and the context returns. Seen from
  behind (``n·v > 0``) nothing is removed.
- ``−thickness < d ≤ 0``: with ``w = 1 + d / thickness`` (0 at ``−thickness``, 1 on the plane)
  opacity goes from the segment's ``α`` to ``α_cut = min(1, cut_gain · α)`` and the material from
  the original to ambient + emission only (``ambient = 1``, no diffuse or specular), so the cut
  tissue shows flat and bright. ``thickness = 0`` turns this off.
- Further behind: unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

from ..._params import number
from ..kernel.shading import Material
from ._registry import register
from .base import Enhancer, check, finite, scale_opacity, smoothstep, vector3

_TOOL = "clip_plane"


@dataclass(frozen=True)
class ClipPlane(Enhancer):
    """A clip plane through ``point`` with unit ``normal`` (display space, metres).

    f_low, f_high : smoothstep edges of the context, ``0 ≤ f_low < f_high ≤ 1``.
    thickness : metres of the emphasised cut layer behind the plane (≥ 0).
    cut_gain : opacity gain at the cut (≥ 1).
    """

    normal: tuple = (0.0, 0.0, 1.0)
    point: tuple = (0.0, 0.0, 0.0)
    f_low: float = 0.3
    f_high: float = 0.9
    thickness: float = 0.0
    cut_gain: float = 20.0

    def __post_init__(self):
        object.__setattr__(self, "normal", vector3(_TOOL, "normal", self.normal, unit=True))
        object.__setattr__(self, "point", vector3(_TOOL, "point", self.point))
        check(finite(self.f_low) and finite(self.f_high) and 0 <= self.f_low < self.f_high <= 1,
              _TOOL, "f_low/f_high", (self.f_low, self.f_high), "0 <= f_low < f_high <= 1")
        number(self.thickness, f"{_TOOL}: thickness", lo=0, unit="metres")
        number(self.cut_gain, f"{_TOOL}: cut_gain", lo=1)

    def step(self, k, record, state, active):
        d = dr.dot(k.normal, record.position - k.point)
        facing = dr.maximum(0.0, -dr.dot(k.normal, record.direction))
        removed = smoothstep(1.0 - facing, k.f_low, k.f_high)
        record = scale_opacity(record, dr.select(d > 0.0, removed, 1.0))

        # ---- the emphasised cut layer just behind the plane ---------------------------------
        w = dr.select((d <= 0.0) & (d > -k.thickness),
                      1.0 + d / dr.maximum(k.thickness, 1e-30), 0.0)
        a = record.alpha
        a_cut = dr.minimum(a * k.cut_gain, 1.0)
        a_new = dr.lerp(a, a_cut, w)
        record.c_alpha = record.c_alpha * dr.select(a > 0.0, a_new / dr.select(a > 0.0, a, 1.0), 0.0)
        record.alpha = a_new
        mat = record.material
        record.material = Material(ambient=dr.lerp(mat.ambient, 1.0, w),
                                   diffuse=dr.lerp(mat.diffuse, 0.0, w),
                                   specular=dr.lerp(mat.specular, 0.0, w),
                                   shininess=mat.shininess)
        return record, state


register("clip_plane", ClipPlane)
