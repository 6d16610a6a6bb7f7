"""Where the volume sits in the display: index space -> model unit cube -> display metres.

Three frames, positions always ``(x, y, z)``:

* **index**: continuous voxel coordinates of a ``(z, y, x)`` volume of shape ``(n_z, n_y, n_x)``;
  voxel ``[k, j, i]`` covers ``[i, i+1] x [j, j+1] x [k, k+1]``, its centre at ``+0.5`` (the
  convention of Dr.Jit textures, whose ``[0, 1]`` coordinate is ``index / n``).
* **model**: the volume's box centred at the origin with its longest physical side 1 (aspect from
  the voxel spacing), so it fits the unit cube ``[-1/2, 1/2]^3``. Index ``+y`` stays model ``+y``;
  rotate the placement if the data's rows run downwards.
* **display**: metres, screen frame of SPEC §1. ``display = T(position) R(rotation) S(scale) model``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .._params import number, take, vector
from ..errors import LfsimError

if TYPE_CHECKING:
    from .display import Display


@dataclass(frozen=True)
class Placement:
    """Rigid placement plus uniform scale of the model in the display.

    Parameters
    ----------
    position : (x, y, z)
        Display position of the model's centre, metres.
    rotation_deg : (rx, ry, rz)
        Euler angles in degrees about the display's fixed ``x``, then ``y``, then ``z`` axes
        (``R = Rz Ry Rx``).
    scale : float
        Display metres per model unit, i.e. the length of the model's longest side (> 0).
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", vector(self.position, "placement.position", 3,
                                                    unit="(x, y, z; m)"))
        object.__setattr__(self, "rotation_deg", vector(self.rotation_deg,
                                                        "placement.rotation_deg", 3, unit="(deg)"))
        object.__setattr__(self, "scale", number(self.scale, "placement.scale", lo=0,
                                                 lo_open=True, unit="m"))

    # -- transforms ------------------------------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        """The 3x3 rotation ``R = Rz Ry Rx``."""
        rx, ry, rz = (math.radians(a) for a in self.rotation_deg)
        return _rot(2, rz) @ _rot(1, ry) @ _rot(0, rx)

    def model_to_display(self) -> np.ndarray:
        """4x4 homogeneous transform model -> display."""
        m = np.eye(4)
        m[:3, :3] = self.rotation * self.scale
        m[:3, 3] = self.position
        return m

    def display_to_model(self) -> np.ndarray:
        """4x4 homogeneous transform display -> model (exact inverse of :meth:`model_to_display`)."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.T / self.scale
        m[:3, 3] = -m[:3, :3] @ np.asarray(self.position)
        return m

    def index_to_display(self, shape, spacing=(1.0, 1.0, 1.0)) -> np.ndarray:
        """4x4 transform index -> display for a ``(n_z, n_y, n_x)`` volume with voxel ``spacing``
        ``(x, y, z)``."""
        return self.model_to_display() @ index_to_model(shape, spacing)

    def voxel_size(self, shape, spacing=(1.0, 1.0, 1.0)) -> float:
        """Edge of the finest voxel in display metres (the smallest, if spacing is anisotropic)."""
        return float(self.scale * min(spacing) / _extent(shape, spacing).max())

    # -- fitting ---------------------------------------------------------------------------
    @classmethod
    def fit(cls, display: Display, shape, spacing=(1.0, 1.0, 1.0), *,
            rotation_deg=(0.0, 0.0, 0.0), depth: float | None = None,
            margin: float = 0.9) -> Placement:
        """The largest placement centred at the screen centre that fits the workspace.

        The workspace is the box of the screen's width and height and ``depth`` metres in ``z``
        (default: the screen height), centred on the screen; the rotated model's bounding box is
        scaled to ``margin`` times the tightest of the three.
        """
        depth = display.screen_height if depth is None else depth
        if not (depth > 0 and 0 < margin <= 1):
            raise LfsimError(f"fit: depth must be > 0 m and margin in (0, 1] "
                             f"(got depth={depth!r}, margin={margin!r})")
        box = _extent(shape, spacing) / _extent(shape, spacing).max()     # model box, (x, y, z)
        r = cls(rotation_deg=rotation_deg).rotation
        extent = np.abs(r) @ box                                          # rotated bounding box
        room = np.array([display.screen_width, display.screen_height, depth])
        return cls(rotation_deg=rotation_deg, scale=float(margin * np.min(room / extent)))

    # -- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        """``{'position': [x, y, z], 'rotation_deg': [rx, ry, rz], 'scale': s}`` (m, deg, m)."""
        return {"position": list(self.position), "rotation_deg": list(self.rotation_deg),
                "scale": self.scale}

    @classmethod
    def from_dict(cls, d, source: str = "placement") -> Placement:
        """Inverse of :meth:`to_dict`; a missing or unknown key is an :class:`LfsimError`."""
        p = take(d, source)
        out = cls(p.vector("position", 3), p.vector("rotation_deg", 3), p.number("scale", lo=0,
                                                                              lo_open=True))
        p.report_unused()
        return out

    def __repr__(self) -> str:
        p, r = self.position, self.rotation_deg
        return (f"Placement(position=({p[0]:g}, {p[1]:g}, {p[2]:g}) m, "
                f"rotation_deg=({r[0]:g}, {r[1]:g}, {r[2]:g}), scale={self.scale:g} m)")


def index_to_model(shape, spacing=(1.0, 1.0, 1.0)) -> np.ndarray:
    """4x4 transform index ``(x, y, z)`` -> model for a ``(n_z, n_y, n_x)`` volume, voxel
    ``spacing`` given as ``(x, y, z)``: the box ``[0, n]`` maps to a centred box, longest side 1."""
    ext = _extent(shape, spacing)
    m = np.eye(4)
    m[:3, :3] = np.diag(np.asarray(spacing, dtype=np.float64) / ext.max())
    m[:3, 3] = -0.5 * ext / ext.max()
    return m


def transform_points(m: np.ndarray, p) -> np.ndarray:
    """Apply a 4x4 affine transform to points (..., 3)."""
    p = np.asarray(p, dtype=np.float64)
    return p @ m[:3, :3].T + m[:3, 3]


def _extent(shape, spacing) -> np.ndarray:
    """Physical size ``(x, y, z)`` of a ``(n_z, n_y, n_x)`` volume."""
    if len(shape) != 3 or min(shape) < 1:
        raise LfsimError(f"volume shape must be (n_z, n_y, n_x) with sizes >= 1 (got {shape!r})")
    if len(spacing) != 3 or min(spacing) <= 0:
        raise LfsimError(f"voxel spacing must be three numbers > 0 (x, y, z) (got {spacing!r})")
    return np.asarray(shape[::-1], dtype=np.float64) * np.asarray(spacing, dtype=np.float64)


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r
