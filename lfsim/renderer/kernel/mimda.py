"""MImDA: maximum-importance-difference accumulation (SPEC §3, Eq. 3), a compositor
(:class:`~.compositing.Compositor`).

With ``i_max`` the largest importance met so far along the ray (over segments with ``α > 0``: a
segment of no material has no importance to speak of)::

    δ_i = max(i_i − i_max, 0),    β_i = 1 − γ δ_i
    [C, A] ← [C, A] β_i + (1 − β_i A) [c_i α_i, α_i]

so a segment more important than anything in front of it dims what lies before it by ``β_i`` and
shines through. ``γ ∈ [0, 1)``; ``γ = 0`` is front-to-back DVR, computed with the same operations
as :class:`~.compositing.FrontToBack` (``β = 1`` exactly), hence the same image bit for bit.

Early termination. ``A`` no longer only grows: a future segment can scale it down to
``(1 − γ (i_max^TF − i_max)) A`` at most (``i_max^TF`` the largest importance any segment can have:
the transfer function's, raised by enhancers that rewrite importance), so it can change the pixel by
at most ``ΔA = 1 − (1 − γ (i_max^TF − i_max)) A``. The ray stops when
``(1 − γ (i_max^TF − i_max)) A ≥ early_termination``, i.e. ``ΔA ≤ 1 − early_termination``; for
``γ = 0`` that is the usual ``A ≥ early_termination``. ``γ`` and the threshold are opaque: changing
them does not recompile.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr

from ..._params import number
from .compositing import FrontToBack


@dataclass
class MImDAState:
    """Accumulated premultiplied colour ``C`` (Array3f), opacity ``A`` and ``i_max`` (Float)."""

    color: Any
    alpha: Any
    i_max: Any


class MImDA(FrontToBack):
    """MImDA compositing (Eq. 3) with importance weight ``gamma`` ∈ [0, 1).

    Parameters
    ----------
    gamma : how strongly a more important segment dims what is in front of it (0: plain DVR).
    early_termination : in (0, 1]; the revised bound of the module docstring.
    """

    def __init__(self, gamma: float = 0.5, early_termination: float = 0.99):
        super().__init__(early_termination)
        self.gamma = number(gamma, "MImDA: gamma", lo=0, hi=1, hi_open=True)

    def __repr__(self) -> str:
        return f"MImDA(gamma={self.gamma:g}, early_termination={self.early_termination:g})"

    def init(self, m, n: int, max_importance=None) -> MImDAState:
        """``max_importance``: ``i_max^TF`` (Float; default 1, the largest importance there is)."""
        super().init(m, n)
        self._gamma = dr.opaque(m.Float, self.gamma)
        self._i_bound = dr.opaque(m.Float, 1.0) if max_importance is None else max_importance
        return MImDAState(color=dr.zeros(m.Array3f, n), alpha=dr.zeros(m.Float, n),
                          i_max=dr.zeros(m.Float, n))

    def step(self, state: MImDAState, c_alpha, alpha, importance, active) -> MImDAState:
        beta = 1.0 - self._gamma * dr.maximum(importance - state.i_max, 0.0)
        kept = state.alpha * beta
        remaining = 1.0 - kept
        met = active & (alpha > 0.0)
        return MImDAState(
            color=dr.select(active, dr.fma(c_alpha, remaining, state.color * beta), state.color),
            alpha=dr.select(active, dr.fma(alpha, remaining, kept), state.alpha),
            i_max=dr.select(met, dr.maximum(state.i_max, importance), state.i_max))

    def done(self, state: MImDAState):
        headroom = dr.maximum(self._i_bound - state.i_max, 0.0)
        return (1.0 - self._gamma * headroom) * state.alpha >= self._threshold
