"""Projector poses and the pixel -> screen-point map of each projector.

The seed does not give the layout (SPEC §1); this is the default we build:

* **Row.** ``N`` projectors in a horizontal row at the height of the screen centre, ``D`` metres
  behind it, ordered left to right. ``layout = "line"``: on the line ``z = -D`` with even spacing
  ``d``; by default ``d = 2 D tan(FOV/2) / N``, so the ``N`` cells of the row span exactly the
  display's field of view seen from the screen centre (mean angular pitch ``FOV / N``; the pitch
  is ``d / D`` at the centre and ``cos^2`` smaller at the ends). ``layout = "arc"``: on the circle
  of radius ``D`` about the screen centre, angles ``theta_k = (k - (N-1)/2) * alpha`` with
  ``alpha = FOV / N`` (or ``spacing / D``), so the pitch is exactly ``alpha``.
* **Frusta.** Every projector's image exactly covers the screen rectangle. Its image plane is
  parallel to the screen (looking along ``+z``, up ``+y``) with a shifted, off-axis frustum, as a
  lens-shift projector or a calibrated, warped image gives; on the arc this holds too (the
  calibration removes the keystone). So pixel ``(i, j)`` (column ``i`` from the left, row ``j``
  from the top, centres at integers) lands on the same uniform grid of screen points for all
  projectors: ``P = (-W/2 + (i + 1/2) W/n_x,  H/2 - (j + 1/2) H/n_y,  0)``.
* **Distance.** ``D`` is given, or derived from the lens field of view ``f`` that an on-axis
  projector needs to cover the screen width: ``D = (W/2) / tan(f/2)`` (see :mod:`.display`).
* **Side mirrors** (``mirrors = true``): vertical mirrors on the planes ``x = +-W/2`` between the
  row and the screen fold the row. A projector whose position ``E`` above lies beyond a mirror is
  physically at the mirror image ``E' = (+-W - E_x, E_y, E_z)``; all its light reaches the screen
  by one reflection, so, seen from the screen, it *is* a projector at ``E`` (its physical image is
  the virtual one flipped left-right). Rays (Eq. 1) and the observer use ``E``.

Coverage: choosing the spacing
------------------------------
The default spacing spans the FOV *from the screen centre* only. Seen from a screen point ``X``,
the projector whose beam leaves towards angle ``theta`` stands at ``E_x = X_x - D tan(theta)``, so
for the full FOV from *every* screen point (as a HoloVizio emits) the row must reach
``R = W/2 + D tan(FOV/2)`` on both sides: ``d = (W + 2 D tan(FOV/2)) / N``. With the default,
an eye at ``V`` of the ``holovizio72`` preset saw only the middle 61 % of the screen lit. The
outer part of such a row lies beyond the screen edges; side mirrors fold it back (one reflection
while ``R <= 3W/2``, i.e. ``D <= W / tan(FOV/2)``). On a line, every screen point sees the row
uniformly in slope, pitch ``p = d / D`` in ``tan(angle)``, so a Gaussian lobe of slope FWHM
``2 tan(Phi/2) = 1.2 p`` sums to a ripple of about 1 % (``+-2 exp(-3.56 (w/p)^2)``). The presets
use these rules and give their derivation (``presets/*.toml``); :meth:`.Display.viewing_zone`
gives the eyes that then see the whole screen lit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import LfsimError

if TYPE_CHECKING:
    from .display import Display


@dataclass(frozen=True)
class Projector:
    """One projector of the row.

    Attributes
    ----------
    index : int
        0 .. N-1, left to right.
    position : tuple of float
        Centre of projection ``E = (x, y, z)`` in metres, ``z < 0`` (virtual if mirrored).
    physical_position : tuple of float
        Where the hardware sits; equals ``position`` unless a side mirror folds it.
    angle : float
        Direction of ``E`` seen from the screen centre, radians from the ``-z`` axis (+ to the right).
    resolution : tuple of int
        ``(n_x, n_y)`` pixels.
    screen_size : tuple of float
        ``(W, H)`` of the screen it covers, metres.
    mirrored : bool
        True if the light reaches the screen through a side mirror.
    """

    index: int
    position: tuple[float, float, float]
    physical_position: tuple[float, float, float]
    angle: float
    resolution: tuple[int, int]
    screen_size: tuple[float, float]
    mirrored: bool = False

    @property
    def orientation(self) -> np.ndarray:
        """Rotation projector -> display frame, (3, 3); columns: right, up, forward (towards the
        screen). The image plane is parallel to the screen, so this is the identity."""
        return np.eye(3)

    @property
    def frustum(self) -> tuple[float, float, float, float]:
        """Off-axis frustum ``(left, right, bottom, top)`` as tangents at unit distance along the
        forward axis, chosen so the image exactly covers the screen."""
        (ex, ey, ez), (w, h) = self.position, self.screen_size
        d = -ez
        return ((-w / 2 - ex) / d, (w / 2 - ex) / d, (-h / 2 - ey) / d, (h / 2 - ey) / d)

    @property
    def lens_fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the frustum in degrees."""
        l, r, b, t = self.frustum
        return (math.degrees(math.atan(r) - math.atan(l)), math.degrees(math.atan(t) - math.atan(b)))

    def pixel_to_screen(self, i, j) -> np.ndarray:
        """Screen point ``P`` (z = 0) hit by pixel ``(i, j)``; arrays broadcast, shape (..., 3), m."""
        return pixel_to_screen(i, j, self.resolution, self.screen_size)

    def screen_to_pixel(self, p) -> tuple[np.ndarray, np.ndarray]:
        """Continuous pixel coordinates ``(i, j)`` (centres at integers) of screen points ``p``
        (..., 3) or (..., 2); the inverse of :meth:`pixel_to_screen`."""
        p = np.asarray(p, dtype=np.float64)
        (nx, ny), (w, h) = self.resolution, self.screen_size
        return (p[..., 0] + w / 2) * nx / w - 0.5, (h / 2 - p[..., 1]) * ny / h - 0.5

    def beam(self, i, j) -> np.ndarray:
        """Unit direction of pixel ``(i, j)``'s beam ``E -> P``, shape (..., 3)."""
        d = self.pixel_to_screen(i, j) - np.asarray(self.position)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def pixel_to_screen(i, j, resolution: tuple[int, int], screen_size: tuple[float, float]) -> np.ndarray:
    """The uniform pixel -> screen map shared by all projectors (see the module docstring).

    ``i`` is the column (0 at the left), ``j`` the row (0 at the top); returns (..., 3) metres.
    """
    (nx, ny), (w, h) = resolution, screen_size
    i, j = np.broadcast_arrays(np.asarray(i, dtype=np.float64), np.asarray(j, dtype=np.float64))
    return np.stack([-w / 2 + (i + 0.5) * (w / nx), h / 2 - (j + 0.5) * (h / ny), np.zeros_like(i)],
                    axis=-1)


def row_angles(display: Display) -> np.ndarray:
    """Angle of each projector seen from the screen centre, radians, shape (N,)."""
    n, dist = display.projector_count, display.projector_distance
    k = np.arange(n) - (n - 1) / 2
    if display.layout == "line":
        spacing = display.projector_spacing or 2 * dist * math.tan(display.fov / 2) / n
        return np.arctan(k * spacing / dist)
    pitch = display.projector_spacing / dist if display.projector_spacing else display.fov / n
    return k * pitch


def row_positions(display: Display) -> np.ndarray:
    """Centres of projection ``E`` before mirror folding, shape (N, 3), metres."""
    theta, dist = row_angles(display), display.projector_distance
    if display.layout == "line":
        x, z = dist * np.tan(theta), np.full_like(theta, -dist)
    else:
        x, z = dist * np.sin(theta), -dist * np.cos(theta)
    return np.stack([x, np.zeros_like(x), z], axis=-1)


def check_layout(display: Display) -> None:
    """Raise :class:`LfsimError` if the row cannot be built (called by ``Display`` validation)."""
    theta = row_angles(display)
    if display.layout == "arc" and np.abs(theta).max() >= math.pi / 2:
        raise LfsimError("projectors.spacing is too large for an arc: the outer projectors would "
                         "reach the screen plane (|angle| >= 90 deg); reduce it")
    if display.layout == "line" and np.abs(theta).max() >= math.radians(89.0):
        raise LfsimError("projectors.spacing is too large: the row would reach beyond 89 deg "
                         "seen from the screen centre; reduce it")
    if display.mirrors:
        reach = np.abs(row_positions(display)[:, 0]).max()
        if reach > 1.5 * display.screen_width:
            raise LfsimError(f"projectors.mirrors: the row reaches x = +-{reach:.3g} m, beyond "
                             f"1.5 screen widths ({1.5 * display.screen_width:.3g} m), which would "
                             "need more than one reflection; use a smaller spacing or fov_deg")


def projector_row(display: Display) -> tuple[Projector, ...]:
    """All projectors of ``display``, left to right (see the module docstring for the layout)."""
    half_w = display.screen_width / 2
    out = []
    for k, (e, theta) in enumerate(zip(row_positions(display), row_angles(display))):
        phys, mirrored = e.copy(), False
        if display.mirrors and abs(e[0]) > half_w:
            phys[0], mirrored = math.copysign(display.screen_width, e[0]) - e[0], True
        out.append(Projector(index=k, position=tuple(float(v) for v in e),
                             physical_position=tuple(float(v) for v in phys), angle=float(theta),
                             resolution=display.projector_resolution,
                             screen_size=display.screen_size, mirrored=mirrored))
    return tuple(out)
