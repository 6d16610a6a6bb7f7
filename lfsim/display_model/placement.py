"""Where the volume sits in the display: index space -> model unit cube -> display metres.

Three frames, positions always ``(x, y, z)``:

* **index**: continuous voxel coordinates of a ``(z, y, x)`` volume of shape ``(n_z, n_y, n_x)``;
  voxel ``[k, j, i]`` covers ``[i, i+1] x [j, j+1] x [k, k+1]``, its centre at ``+0.5`` (the
  convention of Dr.Jit textures, whose ``[0, 1]`` coordinate is ``index / n``).
* **model**: the volume's box centred at the origin with its longest physical side 1 (aspect from
  the voxel spacing), so it fits the unit cube ``[-1/2, 1/2]^3``. Index ``+y`` stays model ``+y``;
  rotate the placement if the data's rows run downwards.
* **display**: metres, screen frame of SPEC §1. ``display = T(position) R(rotation) S(scale) O model``
  where ``O`` is the volume's own turn (:attr:`Placement.orientation`: a patient-frame volume
  seen upright from the front, :func:`lfsim.renderer.camera.view_rotation`; identity otherwise).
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
    orientation : 3x3 rows or None
        The volume's own turn ``O``, applied to the model before ``rotation`` (about the model's
        centre): columns are the display directions of the index axes x, y, z before the
        placement's rotation, as :func:`lfsim.renderer.camera.view_rotation` gives them for a
        store (a patient-frame volume upright, facing +z). Orthogonal (det ±1: a left-handed
        array keeps its reflection, so the picture is not mirrored). ``None``: the store's own,
        filled in where the placement meets a store (:func:`lfsim.display_model.lightfield.
        for_store`); identity where no store is known.
    """

    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rotation_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 0.5
    orientation: tuple[tuple[float, float, float], ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", vector(self.position, "placement.position", 3,
                                                    unit="(x, y, z; m)"))
        object.__setattr__(self, "rotation_deg", vector(self.rotation_deg,
                                                        "placement.rotation_deg", 3, unit="(deg)"))
        object.__setattr__(self, "scale", number(self.scale, "placement.scale", lo=0,
                                                 lo_open=True, unit="m"))
        if self.orientation is not None:
            object.__setattr__(self, "orientation", _orientation(self.orientation))

    # -- transforms ------------------------------------------------------------------------
    @property
    def rotation(self) -> np.ndarray:
        """The 3x3 rotation ``R = Rz Ry Rx``."""
        rx, ry, rz = (math.radians(a) for a in self.rotation_deg)
        return _rot(2, rz) @ _rot(1, ry) @ _rot(0, rx)

    @property
    def turn(self) -> np.ndarray:
        """The 3x3 ``R O``: the placement's rotation after the volume's own turn."""
        o = np.eye(3) if self.orientation is None else np.asarray(self.orientation)
        return self.rotation @ o

    def model_to_display(self) -> np.ndarray:
        """4x4 homogeneous transform model -> display (``T R S O``)."""
        m = np.eye(4)
        m[:3, :3] = self.turn * self.scale
        m[:3, 3] = self.position
        return m

    def display_to_model(self) -> np.ndarray:
        """4x4 homogeneous transform display -> model (exact inverse of :meth:`model_to_display`;
        ``R O`` is orthogonal, so its inverse is its transpose)."""
        m = np.eye(4)
        m[:3, :3] = self.turn.T / self.scale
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
            margin: float = 0.9, orientation=None) -> Placement:
        """The largest placement centred at the screen centre that fits the workspace.

        The workspace is the box of the screen's width and height and ``depth`` metres in ``z``
        (default: the screen height), centred on the screen; the turned (``orientation``, then
        ``rotation_deg``) model's bounding box is scaled to ``margin`` times the tightest of the
        three.
        """
        depth = display.screen_height if depth is None else depth
        if not (depth > 0 and 0 < margin <= 1):
            raise LfsimError(f"fit: depth must be > 0 m and margin in (0, 1] "
                             f"(got depth={depth!r}, margin={margin!r})")
        box = _extent(shape, spacing) / _extent(shape, spacing).max()     # model box, (x, y, z)
        r = cls(rotation_deg=rotation_deg, orientation=orientation).turn
        extent = np.abs(r) @ box                                          # rotated bounding box
        room = np.array([display.screen_width, display.screen_height, depth])
        return cls(rotation_deg=rotation_deg, scale=float(margin * np.min(room / extent)),
                   orientation=orientation)

    def with_orientation(self, orientation) -> Placement:
        """This placement with the volume's own turn ``orientation`` (3x3; ``None`` unsets it)."""
        return Placement(self.position, self.rotation_deg, self.scale, orientation)

    # -- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        """``{'position': [x, y, z], 'rotation_deg': [rx, ry, rz], 'scale': s}`` (m, deg, m),
        plus ``'orientation': [[...], [...], [...]]`` (rows of ``O``) when it is set."""
        d = {"position": list(self.position), "rotation_deg": list(self.rotation_deg),
             "scale": self.scale}
        if self.orientation is not None:
            d["orientation"] = [list(row) for row in self.orientation]
        return d

    @classmethod
    def from_dict(cls, d, source: str = "placement") -> Placement:
        """Inverse of :meth:`to_dict`; a missing or unknown key is an :class:`LfsimError`."""
        p = take(d, source)
        out = cls(p.vector("position", 3), p.vector("rotation_deg", 3), p.number("scale", lo=0,
                                                                              lo_open=True),
                  p.raw("orientation", None))    # a record from before orientation: the store's
        p.report_unused()
        return out

    def __repr__(self) -> str:
        p, r = self.position, self.rotation_deg
        turn = ("" if self.orientation is None else ", orientation=" + "/".join(
            ",".join(f"{c:g}" for c in row) for row in self.orientation))
        return (f"Placement(position=({p[0]:g}, {p[1]:g}, {p[2]:g}) m, "
                f"rotation_deg=({r[0]:g}, {r[1]:g}, {r[2]:g}), scale={self.scale:g} m{turn})")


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


def _orientation(value) -> tuple[tuple[float, float, float], ...]:
    """``value`` as three rows of three floats, checked orthogonal (``O Oᵀ = I`` to 1e-6)."""
    try:
        o = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        o = np.zeros(0)
    if o.shape != (3, 3) or not np.isfinite(o).all() or not np.allclose(o @ o.T, np.eye(3),
                                                                         atol=1e-6):
        raise LfsimError(f"placement.orientation must be an orthogonal 3x3 matrix (rows), e.g. "
                         f"[[1, 0, 0], [0, 1, 0], [0, 0, 1]] (got {value!r})")
    return tuple(tuple(float(c) for c in row) for row in o)


def _rot(axis: int, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r
