"""Depth-dependent spatial resolution of the display and the level of detail it asks for.

SPEC §1: a point at distance ``z`` from the screen (either side) can be shown no finer than

    s(z) = s0 + 2 |z| tan(Phi / 2)

metres, ``s0`` the pixel size on the screen and ``Phi`` the angular accuracy. The renderer samples
the octree at the level whose voxels match ``s(z)`` and blends the two nearest levels by the
fractional part (SPEC §3, multilevel sampling).

``s(z)`` is the *horizontal* resolution: the display has horizontal parallax only, and its
vertical resolution does not degrade with depth (:func:`vertical_resolution`). The renderer can
take either the isotropic footprint ``s(z)`` or the anisotropic pair
(:func:`lfsim.display_model.lightfield.display_footprint`).

The functions take NumPy arrays, Python floats or Dr.Jit arrays and return the same kind.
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


def vertical_resolution(z, pitch: float, distance: float):
    """Vertical feature size (metres) the display shows at depth ``z``: ``pitch (V_z − z) / V_z``.

    Derivation (SPEC §1, §2 Eq. 1). The screen diffuses vertically (a wide vertical lobe) and does
    not select by vertical angle, so vertically the display is an ordinary 2-D screen seen from
    the virtual observer's height and distance: Eq. 1 puts every ray's origin ``O`` at
    ``(O_x, V_y, V_z)`` and ``O_x`` does not depend on the screen point's height ``P_y``, so the
    rays of one projector column form a vertical fan from one point at distance ``V_z`` from the
    screen. Along such a ray, ``y(z) = V_y + (P_y − V_y) (V_z − z) / V_z``; screen rows ``pitch``
    apart (the projector's vertical pixel pitch on the screen, ``H / rows``) are therefore
    ``pitch (V_z − z) / V_z`` apart at depth ``z``. This is all the vertical detail the display
    has there: it grows only by the perspective factor (1.3× at 0.6 m behind a 2 m observer,
    0.7× at 0.6 m in front), never by ``2 |z| tan(Φ/2)``.

    Parameters
    ----------
    z : float, ndarray or Dr.Jit Float
        Signed depth in metres (display ``z``: > 0 in front of the screen, towards the viewer).
    pitch : float
        Vertical pixel pitch on the screen, metres (> 0).
    distance : float
        Viewing distance ``V_z`` of the virtual observer, metres (> 0). At ``z >= V_z`` (at or
        behind the observer) the size is 0.
    """
    if not (pitch > 0 and distance > 0):
        from ..errors import LfsimError
        raise LfsimError(f"vertical pitch {pitch!r} m and viewing distance {distance!r} m must be "
                         "> 0")
    k = pitch / distance
    if _is_drjit(z):
        import drjit as dr
        return dr.maximum(dr.fma(-k, z, pitch), 0.0)
    return np.maximum(pitch - k * np.asarray(z, dtype=np.float64), 0.0)


def level_of_detail(s, voxel_size: float, max_level: float | None = None, *,
                    voxels_per_pixel: float = 1.0, lod_bias: float = 0.0):
    """Fractional octree level for a wanted feature size ``s`` (e.g. ``s(z)``).

    ``lod = max(log2(s / (voxel_size · voxels_per_pixel)) + lod_bias, 0)``, optionally clamped
    to ``max_level``: level 0 is the finest (voxels of ``voxel_size`` metres in the display),
    level ``L`` has voxels ``2^L`` times larger; the fractional part weighs the blend between
    levels ``floor(lod)`` and ``floor(lod)+1``. ``voxels_per_pixel = 2`` is ``lod_bias = −1``:
    both ask for voxels half the size (the cut refines for them and the blend follows, see
    :mod:`lfsim.renderer.kernel.sampling`).

    Parameters
    ----------
    s : float, ndarray or Dr.Jit Float
        Feature size the display can show, metres.
    voxel_size : float
        Size of a finest-level voxel in display metres (> 0).
    max_level : float, optional
        Coarsest level available (the octree root).
    voxels_per_pixel : float
        Level-of-detail target: finest-level voxels per footprint (> 0).
    lod_bias : float
        Levels added (negative: sharper).
    """
    if not voxel_size > 0:
        from ..errors import LfsimError
        raise LfsimError(f"voxel_size must be > 0 m (got {voxel_size!r})")
    if not voxels_per_pixel > 0:
        from ..errors import LfsimError
        raise LfsimError(f"voxels_per_pixel must be > 0 (got {voxels_per_pixel!r})")
    offset = float(lod_bias) - math.log2(voxel_size * voxels_per_pixel)
    if _is_drjit(s):
        import drjit as dr
        lod = dr.maximum(dr.log2(s) + offset, 0.0)
        return lod if max_level is None else dr.minimum(lod, float(max_level))
    lod = np.maximum(np.log2(np.asarray(s, dtype=np.float64)) + offset, 0.0)
    return lod if max_level is None else np.minimum(lod, max_level)


def _is_drjit(x) -> bool:
    return type(x).__module__.startswith("drjit")
