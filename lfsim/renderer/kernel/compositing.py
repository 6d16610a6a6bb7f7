"""Compositing of shaded segments along a ray: a small, replaceable step (SPEC §3, Eq. 3 with γ = 0).

A compositor is anything with the four methods of :class:`Compositor` (a ``typing.Protocol``:
``init``, ``step``, ``done``, ``finish``); the ray caster calls nothing else.

:class:`FrontToBack` is standard emission–absorption compositing::

    C ← C + (1 − A) c_i α_i,      A ← A + (1 − A) α_i

and stops a ray once ``A ≥ early_termination``. MImDA (SPEC Eq. 3) keeps ``i_max`` in its state and
replaces ``step`` and ``done`` (:mod:`.mimda`); the ray caster only calls these four methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import drjit as dr

from ...backend import module_of
from ...errors import LfsimError


@runtime_checkable
class Compositor(Protocol):
    """The compositor contract, called inside the ray caster's one fused kernel.

    States are PyTrees of Dr.Jit arrays (dataclasses), one lane per ray; ``m`` is the rays' array
    namespace. Parameters must enter as opaque values (made in ``init``), so changing them does
    not recompile; the ray caster keys its recorded kernel on the compositor's type and public
    plain attributes.
    """

    def init(self, m, n: int, max_importance=None) -> Any:
        """Per-ray state for ``n`` rays; ``max_importance`` bounds any segment's importance
        (Float, after the enhancers; MImDA's termination test), None: 1."""

    def step(self, state, c_alpha, alpha, importance, active) -> Any:
        """The state after one segment, front to back: premultiplied colour ``c_alpha``
        (Array3f), opacity ``alpha`` and ``importance`` (Float); lanes not ``active`` unchanged."""

    def done(self, state) -> Any:
        """Bool per ray: nothing ahead can change the pixel enough to matter (early termination)."""

    def finish(self, state, background) -> Any:
        """The pixel, premultiplied RGBA (Array4f), over the opaque ``background`` colour."""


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
        m = module_of(state.alpha)
        rgb = dr.fma(background, 1.0 - state.alpha, state.color)
        return m.Array4f(rgb.x, rgb.y, rgb.z, state.alpha)
