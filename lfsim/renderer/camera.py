"""Pinhole camera for desktop rendering: pixel rays in world space (metres)."""

from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import numpy as np

from ..errors import LfsimError
from .rays import Footprint, Rays


@dataclass(frozen=True)
class PinholeCamera:
    """A pinhole camera.

    position, target, up : (x, y, z) metres; fov_deg : vertical field of view in degrees;
    width, height : image size in pixels. Pixel ``(i, j)`` (column from the left, row from the top)
    looks through its centre; lanes are ordered row by row.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 2.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_deg: float = 30.0
    width: int = 1024
    height: int = 576

    def __post_init__(self):
        for name in ("position", "target", "up"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise LfsimError(f"camera {name} {getattr(self, name)} must be three finite numbers")
        if not (np.isfinite(self.fov_deg) and 0 < self.fov_deg < 180):
            raise LfsimError(f"camera fov {self.fov_deg}° must be in (0, 180)")
        if int(self.width) != self.width or int(self.height) != self.height \
                or self.width < 1 or self.height < 1:
            raise LfsimError(f"image size {self.width}x{self.height} must be positive integers")
        forward = np.subtract(self.target, self.position)
        if np.linalg.norm(forward) < 1e-12:
            raise LfsimError("camera target equals its position: no view direction")
        if np.linalg.norm(np.cross(forward, self.up)) < 1e-9 * np.linalg.norm(forward) * \
                max(np.linalg.norm(self.up), 1e-300):
            raise LfsimError("camera up vector is zero or parallel to the view direction")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit right, up and forward vectors."""
        f = np.subtract(self.target, self.position).astype(float)
        f /= np.linalg.norm(f)
        r = np.cross(f, self.up)
        r /= np.linalg.norm(r)
        return r, np.cross(r, f), f

    @property
    def footprint(self) -> Footprint:
        return Footprint(0.0, 2 * np.tan(np.radians(self.fov_deg) / 2) / self.height, "ray")

    def directions_numpy(self) -> np.ndarray:
        """(height, width, 3) unit directions: the slow, obvious reference."""
        r, u, f = self.basis()
        tan = np.tan(np.radians(self.fov_deg) / 2)
        j, i = np.mgrid[0:self.height, 0:self.width]
        x = ((i + 0.5) / self.width * 2 - 1) * tan * self.width / self.height
        y = (1 - (j + 0.5) / self.height * 2) * tan
        d = x[..., None] * r + y[..., None] * u + f
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def rays(self, module) -> Rays:
        """All pixel rays on the backend of ``module`` (``drjit.llvm`` / ``drjit.cuda``)."""
        m = module  # camera values are opaque: a moving camera reuses the kernel
        r, u, f = (m.Array3f(*(dr.opaque(m.Float, float(c)) for c in v)) for v in self.basis())
        tan = dr.opaque(m.Float, float(np.tan(np.radians(self.fov_deg) / 2)))
        idx = dr.arange(m.UInt32, self.width * self.height)
        i, j = idx % self.width, idx // self.width
        x = ((m.Float(i) + 0.5) * (2.0 / self.width) - 1.0) * (tan * self.width / self.height)
        y = (1.0 - (m.Float(j) + 0.5) * (2.0 / self.height)) * tan
        d = dr.normalize(r * x + u * y + f)
        o = m.Array3f(*(dr.opaque(m.Float, float(c)) for c in self.position))
        return Rays(origin=dr.zeros(m.Array3f, dr.width(d)) + o, direction=d,
                    footprint=self.footprint, width=self.width)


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
