"""Multilevel shading from the gradients of two octree levels (SPEC §3 "Multilevel sampling").

``g_f`` and ``g_c`` are the gradients at the leaf's level and at its parent's
(``record.fine_gradient``, ``record.coarse_gradient``, unblended), ``g`` the shaded gradient (their
blend by the level of detail); all world, per metre.

Unsharp masking of the normal field: ``g ← g + unsharp · (g_f − g_c)``. The difference holds what
the coarser level smooths away — the tiny details — so ``unsharp > 0`` enhances them at run time,
even where the level of detail shades with the coarser level (where both levels agree nothing
changes).

Exaggerated shading (after Rusinkiewicz et al. 2006, two scales): the light ``l`` is projected on
the tangent plane of the coarse normal, ``l_c = normalize(l − (l·n_c) n_c)``, and the fine normal is
lit by it with a gain: ``E = ½ + ½ clamp(gain · n_f·l_c, −1, 1)``, normals turned towards the viewer
(a volume is two-sided). Small detail on a large shape is then lit as if the light grazed it. With
weight ``exaggeration ∈ [0, 1]`` the segment colour is multiplied by ``lerp(1, E, exaggeration)`` and
that share of the Blinn–Phong diffuse term moves to the ambient one (replaced, not added).
``light``: direction towards the light (world), or None for a headlight (``−v``).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr

from ..._params import number
from ..kernel.shading import Material
from ._registry import register
from .base import Enhancer, vector3

_TOOL = "multilevel_shading"


@dataclass(frozen=True)
class MultilevelShading(Enhancer):
    """Unsharp masking and exaggerated shading from two levels (see the module docstring).

    unsharp : ≥ 0. exaggeration : in [0, 1]. gain : > 0. light : None or a direction.
    ``exaggeration`` 0 leaves the exaggerated term out of the kernel: going from 0 to non-zero
    compiles once; other changes reuse the kernel.
    """

    needs_gradient = True
    needs_level_gradients = True

    unsharp: float = 1.0
    exaggeration: float = 0.0
    gain: float = 4.0
    light: tuple | None = None

    def __post_init__(self):
        number(self.unsharp, f"{_TOOL}: unsharp", lo=0)
        number(self.exaggeration, f"{_TOOL}: exaggeration", lo=0, hi=1)
        number(self.gain, f"{_TOOL}: gain", lo=0, lo_open=True)
        if self.light is not None:
            object.__setattr__(self, "light", vector3(_TOOL, "light", self.light, unit=True))

    def structure(self) -> tuple:
        return (*super().structure(), self.exaggeration == 0.0)     # see step()

    def step(self, k, record, state, active):
        fine, coarse = record.fine_gradient, record.coarse_gradient
        record.gradient = dr.fma(fine - coarse, k.unsharp, record.gradient)
        if self.exaggeration == 0.0:        # structural: the exaggerated term is not traced
            return record, state

        view = -record.direction
        light = view if k.light is None else k.light
        n_f, n_c = _towards(fine, view), _towards(coarse, view)
        l_c = light - dr.dot(light, n_c) * n_c
        l_c = l_c * dr.rsqrt(dr.maximum(dr.squared_norm(l_c), 1e-12))
        e = 0.5 + 0.5 * dr.clip(k.gain * dr.dot(n_f, l_c), -1.0, 1.0)
        record.c_alpha = record.c_alpha * dr.lerp(1.0, e, k.exaggeration)
        mat = record.material
        moved = mat.diffuse * k.exaggeration
        record.material = Material(ambient=mat.ambient + moved, diffuse=mat.diffuse - moved,
                                   specular=mat.specular, shininess=mat.shininess)
        return record, state


def _towards(g, view):
    """Unit normal along ``g`` turned towards the viewer (zero for a zero gradient)."""
    n = g * dr.rsqrt(dr.maximum(dr.squared_norm(g), 1e-30))
    return dr.select(dr.dot(n, view) < 0.0, -n, n)


register("multilevel_shading", MultilevelShading)
