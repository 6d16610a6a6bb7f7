"""Compositing of shaded segments along a ray: a small, replaceable step (SPEC §3, Eq. 3 with γ = 0).

A compositor is an object with

``init(m, n, max_importance=None) -> state``         per-ray state (a PyTree of Dr.Jit arrays);
                                                     ``max_importance``: bound on any segment's
                                                     importance (Float), for MImDA's termination
``step(state, c_alpha, alpha, importance, active) -> state``   one segment, front to back
``done(state) -> Bool``                               early termination: nothing ahead can matter
``finish(state, background) -> Array4f``             the pixel

:class:`FrontToBack` is standard emission–absorption compositing::

    C ← C + (1 − A) c_i α_i,      A ← A + (1 − A) α_i

and stops a ray once ``A ≥ early_termination``. MImDA (SPEC Eq. 3) keeps ``i_max`` in its state and
replaces ``step`` and ``done`` (:mod:`.mimda`); the ray caster only calls these four methods.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Any

import drjit as dr

from ..errors import LfsimError


@dataclass
class CompositeState:
    """Accumulated premultiplied colour ``C`` (Array3f) and opacity ``A`` (Float)."""

    color: Any
    alpha: Any


class FrontToBack:
    """Front-to-back compositing with early ray termination at ``A ≥ early_termination``.

    ``early_termination`` in (0, 1]; 1 never stops early (except at exact saturation). It is
    opaque in the kernel: changing it does not recompile.
    """

    def __init__(self, early_termination: float = 0.99):
        if not 0.0 < early_termination <= 1.0:
            raise LfsimError(f"early_termination {early_termination} must be in (0, 1]")
        self.early_termination = float(early_termination)

    def __repr__(self) -> str:
        return f"FrontToBack(early_termination={self.early_termination:g})"

    def init(self, m, n: int, max_importance=None) -> CompositeState:
        self._threshold = dr.opaque(m.Float, self.early_termination)
        return CompositeState(color=dr.zeros(m.Array3f, n), alpha=dr.zeros(m.Float, n))

    def step(self, state: CompositeState, c_alpha, alpha, importance, active) -> CompositeState:
        remaining = 1.0 - state.alpha
        return CompositeState(
            color=dr.select(active, dr.fma(c_alpha, remaining, state.color), state.color),
            alpha=dr.select(active, dr.fma(alpha, remaining, state.alpha), state.alpha))

    def done(self, state: CompositeState):
        return state.alpha >= self._threshold

    def finish(self, state: CompositeState, background):
        """``(C + (1 − A) background, A)``: the volume over an opaque background colour."""
        m = sys.modules[type(state.alpha).__module__]
        rgb = dr.fma(background, 1.0 - state.alpha, state.color)
        return m.Array4f(rgb.x, rgb.y, rgb.z, state.alpha)
