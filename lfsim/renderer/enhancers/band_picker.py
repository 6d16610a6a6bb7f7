"""Band picker: one band of the scalar range in focus, the other bands as view-dependent context
(SPEC §4), meant to be composited with MImDA (:class:`~lfsim.renderer.kernel.mimda.MImDA`).

The band is a trapezoid ``(s0 ≤ s1 ≤ s2 ≤ s3)`` in source units, given or taken from the transfer
function (:meth:`BandPicker.bands_of`: the runs of non-zero extinction). With ``b(s)`` the band's
membership (0 outside, 1 on ``[s1, s2]``, linear ramps), ``v`` the view direction and ``a`` the
tool axis (the direction one looks along to use it):

    importance ← b(s)                          inside the band 1, outside 0
    context    = 1 − smoothstep(a·v, axis_low, axis_high)
    opacity    × b + (1 − b) · context

Looking straight along the axis (``a·v ≥ axis_high``) only the band shows; at an angle the other
bands come back as context, and MImDA (γ > 0) lets the band shine through them, since its
importance (1) exceeds theirs (0). The importance bound for MImDA's termination becomes 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import numpy as np

from ...errors import LfsimError
from ._registry import register
from .base import Enhancer, band4, check, finite, scale_opacity, smoothstep, trapezoid, vector3

_TOOL = "band_picker"


@dataclass(frozen=True)
class BandPicker(Enhancer):
    """Band picker (see the module docstring).

    band : ``(s0, s1, s2, s3)`` source units. axis : unit direction (display space).
    axis_low, axis_high : smoothstep of ``a·v``, ``-1 ≤ low < high ≤ 1``.
    """

    band: tuple = (0.4, 0.5, 0.6, 0.7)
    axis: tuple = (0.0, 0.0, -1.0)
    axis_low: float = 0.8
    axis_high: float = 0.95

    def __post_init__(self):
        object.__setattr__(self, "band", band4(_TOOL, "band", self.band))
        object.__setattr__(self, "axis", vector3(_TOOL, "axis", self.axis, unit=True))
        check(finite(self.axis_low) and finite(self.axis_high)
              and -1 <= self.axis_low < self.axis_high <= 1, _TOOL, "axis_low/axis_high",
              (self.axis_low, self.axis_high), "-1 <= axis_low < axis_high <= 1")

    @staticmethod
    def bands_of(tf, value_range) -> list[tuple[float, float, float, float]]:
        """The bands of ``tf`` (runs of extinction > 0) as trapezoids in source units over
        ``value_range = (lo, hi)``: the last zero before, first and last non-zero, first zero
        after (the axis ends where a run touches them)."""
        lo, hi = (float(v) for v in value_range)
        pts = np.array(tf.extinction, np.float64)
        u, tau = pts[:, 0], pts[:, 1]
        bands, j, n = [], 0, len(u)
        while j < n:
            if tau[j] <= 0:
                j += 1
                continue
            start = j
            while j < n and tau[j] > 0:
                j += 1
            # beyond the first / last control point the extinction keeps its end value
            s0, s1 = (u[start - 1], u[start]) if start > 0 else (0.0, 0.0)
            s2, s3 = (u[j - 1], u[j]) if j < n else (1.0, 1.0)
            bands.append(tuple(lo + (hi - lo) * float(x) for x in (s0, s1, s2, s3)))
        if not bands:
            raise LfsimError(f"transfer function {tf.name!r} has no band of non-zero extinction")
        return bands

    def max_importance(self, bound):
        return 1.0

    def step(self, k, record, state, active):
        b = trapezoid(record.scalar, k.band)
        context = 1.0 - smoothstep(dr.dot(k.axis, record.direction), k.axis_low, k.axis_high)
        record.importance = b
        return scale_opacity(record, b + (1.0 - b) * context), state



register("band_picker", BandPicker)
