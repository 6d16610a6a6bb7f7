"""Pinhole camera for desktop rendering: pixel rays in world space (metres).

:class:`PinholeCamera` implements the one camera interface, :class:`lfsim.camera.Camera` (FOVs
named by their axis, rays from :func:`lfsim.camera.pixel_directions`); its ``fov_y_deg`` is the
vertical field of view (``fov_deg`` is the deprecated keyword for it).
"""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import numpy as np

from ..camera import (_UNSET, Camera, deprecated_fov, fov_pair, pinhole_directions,
                      pinhole_footprint, pinhole_rays, project_points)
from ..errors import LfsimError
from .rays import Footprint, Rays

__all__ = ["Camera", "PinholeCamera", "oriented", "view_rotation"]


# -- the desktop camera -----------------------------------------------------------------------------
@dataclass(frozen=True, init=False)
class PinholeCamera:
    """A pinhole camera for desktop rendering (implements :class:`Camera`).

    position, target, up : (x, y, z) metres. fov_y_deg : **vertical** field of view in degrees
    (or give ``fov_x_deg``, the horizontal one: the other follows from the aspect ``W / H``);
    default 30° vertical. width, height : image size in pixels. Pixel ``(i, j)`` (column from the
    left, row from the top) looks through its centre; lanes are ordered row by row.
    ``fov_deg`` is the deprecated name of ``fov_y_deg``.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 2.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_y_deg: float = 30.0
    width: int = 1024
    height: int = 576

    def __init__(self, position=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                 fov_y_deg=None, width=1024, height=576, *, fov_x_deg=None, fov_deg=_UNSET):
        fov_y_deg = deprecated_fov(fov_deg, "y", "PinholeCamera", fov_y_deg=fov_y_deg,
                                   fov_x_deg=fov_x_deg)
        if fov_x_deg is None and fov_y_deg is None:
            fov_y_deg = 30.0
        for k, v in (("position", position), ("target", target), ("up", up), ("width", width),
                     ("height", height)):
            object.__setattr__(self, k, v)
        self._check()
        fy = fov_pair((width, height), fov_x_deg=fov_x_deg, fov_y_deg=fov_y_deg)[1]
        object.__setattr__(self, "fov_y_deg", fy)

    def _check(self):
        for name in ("position", "target", "up"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise LfsimError(f"camera {name} {getattr(self, name)} must be three finite numbers")
        if int(self.width) != self.width or int(self.height) != self.height \
                or self.width < 1 or self.height < 1:
            raise LfsimError(f"image size {self.width}x{self.height} must be positive integers")
        forward = np.subtract(self.target, self.position)
        if np.linalg.norm(forward) < 1e-12:
            raise LfsimError("camera target equals its position: no view direction")
        if np.linalg.norm(np.cross(forward, self.up)) < 1e-9 * np.linalg.norm(forward) * \
                max(np.linalg.norm(self.up), 1e-300):
            raise LfsimError("camera up vector is zero or parallel to the view direction")

    @property
    def resolution(self) -> tuple[int, int]:
        """``(W, H)`` pixels."""
        return int(self.width), int(self.height)

    @property
    def fov_x_deg(self) -> float:
        """Horizontal field of view, degrees (from ``fov_y_deg`` and the aspect)."""
        return fov_pair(self.resolution, fov_y_deg=self.fov_y_deg)[0]

    @property
    def fov_deg(self) -> float:
        """Deprecated: the vertical field of view (:attr:`fov_y_deg`)."""
        return self.fov_y_deg

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit right, up and forward vectors."""
        f = np.subtract(self.target, self.position).astype(float)
        f /= np.linalg.norm(f)
        r = np.cross(f, self.up)
        r /= np.linalg.norm(r)
        return r, np.cross(r, f), f

    def tan_half(self) -> tuple[float, float]:
        """``(t_x, t_y)``: ``t_y = tan(fov_y / 2)``, ``t_x = t_y W / H``."""
        ty = np.tan(np.radians(self.fov_y_deg) / 2)
        return ty * self.width / self.height, ty

    @property
    def footprint(self) -> Footprint:
        """The pinhole footprint (:func:`pinhole_footprint`, vertical axis)."""
        return pinhole_footprint(np.tan(np.radians(self.fov_y_deg) / 2), self.height)

    def directions_numpy(self) -> np.ndarray:
        """(height, width, 3) unit directions: the slow, obvious reference."""
        return pinhole_directions(self)

    def generate_rays(self, module) -> Rays:
        """All pixel rays on the backend of ``module`` (``drjit.llvm`` / ``drjit.cuda``)."""
        m = module   # t_x from the opaque t_y and the aspect, in the kernel
        ty = dr.opaque(m.Float, float(np.tan(np.radians(self.fov_y_deg) / 2)))
        return pinhole_rays(self, m, (ty * self.width / self.height, ty))

    rays = generate_rays

    def project(self, points) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of world points (:func:`project_points`)."""
        return project_points(self, points)


# -- the default view of an oriented volume -------------------------------------------------------
#: The renderer's world for a volume in a patient frame: +x the image's right, +y up, +z towards
#: the default camera (at +z, looking at the origin). Rows take RAS+ to it: the patient faces the
#: camera (viewed from anterior, +z = Anterior), superior up (+y = Superior), so the patient's left
#: is on the image's right (+x = Left), as in a radiological front view. A proper rotation (det +1).
RAS_TO_VIEW = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


def view_rotation(orientation=None, space: str | None = None) -> np.ndarray:
    """3×3 matrix taking the directions of the array axes x, y, z to the renderer's world.

    ``orientation`` and ``space`` as a volume source reports them (:mod:`lfsim.volume.orientation`:
    columns of ``orientation`` are the world directions of the array axes). In a patient frame
    (``space == 'RAS'``) the world is the anatomical front view :data:`RAS_TO_VIEW`, so the
    default camera (``PinholeCamera()``: at +z, +y up) sees a head upright from the front;
    otherwise the world is the file's own frame (identity for most files: array x to the right,
    y up, seen from +z). A reflection (a left-handed array, e.g. NIfTI stored LAS) is kept, so the
    picture is never mirrored.
    """
    d = np.eye(3) if orientation is None else np.asarray(orientation, float).reshape(3, 3)
    return RAS_TO_VIEW @ d if space == "RAS" else d


def oriented(geometry, rotation):
    """``geometry`` (a :class:`~.rays.VolumeGeometry`) turned by ``rotation`` about the world origin
    (where :meth:`VolumeGeometry.centred` puts the volume's centre)."""
    from .rays import VolumeGeometry

    m = np.eye(4)
    m[:3, :3] = rotation
    return VolumeGeometry(geometry.shape_zyx, m @ np.asarray(geometry.voxel_to_world, float))
