"""Blinn–Phong shading of pre-integrated segments (SPEC §3).

For a segment with premultiplied colour ``c α``, opacity ``α``, gradient ``∇s`` (world units),
light direction ``l`` and view direction ``v`` (both unit, pointing away from the sample):

    n = ∇s / |∇s|,   h = (l + v) / |l + v|
    C = c α · (k_a + k_d |n · l|) + k_s |n · h|^shininess · α

Two-sided (``|n · l|``): a volume has no outside. The specular term is white and weighted by the
segment's opacity. Where the gradient vanishes (``|∇s|`` below ``_FLAT`` per unit of the
normalised scalar per voxel) there is no surface to light and the segment is lit head-on without
highlight: ``C = c α (k_a + k_d)``. The default light is a headlight: ``l = v = −ray direction``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import drjit as dr

_FLAT = 1e-4           # |∇u| per voxel below which a sample counts as flat (unshaded)


@dataclass
class Material:
    """Per-sample Blinn–Phong coefficients (Float each; enhancers may change them)."""

    ambient: Any
    diffuse: Any
    specular: Any
    shininess: Any


def blinn_phong(c_alpha, alpha, gradient, light, view, material: Material, flat_below):
    """Shaded premultiplied colour (Array3f) of one segment.

    Parameters
    ----------
    c_alpha : Array3f premultiplied colour. alpha : Float opacity.
    gradient : Array3f ∇s in world coordinates (any positive scale).
    light, view : Array3f unit vectors from the sample towards the light / the eye.
    material : :class:`Material`. flat_below : Float, ``|∇s|`` below which the sample is flat.
    """
    g2 = dr.squared_norm(gradient)
    flat = g2 <= flat_below * flat_below
    n = gradient * dr.rsqrt(dr.select(flat, 1.0, g2))
    h = dr.normalize(light + view)
    diffuse = dr.abs(dr.dot(n, light))
    specular = dr.power(dr.abs(dr.dot(n, h)), material.shininess)
    diffuse = dr.select(flat, 1.0, diffuse)
    specular = dr.select(flat, 0.0, specular)
    return (c_alpha * dr.fma(material.diffuse, diffuse, material.ambient)
            + material.specular * specular * alpha)


def flat_threshold(tf_scale, metres_per_voxel):
    """``_FLAT`` in source units per world metre: ``|∇u| < _FLAT`` per voxel means flat."""
    return _FLAT / (dr.abs(tf_scale) * metres_per_voxel)
