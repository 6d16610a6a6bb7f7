"""Depth-dependent spatial resolution of the display and the level of detail it asks for.

SPEC §1: a point at distance ``z`` from the screen (either side) can be shown no finer than

    s(z) = s0 + 2 |z| tan(Phi / 2)

metres, ``s0`` the pixel size on the screen and ``Phi`` the angular accuracy. The renderer samples
the octree at the level whose voxels match ``s(z)`` and blends the two nearest levels by the
fractional part (SPEC §3, multilevel sampling).

Both functions take NumPy arrays, Python floats or Dr.Jit arrays and return the same kind.
"""

from __future__ import annotations

import math

import numpy as np


def spatial_resolution(z, s0: float, phi_deg: float):
    """``s(z)`` in metres.

    Parameters
    ----------
    z : float, ndarray or Dr.Jit Float
        Distance from the screen plane in metres (the display ``z`` coordinate; sign ignored).
    s0 : float
        Pixel size on the screen, metres.
    phi_deg : float
        Angular accuracy ``Phi`` in degrees.
    """
    k = 2.0 * math.tan(math.radians(phi_deg) / 2.0)
    if _is_drjit(z):
        return s0 + k * abs(z)
    return s0 + k * np.abs(z)


def level_of_detail(s, voxel_size: float, max_level: float | None = None):
    """Fractional octree level for a wanted feature size ``s`` (e.g. ``s(z)``).

    ``lod = max(log2(s / voxel_size), 0)``, optionally clamped to ``max_level``: level 0 is the
    finest (voxels of ``voxel_size`` metres in the display), level ``L`` has voxels ``2^L`` times
    larger; the fractional part weighs the blend between levels ``floor(lod)`` and ``floor(lod)+1``.

    Parameters
    ----------
    s : float, ndarray or Dr.Jit Float
        Feature size the display can show, metres.
    voxel_size : float
        Size of a finest-level voxel in display metres (> 0).
    max_level : float, optional
        Coarsest level available (the octree root).
    """
    if not voxel_size > 0:
        from ..errors import LfsimError
        raise LfsimError(f"voxel_size must be > 0 m (got {voxel_size!r})")
    if _is_drjit(s):
        import drjit as dr
        lod = dr.maximum(dr.log2(s * (1.0 / voxel_size)), 0.0)
        return lod if max_level is None else dr.minimum(lod, float(max_level))
    lod = np.maximum(np.log2(np.asarray(s, dtype=np.float64) / voxel_size), 0.0)
    return lod if max_level is None else np.minimum(lod, max_level)


def _is_drjit(x) -> bool:
    return type(x).__module__.startswith("drjit")
