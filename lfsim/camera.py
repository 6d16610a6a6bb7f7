"""Cameras: one interface, one pixel-ray construction, FOVs named by their axis.

The interface (:class:`Camera`, after pbrt-v4's ``CameraHandle``) is what render, the light-field
overlays and the observer use: ``resolution`` ``(W, H)`` pixels, ``position`` and
:meth:`~Camera.basis` (unit ``right``, ``up``, ``forward``), ``fov_x_deg`` (horizontal) and
``fov_y_deg`` (vertical) full fields of view in degrees, :meth:`~Camera.generate_rays` (a
:class:`~lfsim.renderer.rays.Rays` batch on a Dr.Jit backend) and :meth:`~Camera.project` (points to pixel
coordinates). :class:`lfsim.renderer.PinholeCamera` (desktop rendering) and
:class:`lfsim.observer.EyeCamera` (an eye looking at the screen) implement it; render, the
light-field overlays (they trace the same :class:`~lfsim.renderer.rays.Rays`) and the observer
(ideal views, analytic predictor, error breakdown) take their rays from here.

This module sits below both the renderer and the observer and loads neither Dr.Jit nor the
renderer until rays are asked for, so ``import lfsim.observer`` stays light.

The pixel rays, written once (:func:`pixel_directions`). Pixel ``(i, j)`` (column from the left,
row from the top) looks through its centre ``(i + 1/2, j + 1/2)`` along::

    d = right * ((i + 1/2) (2 / W) - 1) t_x  +  up * (1 - (j + 1/2) (2 / H)) t_y  +  forward

with ``t_x = tan(fov_x / 2)``, ``t_y = tan(fov_y / 2)`` and square pixels, ``t_x / t_y = W / H``.
Lanes run row by row. This is Mitsuba's ``perspective`` sensor (``right = -left``), so the
observer's analytic predictor and its Mitsuba scene see the same rays. :func:`project_points` is
its inverse: a point at camera coordinates ``(x, y, z)`` (along right, up, forward) lands at
pixel coordinates ``u = (x / (z t_x) + 1) W / 2``, ``v = (1 - y / (z t_y)) H / 2`` (pixel centres
at ``+ 1/2``). The footprint of a pinhole pixel is ``2 t_y / H = 2 t_x / W`` metres per metre of
ray (:class:`~lfsim.renderer.rays.Footprint`, ``'ray'``).

``fov_deg`` (the old keyword) meant the vertical FOV on ``PinholeCamera`` and the horizontal
one on ``EyeCamera``; it still works, with a :class:`DeprecationWarning` that names the axis.
"""

from __future__ import annotations

import math
import warnings
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from .errors import LfsimError

if TYPE_CHECKING:
    from .renderer.rays import Footprint, Rays

_UNSET: Any = object()


# -- the interface ----------------------------------------------------------------------------------
@runtime_checkable
class Camera(Protocol):
    """What every camera gives: its image, where it is, and its rays (module docstring)."""

    @property
    def resolution(self) -> tuple[int, int]: ...          # (W, H) pixels

    @property
    def fov_x_deg(self) -> float: ...                     # horizontal full FOV, degrees

    @property
    def fov_y_deg(self) -> float: ...                     # vertical full FOV, degrees

    @property
    def position(self) -> tuple[float, float, float]: ...  # pinhole, metres

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...   # right, up, forward

    def tan_half(self) -> tuple[float, float]: ...        # (t_x, t_y) = tan(fov / 2)

    def generate_rays(self, module) -> Rays: ...

    def project(self, points) -> np.ndarray: ...


def fov_pair(resolution, *, fov_x_deg=None, fov_y_deg=None) -> tuple[float, float]:
    """``(fov_x_deg, fov_y_deg)`` from either one, square pixels: ``tan(fov_x/2) W^-1 =
    tan(fov_y/2) H^-1``. Exactly one must be given, in (0, 180) degrees."""
    (W, H) = resolution
    if (fov_x_deg is None) == (fov_y_deg is None):
        raise LfsimError("give exactly one field of view: fov_x_deg (horizontal) or fov_y_deg "
                         "(vertical)")
    given = fov_x_deg if fov_y_deg is None else fov_y_deg
    if not (isinstance(given, (int, float, np.floating)) and math.isfinite(given)
            and 0 < given < 180):
        raise LfsimError(f"camera fov {given!r}° must be a number in (0, 180)")
    t = math.tan(math.radians(given) / 2)
    if fov_y_deg is None:
        return float(fov_x_deg), math.degrees(2 * math.atan(t * H / W))
    return math.degrees(2 * math.atan(t * W / H)), float(fov_y_deg)


def deprecated_fov(fov_deg, axis: str, cls: str, *, stacklevel: int = 3, **given):
    """The old ``fov_deg`` keyword of ``cls``: warn, naming the axis it stands for, and return it
    as the value of ``fov_{axis}_deg`` (an error if that is given too)."""
    if fov_deg is _UNSET:
        return given[f"fov_{axis}_deg"]
    new = f"fov_{axis}_deg"
    if any(v is not None for v in given.values()):
        raise LfsimError(f"{cls}: give {new} only (fov_deg is its deprecated alias)")
    warnings.warn(f"{cls}(fov_deg=...) is the {'horizontal' if axis == 'x' else 'vertical'} "
                  f"field of view; pass {new}= instead (fov_deg is deprecated)",
                  DeprecationWarning, stacklevel=stacklevel)
    return fov_deg


# -- one pixel-ray construction ---------------------------------------------------------------------
def pixel_directions(i, j, resolution, tan_half, basis):
    """Unnormalised direction of pixel ``(i, j)``'s centre (module docstring), backend-generic.

    ``i``, ``j``: column and row indices (NumPy arrays broadcasting against a trailing axis of 3,
    or Dr.Jit ``Float`` s); ``resolution`` ``(W, H)``; ``tan_half`` ``(t_x, t_y)`` (numbers or
    Dr.Jit ``Float`` s); ``basis`` ``(right, up, forward)`` (``(3,)`` arrays or ``Array3f``).
    Not normalised: the analytic predictor intersects the screen with it as it is.
    """
    (W, H), (tx, ty), (right, up, forward) = resolution, tan_half, basis
    x = ((i + 0.5) * (2.0 / W) - 1.0) * tx
    y = (1.0 - (j + 0.5) * (2.0 / H)) * ty
    return right * x + up * y + forward


def pinhole_directions(camera: Camera) -> np.ndarray:
    """``(H, W, 3)`` float64 unit directions of every pixel of ``camera``: the NumPy path."""
    (W, H) = camera.resolution
    j, i = np.mgrid[0:H, 0:W]
    d = pixel_directions(i[..., None], j[..., None], (W, H), _tangents(camera), camera.basis())
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def pinhole_rays(camera: Camera, module, tan_half=None) -> Rays:
    """All pixel rays of ``camera`` on the backend of ``module`` (``drjit.llvm`` / ``drjit.cuda``),
    lanes row by row, with the pinhole :func:`pinhole_footprint`. Camera values are opaque, so a
    moving camera reuses the kernel. ``tan_half``: the camera's own Dr.Jit ``(t_x, t_y)`` (by
    default from its FOVs)."""
    import drjit as dr

    from .renderer.rays import Rays

    m = module
    (W, H) = camera.resolution
    basis = tuple(m.Array3f(*(dr.opaque(m.Float, float(c)) for c in v)) for v in camera.basis())
    if tan_half is None:
        tan_half = tuple(dr.opaque(m.Float, t) for t in _tangents(camera))
    idx = dr.arange(m.UInt32, W * H)
    d = dr.normalize(pixel_directions(m.Float(idx % W), m.Float(idx // W), (W, H), tan_half,
                                      basis))
    o = m.Array3f(*(dr.opaque(m.Float, float(c)) for c in camera.position))
    return Rays(origin=dr.zeros(m.Array3f, dr.width(d)) + o, direction=d,
                footprint=camera.footprint, width=W)


def project_points(camera: Camera, points) -> np.ndarray:
    """Pixel coordinates ``(..., 2)`` ``(u, v)`` (column, row; pixel ``(i, j)``'s centre at
    ``(i + 1/2, j + 1/2)``) of world points ``(..., 3)`` (metres); NaN for points not in front of
    the camera (``z <= 0`` along forward). Inverse of :func:`pixel_directions`."""
    (W, H), (tx, ty) = camera.resolution, _tangents(camera)
    right, up, fwd = camera.basis()
    rel = np.asarray(points, dtype=np.float64) - np.asarray(camera.position, dtype=np.float64)
    z = rel @ fwd
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(z > 0, z, np.nan)
        u = (rel @ right / (z * tx) + 1.0) * (W / 2)
        v = (1.0 - rel @ up / (z * ty)) * (H / 2)
    return np.stack([u, v], axis=-1)


def pinhole_footprint(tan_half: float, pixels: int) -> Footprint:
    """The footprint of a pinhole pixel: ``2 tan(fov/2) / n`` metres per metre of ray, from the
    FOV and pixel count along one axis (both axes give the same with square pixels)."""
    from .renderer.rays import Footprint

    return Footprint(0.0, 2 * tan_half / pixels, "ray")


def _tangents(camera: Camera) -> tuple[float, float]:
    return tuple(float(t) for t in camera.tan_half())
