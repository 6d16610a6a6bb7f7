"""What the ray caster takes: rays in world space, the pixel footprint along them, and where the
volume sits in that world (SPEC §3, §5).

The ray caster takes rays, not a camera: a pinhole camera (:mod:`.camera`) and the display's
multiple-centre-of-projection rays (:mod:`lfsim.display_model.rays`, Eq. 1) both produce
:class:`Rays`.

World coordinates are metres, ``(x, y, z)``; the volume's voxel coordinates are ``(x, y, z)`` of
level 0 with voxel ``i``'s centre at ``i + 0.5`` (so the volume spans ``[0, shape]``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import LfsimError


@dataclass(frozen=True)
class Footprint:
    """Size (metres) of what one pixel must resolve at a point of its ray.

    ``size = s0 + slope · depth`` where depth is the distance ``t`` along the ray (``'ray'``: a
    pinhole camera, ``s0 = 0``, ``slope = 2 tan(fov/2) / height``) or the distance ``|z|`` from the
    screen plane (``'screen'``: the display's ``s(z) = s0 + 2 |z| tan(Φ/2)``, SPEC §1).
    Level of detail: the octree level whose voxels are about this size (see ``lod_bias``).

    vertical : ``(pitch, distance)`` for an anisotropic, horizontal-parallax-only footprint
        (``'screen'`` only): the vertical size ``pitch (distance − z) / distance`` at signed depth
        ``z`` (:func:`lfsim.display_model.resolution.vertical_resolution`) and the level of
        detail follows the *smaller* of the two sizes, so that vertical detail the display can
        show is kept; the coarser horizontal ``s(z)`` is then left to the display's optics (its
        horizontal lobe Φ blurs by ``s(z)`` anyway). ``None``: isotropic ``size``.
    """

    s0: float
    slope: float
    depth: str = "ray"
    vertical: tuple[float, float] | None = None

    def __post_init__(self):
        if self.depth not in ("ray", "screen"):
            raise LfsimError(f"footprint depth must be 'ray' or 'screen', got {self.depth!r}")
        if not (np.isfinite(self.s0) and np.isfinite(self.slope)) or self.s0 < 0 or self.slope < 0:
            raise LfsimError(f"footprint s0={self.s0}, slope={self.slope} must be finite and >= 0")
        if self.vertical is not None:
            v = tuple(float(x) for x in self.vertical)
            if len(v) != 2 or not all(np.isfinite(x) and x > 0 for x in v):
                raise LfsimError(f"footprint vertical={self.vertical!r} must be (pitch, distance), "
                                 "both > 0 m")
            if self.depth != "screen":
                raise LfsimError("a vertical footprint needs depth='screen' (display depth z)")
            object.__setattr__(self, "vertical", v)

    def size(self, t: np.ndarray, z: np.ndarray) -> np.ndarray:
        """NumPy: footprint at ray distance ``t`` / signed world depth ``z`` (either may be used;
        the horizontal part takes ``|z|``)."""
        s = self.s0 + self.slope * np.abs(t if self.depth == "ray" else z)
        if self.vertical is None:
            return s
        pitch, distance = self.vertical
        return np.minimum(s, np.maximum(pitch * (distance - np.asarray(z)) / distance, 0.0))

    def smallest(self, t: np.ndarray, z_lo: np.ndarray, z_hi: np.ndarray) -> np.ndarray:
        """NumPy: the smallest footprint over boxes whose nearest point is ``t`` metres from the
        eye and whose world ``z`` spans ``[z_lo, z_hi]`` (the cut's accuracy criterion): the
        horizontal part at the box's smallest ``|z|``, the vertical one at its largest ``z``
        (nearest the observer, where rows are densest)."""
        near = np.maximum(np.maximum(z_lo, -z_hi), 0.0)
        s = self.s0 + self.slope * np.abs(t if self.depth == "ray" else near)
        if self.vertical is None:
            return s
        pitch, distance = self.vertical
        return np.minimum(s, np.maximum(pitch * (distance - np.asarray(z_hi)) / distance, 0.0))


@dataclass
class Rays:
    """A batch of rays (one lane each) as Dr.Jit arrays.

    origin : Array3f, metres. direction : Array3f, unit length.
    footprint : how large a pixel is along the rays (shared by the batch).
    width : when the lanes are images stored row by row, their width in pixels (0: unknown). The
        ray caster then walks the lanes in tiles of 8×4 pixels, so that the rays of one SIMD
        group or GPU warp stay close (same leaves, same bricks, similar length).
    """

    origin: Any
    direction: Any
    footprint: Footprint
    width: int = 0

    def __len__(self) -> int:
        import drjit as dr
        return dr.width(self.origin)


@dataclass(frozen=True, eq=False)
class VolumeGeometry:
    """Where the volume sits in the world.

    shape_zyx : level-0 voxels. voxel_to_world : 4×4 affine from voxel (x, y, z) to metres.

    Two geometries are equal when their shapes and matrices are: ``dr.freeze`` compares the
    non-array arguments of a recording with ``==``, and the generated dataclass equality would
    compare the NumPy matrices element-wise ("truth value of an array is ambiguous").
    """

    shape_zyx: tuple[int, int, int]
    voxel_to_world: np.ndarray

    def __eq__(self, other) -> bool:
        if not isinstance(other, VolumeGeometry):
            return NotImplemented
        return (tuple(self.shape_zyx) == tuple(other.shape_zyx)
                and np.array_equal(np.asarray(self.voxel_to_world, np.float64),
                                   np.asarray(other.voxel_to_world, np.float64)))

    def __hash__(self) -> int:
        return hash((tuple(int(n) for n in self.shape_zyx),
                     np.asarray(self.voxel_to_world, np.float64).tobytes()))

    def __post_init__(self):
        m = np.asarray(self.voxel_to_world, float)
        if m.shape != (4, 4) or not np.isfinite(m).all() or abs(np.linalg.det(m[:3, :3])) < 1e-300:
            raise LfsimError("voxel_to_world must be a finite, invertible 4×4 affine transform")

    @property
    def world_to_voxel(self) -> np.ndarray:
        return np.linalg.inv(self.voxel_to_world)

    @property
    def shape_xyz(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.shape_zyx[::-1])

    @property
    def voxel_size(self) -> float:
        """Metres per level-0 voxel (the largest axis, for anisotropic spacing)."""
        return float(np.linalg.norm(self.voxel_to_world[:3, :3], axis=0).max())

    @property
    def model_length(self) -> np.ndarray:
        """Model units (longest edge of the volume = 1, the transfer function's length unit) per
        voxel step along x, y, z."""
        edges = np.linalg.norm(self.voxel_to_world[:3, :3], axis=0) * np.array(self.shape_xyz)
        return np.linalg.norm(self.voxel_to_world[:3, :3], axis=0) / edges.max()

    @staticmethod
    def centred(shape_zyx, spacing_xyz=(1.0, 1.0, 1.0), size: float = 1.0) -> "VolumeGeometry":
        """The volume centred at the origin, its longest physical edge ``size`` metres long."""
        spacing = np.asarray(spacing_xyz, float)
        extent = spacing * np.array(shape_zyx[::-1])
        s = size / extent.max()
        m = np.eye(4)
        m[:3, :3] = np.diag(spacing * s)
        m[:3, 3] = -extent * s / 2
        return VolumeGeometry(tuple(int(n) for n in shape_zyx), m)
