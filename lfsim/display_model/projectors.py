"""Projector poses, side mirrors, and the per-pixel centre of projection of each projector.

The seed does not give the layout (SPEC §1). Two families are built here; :mod:`.display` holds the
configuration and :meth:`.Display.design` derives a layout from the projector count.

Unfolded images and the per-pixel centre
----------------------------------------
Every projector has an image plane parallel to the screen (looking along ``+z``, up ``+y``) and an
*unfolded* centre of projection ``C`` (:attr:`Projector.position`). Ignoring the side mirrors, pixel
``(i, j)`` (column ``i`` from the left, row ``j`` from the top, centres at integers) would land on
the screen plane at the unfolded point

    x_u = u0 + (i + 1/2) (u1 - u0) / n_x,     y = H/2 - (j + 1/2) H / n_y,     z = 0,

with ``[u0, u1]`` the projector's unfolded range (:attr:`Projector.unfolded_range`). Side mirrors on
the planes ``x = +-W/2`` (between the row and the screen) fold that point back onto the screen: a
reflection across ``x = W/2`` maps ``x -> W - x``, across ``x = -W/2`` maps ``x -> -W - x``, so any
number of reflections is the triangle wave (:func:`fold`)

    m = floor((x_u + W/2) / W),   s = (-1)^m,   P_x = s (x_u - m W)      (|m| reflections).

The same isometry applied to ``C`` gives the pixel's centre of projection seen from the screen,
``E'_x = s (C_x - m W)`` (``E'_y = C_y``, ``E'_z = C_z``): :meth:`Projector.pixel_centres`. Eq. 1
rays (:mod:`.rays`), the light-field renderer, the analytic observer and the Mitsuba scene all use
this per-pixel ``E'`` and ``P``. A reflected part of an image is flipped left-right on the screen.

Layouts
-------
* **Split** (``projectors.split = true``, the ``holovizio72`` preset; the seed's display). ``N``
  physical projectors in a row spanning the screen width, ``C_x = (k + 1/2) W/N - W/2`` on the
  line ``z = -D``, each on-axis with a frustum as wide as the screen at the screen plane:
  ``[u0, u1] = [C_x - W/2, C_x + W/2]``, lens FOV ``2 atan(W / (2 D))``. Where the beam passes an
  edge of the screen it meets a mirror first, so every projector's image is *split* into a direct
  part (centre ``C``) and a reflected part (centre ``+-W - C_x``). Seen from the screen the ``2N``
  centres form a uniform virtual row ``-W + (n + 1/2) W/N``, ``n = 0 .. 2N-1``, over ``[-W, W]``
  (the direct ones fill ``[-W/2, W/2]``, those folded by the right mirror ``[W/2, W]``, by the left
  one ``[-W, -W/2]``). The virtual centre at ``E'`` lights the screen points ``X`` with
  ``|X_x - E'_x| <= W/2`` (the projector's frustum, unfolded), so every screen point receives
  exactly the ``N`` centres within ``W/2`` of it (a projector near a mirror may reach one point
  twice, directly and reflected; the far one not at all): beam slopes ``(X_x - E'_x)/D`` in
  ``[-W/(2D), W/(2D)]`` at the uniform pitch ``p = W / (N D)``. With ``D = W / (2 tan(FOV/2))``
  that is exactly the display's FOV from every screen point, at ``p = 2 tan(FOV/2) / N``
  (0.742 deg for 72 projectors and 50 deg).
* **Whole-screen** (``split = false``, the ``unsplit72`` and ``small`` presets; the model before
  the split). Every projector's image exactly covers the screen, ``[u0, u1] = [-W/2, W/2]``, with
  a shifted (off-axis) frustum as a lens-shift projector or a calibrated, warped image gives.
  ``layout = "line"``: on ``z = -D`` with even spacing ``d`` (default ``2 D tan(FOV/2) / N``, the
  FOV seen from the screen centre only); ``layout = "arc"``: on the circle of radius ``D`` about
  the screen centre at angles ``(k - (N-1)/2) alpha``, ``alpha = FOV / N`` (or ``spacing / D``).
  Whole-screen side mirrors (``mirrors = true``) fold a centre ``C`` beyond ``|x| = W/2`` once: the
  hardware sits at the mirror image ``+-W - C_x`` (:attr:`Projector.physical_position`) and all its
  light arrives from ``C``. For the full FOV from every screen point the row must reach
  ``R = W/2 + D tan(FOV/2)``, ``d = (W + 2 D tan(FOV/2)) / N``, pitch ``d / D`` (1.117 deg for 72
  projectors at D = 3.40 m, the deepest row one reflection allows): the split layout has 1.5x the
  angular density from the same 72 projectors.

Mirror API (for drawing the rig and for the Mitsuba scene)
----------------------------------------------------------
:attr:`.Display.mirror_planes` gives the side mirrors as :class:`MirrorPlane` rectangles (plane
``x = x``, normal into the cabinet, ``y`` and ``z`` extents, :meth:`MirrorPlane.corners`,
:meth:`MirrorPlane.reflect`); :meth:`.Display.virtual_centres` the :class:`VirtualCentre` row seen
from the screen (which projector, how many reflections, the screen interval it lights);
:attr:`Projector.physical_position` where the hardware sits. These names are stable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import LfsimError

if TYPE_CHECKING:
    from .display import Display


# -- the fold ------------------------------------------------------------------------------------
def fold(x_u, width: float):
    """Fold unfolded screen-plane ``x`` (m, array) between mirrors at ``+-width/2``.

    Returns ``(P_x, s, m)``: the real screen ``x``, the sign ``s = (-1)^m`` of the isometry
    ``x -> s (x - m W)`` and the signed reflection count ``m`` (0: direct, 1: right mirror once,
    -1: left mirror once, 2: right then left, ...). Apply the same isometry to the centre.
    """
    x_u = np.asarray(x_u, dtype=np.float64)
    m = np.floor((x_u + width / 2) / width)
    s = 1.0 - 2.0 * np.mod(m, 2.0)
    return s * (x_u - m * width), s, m


@dataclass(frozen=True)
class MirrorPlane:
    """A side mirror: the rectangle ``x = x``, ``y`` in ``y_range``, ``z`` in ``z_range`` (m).

    ``normal`` is the unit normal pointing into the cabinet (towards the projectors' side).
    """

    x: float
    normal: tuple[float, float, float]
    y_range: tuple[float, float]
    z_range: tuple[float, float]

    def reflect(self, p) -> np.ndarray:
        """Mirror image of points ``p`` (..., 3) across the plane, metres."""
        q = np.array(p, dtype=np.float64)
        q[..., 0] = 2.0 * self.x - q[..., 0]
        return q

    def corners(self) -> np.ndarray:
        """The rectangle's corners, (4, 3) metres, in order around it (for drawing)."""
        (y0, y1), (z0, z1) = self.y_range, self.z_range
        return np.array([[self.x, y0, z0], [self.x, y1, z0], [self.x, y1, z1], [self.x, y0, z1]])


@dataclass(frozen=True)
class VirtualCentre:
    """One centre of projection seen from the screen: projector ``projector`` directly
    (``reflections == 0``) or through the side mirrors.

    ``position`` is ``E'`` (m). A screen point ``X`` with ``screen_range[0] <= X_x <=
    screen_range[1]`` is lit from it by the projector's unfolded point ``x_u = sign * X_x + shift``
    (see the module docstring: ``shift = m W``, ``sign = (-1)^m``).
    """

    projector: int
    position: tuple[float, float, float]
    reflections: int
    sign: float
    shift: float
    screen_range: tuple[float, float]


# -- the projector ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Projector:
    """One projector of the row.

    Attributes
    ----------
    index : int
        0 .. N-1, left to right.
    position : tuple of float
        Unfolded centre of projection ``C = (x, y, z)`` in metres, ``z < 0``: the centre of the
        frustum :attr:`frustum`; the physical position for a split layout, the virtual one for a
        whole-screen projector folded by a mirror. A pixel's own centre is :meth:`pixel_centres`.
    physical_position : tuple of float
        Where the hardware sits; equals ``position`` unless a whole-screen mirror folds it.
    angle : float
        Direction of ``C`` seen from the screen centre, radians from the ``-z`` axis (+ right).
    resolution : tuple of int
        ``(n_x, n_y)`` pixels.
    screen_size : tuple of float
        ``(W, H)`` of the screen, metres.
    mirrored : bool
        True if some of its light reaches the screen through a side mirror.
    unfolded_range : tuple of float or None
        ``(u0, u1)``: where the image's left and right edges land on the screen plane, unfolded
        (m); ``None`` means the screen, ``(-W/2, W/2)``.
    folds : bool
        Side mirrors fold the unfolded image (off: no mirrors, the image must lie on the screen).
    """

    index: int
    position: tuple[float, float, float]
    physical_position: tuple[float, float, float]
    angle: float
    resolution: tuple[int, int]
    screen_size: tuple[float, float]
    mirrored: bool = False
    unfolded_range: tuple[float, float] | None = None
    folds: bool = False

    @property
    def image_range(self) -> tuple[float, float]:
        """``(u0, u1)`` in metres (:attr:`unfolded_range`, or the screen's width)."""
        w = self.screen_size[0]
        return self.unfolded_range or (-w / 2, w / 2)

    @property
    def orientation(self) -> np.ndarray:
        """Rotation projector -> display frame, (3, 3); columns: right, up, forward (towards the
        screen). The image plane is parallel to the screen, so this is the identity."""
        return np.eye(3)

    @property
    def frustum(self) -> tuple[float, float, float, float]:
        """Frustum ``(left, right, bottom, top)`` about :attr:`position`, as tangents at unit
        distance along the forward axis: the unfolded image ``[u0, u1] x [-H/2, H/2]``."""
        (ex, ey, ez), (_, h) = self.position, self.screen_size
        (u0, u1), d = self.image_range, -ez
        return ((u0 - ex) / d, (u1 - ex) / d, (-h / 2 - ey) / d, (h / 2 - ey) / d)

    @property
    def lens_fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the frustum in degrees."""
        l, r, b, t = self.frustum
        return (math.degrees(math.atan(r) - math.atan(l)), math.degrees(math.atan(t) - math.atan(b)))

    def unfolded_point(self, i, j) -> np.ndarray:
        """Where pixel ``(i, j)``'s beam from :attr:`position` meets ``z = 0`` without mirrors,
        (..., 3) metres."""
        return pixel_to_screen(i, j, self.resolution, self.screen_size, self.image_range)

    def pixel_centres(self, i, j) -> tuple[np.ndarray, np.ndarray]:
        """``(E', P)``, each (..., 3) metres: the centre of projection pixel ``(i, j)``'s light
        comes from as seen from the screen (``C`` or a mirror image of it), and the screen point
        it lights (see the module docstring)."""
        p = self.unfolded_point(i, j)
        e = np.broadcast_to(np.asarray(self.position, dtype=np.float64), p.shape).copy()
        if self.folds:
            p[..., 0], s, m = fold(p[..., 0], self.screen_size[0])
            e[..., 0] = s * (e[..., 0] - m * self.screen_size[0])
        return e, p

    def pixel_to_screen(self, i, j) -> np.ndarray:
        """Screen point ``P`` (z = 0) lit by pixel ``(i, j)``, after the mirrors; (..., 3), m."""
        return self.pixel_centres(i, j)[1]

    def screen_to_pixel(self, p) -> tuple[np.ndarray, np.ndarray]:
        """Continuous pixel coordinates ``(i, j)`` (centres at integers) of *unfolded* points
        ``p`` (..., 3) or (..., 2); the inverse of :meth:`unfolded_point` (on a whole-screen
        projector, of :meth:`pixel_to_screen`)."""
        p = np.asarray(p, dtype=np.float64)
        (nx, ny), (_, h), (u0, u1) = self.resolution, self.screen_size, self.image_range
        return (p[..., 0] - u0) * nx / (u1 - u0) - 0.5, (h / 2 - p[..., 1]) * ny / h - 0.5

    def beam(self, i, j) -> np.ndarray:
        """Unit direction in which pixel ``(i, j)``'s light arrives at its screen point,
        ``(P - E') / |P - E'|``, shape (..., 3)."""
        e, p = self.pixel_centres(i, j)
        d = p - e
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def pixel_to_screen(i, j, resolution: tuple[int, int], screen_size: tuple[float, float],
                    image_range: tuple[float, float] | None = None) -> np.ndarray:
    """The uniform pixel -> screen-plane map of an (unfolded) image spanning ``image_range``
    horizontally (default the screen, ``(-W/2, W/2)``) and the screen's height.

    ``i`` is the column (0 at the left), ``j`` the row (0 at the top); returns (..., 3) metres.
    """
    (nx, ny), (w, h) = resolution, screen_size
    u0, u1 = image_range or (-w / 2, w / 2)
    i, j = np.broadcast_arrays(np.asarray(i, dtype=np.float64), np.asarray(j, dtype=np.float64))
    return np.stack([u0 + (i + 0.5) * ((u1 - u0) / nx), h / 2 - (j + 0.5) * (h / ny),
                     np.zeros_like(i)], axis=-1)


# -- the row ---------------------------------------------------------------------------------------
def default_spacing(display: Display) -> float:
    """Projector spacing (m) when ``projectors.spacing`` is not given: ``W / N`` for a split
    layout (the row spans the screen width), else ``2 D tan(FOV/2) / N`` (line; the FOV from the
    screen centre) or the arc length ``D FOV / N`` (arc)."""
    n, dist = display.projector_count, display.projector_distance
    if display.split:
        return display.screen_width / n
    if display.layout == "line":
        return 2 * dist * math.tan(display.fov / 2) / n
    return dist * display.fov / n


def row_angles(display: Display) -> np.ndarray:
    """Angle of each projector's centre seen from the screen centre, radians, shape (N,)."""
    n, dist = display.projector_count, display.projector_distance
    k = np.arange(n) - (n - 1) / 2
    spacing = display.projector_spacing or default_spacing(display)
    if display.layout == "line":
        return np.arctan(k * spacing / dist)
    return k * spacing / dist


def row_positions(display: Display) -> np.ndarray:
    """Unfolded centres of projection ``C``, shape (N, 3), metres."""
    theta, dist = row_angles(display), display.projector_distance
    if display.layout == "line":
        x, z = dist * np.tan(theta), np.full_like(theta, -dist)
    else:
        x, z = dist * np.sin(theta), -dist * np.cos(theta)
    return np.stack([x, np.zeros_like(x), z], axis=-1)


def check_layout(display: Display) -> None:
    """Raise :class:`LfsimError` if the row cannot be built (called by ``Display`` validation)."""
    theta, w = row_angles(display), display.screen_width
    if display.layout == "arc" and np.abs(theta).max() >= math.pi / 2:
        raise LfsimError("projectors.spacing is too large for an arc: the outer projectors would "
                         "reach the screen plane (|angle| >= 90 deg); reduce it")
    if display.layout == "line" and np.abs(theta).max() >= math.radians(89.0):
        raise LfsimError("projectors.spacing is too large: the row would reach beyond 89 deg "
                         "seen from the screen centre; reduce it")
    reach = np.abs(row_positions(display)[:, 0]).max()
    if display.split:
        if not display.mirrors:
            raise LfsimError("projectors.split needs projectors.mirrors = true: the part of each "
                             "image beyond the screen edges would be lost, leaving the edges "
                             "with fewer beams")
        if reach >= w / 2:
            raise LfsimError(f"projectors.spacing: a split row reaches x = +-{reach:.3g} m, "
                             f"outside the mirrors at +-{w / 2:.3g} m; use spacing <= W / count "
                             f"({w / display.projector_count:.4g} m)")
    elif display.mirrors and reach > 1.5 * w:
        raise LfsimError(f"projectors.mirrors: the row reaches x = +-{reach:.3g} m, beyond "
                         f"1.5 screen widths ({1.5 * w:.3g} m), which would "
                         "need more than one reflection; use a smaller spacing or fov_deg")


def projector_row(display: Display) -> tuple[Projector, ...]:
    """All projectors of ``display``, left to right (see the module docstring for the layouts)."""
    w = display.screen_width
    out = []
    for k, (e, theta) in enumerate(zip(row_positions(display), row_angles(display))):
        phys, mirrored, rng = e.copy(), False, None
        if display.split:
            rng = (float(e[0] - w / 2), float(e[0] + w / 2))
            mirrored = True                         # every image reaches past an edge
        elif display.mirrors and abs(e[0]) > w / 2:
            phys[0], mirrored = math.copysign(w, e[0]) - e[0], True
        out.append(Projector(index=k, position=tuple(float(v) for v in e),
                             physical_position=tuple(float(v) for v in phys), angle=float(theta),
                             resolution=display.projector_resolution,
                             screen_size=display.screen_size, mirrored=mirrored,
                             unfolded_range=rng, folds=display.split))
    return tuple(out)


def mirror_planes(display: Display) -> tuple[MirrorPlane, ...]:
    """The side mirrors ``x = -W/2`` (left) and ``x = +W/2`` (right), or ``()`` without mirrors.

    Each spans the screen's height and runs from the screen (z = 0) back to the deepest centre of
    projection; a beam from a projector between the mirrors to the screen meets them inside that
    rectangle (its height stays within the screen's, as the projectors sit at ``y`` = 0).
    """
    if not display.mirrors:
        return ()
    w, h = display.screen_size
    depth = max(-p.physical_position[2] for p in display.projectors)
    return tuple(MirrorPlane(x=sx * w / 2, normal=(-sx, 0.0, 0.0), y_range=(-h / 2, h / 2),
                             z_range=(-depth, 0.0)) for sx in (-1.0, 1.0))


def virtual_centres(display: Display) -> tuple[VirtualCentre, ...]:
    """Every centre of projection seen from the screen, sorted left to right by angle from the
    screen centre; one per projector and reflection count its image reaches (module docstring)."""
    w = display.screen_width
    out = []
    for p in display.projectors:
        u0, u1 = p.image_range
        cells = range(int(np.floor((u0 + w / 2) / w)), int(np.floor((u1 + w / 2) / w)) + 1) \
            if p.folds else (0,)
        for m in cells:
            a, b = max(u0, m * w - w / 2), min(u1, m * w + w / 2)
            if b <= a:
                continue
            s = 1.0 - 2.0 * (m % 2)
            lo, hi = sorted((s * (a - m * w), s * (b - m * w)))
            cx, cy, cz = p.position
            out.append(VirtualCentre(projector=p.index, position=(s * (cx - m * w), cy, cz),
                                     reflections=abs(m), sign=s, shift=float(m * w),
                                     screen_range=(float(lo), float(hi))))
    return tuple(sorted(out, key=lambda c: math.atan2(c.position[0], -c.position[2])))
