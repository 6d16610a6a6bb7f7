"""The observer's eye: where it may stand, the pinhole it looks through, and the eye model.

Pinhole (:class:`EyeCamera`). An eye is a pinhole at ``position`` looking at ``target`` (default
the screen centre) with ``y`` up. Its field of view ``fov_x_deg`` is **horizontal** (the vertical
one, ``fov_y_deg``, follows from the image aspect; ``fov_deg`` is the deprecated keyword). It is a
:class:`lfsim.camera.Camera`, and its pixel rays are the one construction of
:func:`lfsim.camera.pixel_directions`, which follows Mitsuba's ``perspective`` sensor
exactly: pixel ``(x, y)`` (column from the left, row from the top, centres at ``+ 1/2``) looks
along ``left * (1 - 2u) t_x + up * (1 - 2v) t_y + forward`` with ``u = (x + 1/2) / W``,
``v = (y + 1/2) / H``, ``t_x = tan(fov_x / 2)`` and ``t_y = t_x H / W``, where
``left = normalize(up x forward)`` (``= -right``); so the analytic predictor and the Mitsuba
scene see the same rays. :meth:`EyeCamera.at_acuity` sizes the image so that a pixel at the image centre subtends
one arcminute (the resolving power of a normal eye).

Eye model (:class:`Eye`, :class:`EyePair`). A thin-lens eye with a pupil of diameter ``A``
(default 4 mm), focused on a plane perpendicular to its axis (at the screen, or through a given
depth), built from pinholes so that it works with any per-pinhole predictor (analytic, Mitsuba,
ideal): the eye's image is the average of the pinhole images from ``n`` points on the pupil disc,
each shifted so that the focus plane maps to the same image point. See :class:`Eye` for the
derivation and the circle of confusion, ``c = A |1/f - 1/d|`` radians. :class:`EyePair` places
two such eyes an interocular distance apart (default 63 mm), both converging on the target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..camera import (_UNSET, deprecated_fov, fov_pair, pinhole_directions, pinhole_footprint,
                      pinhole_rays, project_points)
from ..errors import LfsimError

#: eyes closer to the screen than this (m) are not a sensible viewing position
MIN_DISTANCE = 0.01
#: ... nor farther from the screen centre than this (m)
MAX_DISTANCE = 50.0


def check_eye_positions(eyes) -> np.ndarray:
    """Validate eye positions and return them as float64 ``(K, 3)`` (``(x, y, z)``, metres).

    Raises :class:`LfsimError` for a non-finite coordinate, an eye on or behind the screen
    (``z <= 0``; projectors are behind it), closer than ``MIN_DISTANCE`` to the screen plane or
    farther than ``MAX_DISTANCE`` from the screen centre.
    """
    a = np.asarray(eyes, dtype=np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
        raise LfsimError(f"eye positions must be (x, y, z) triples in metres, shape (K, 3) "
                         f"(got shape {np.shape(eyes)})")
    for e in a:
        where = f"eye at ({e[0]:g}, {e[1]:g}, {e[2]:g}) m"
        if not np.all(np.isfinite(e)):
            raise LfsimError(f"{where}: coordinates must be finite numbers")
        if e[2] <= 0:
            raise LfsimError(f"{where} is on or behind the screen (z <= 0); observers stand in "
                             "front of it: give z > 0")
        if e[2] < MIN_DISTANCE:
            raise LfsimError(f"{where} is closer than {MIN_DISTANCE:g} m to the screen; move it "
                             "back (z >= 0.01)")
        if np.linalg.norm(e) > MAX_DISTANCE:
            raise LfsimError(f"{where} is farther than {MAX_DISTANCE:g} m from the screen centre, "
                             "outside any sensible viewing range; move it closer")
    return a


def _fov_x(resolution, cls: str, fov_x_deg, fov_y_deg, fov_deg) -> float | None:
    """The horizontal FOV from the keywords of ``cls`` (``fov_deg``: deprecated, horizontal);
    ``None`` when none is given (auto: the whole screen)."""
    fov_x_deg = deprecated_fov(fov_deg, "x", cls, stacklevel=4, fov_x_deg=fov_x_deg,
                               fov_y_deg=fov_y_deg)
    if fov_x_deg is None and fov_y_deg is None:
        return None
    if fov_y_deg is not None and fov_x_deg is not None:
        raise LfsimError(f"{cls}: give fov_x_deg (horizontal) or fov_y_deg (vertical), not both")
    if not isinstance(fov_x_deg if fov_y_deg is None else fov_y_deg, (int, float, np.floating)):
        raise LfsimError(f"eye fov must be in (0, 180) degrees or None (got "
                         f"{fov_x_deg if fov_y_deg is None else fov_y_deg!r})")
    return fov_pair(resolution, fov_x_deg=fov_x_deg, fov_y_deg=fov_y_deg)[0]


@dataclass(frozen=True, init=False)
class EyeCamera:
    """An eye looking at the screen (implements :class:`lfsim.camera.Camera`).

    Parameters
    ----------
    position : (x, y, z)
        Eye position in metres, ``z > 0`` (validated by :func:`check_eye_positions`).
    resolution : (W, H)
        Image size in pixels.
    fov_x_deg : float or None
        **Horizontal** field of view in degrees, in (0, 180); ``None``: just wide enough to see
        the whole screen (see :meth:`auto_fov_deg`; :meth:`resolved` fixes it for a screen).
        Or give ``fov_y_deg``, the vertical one (converted with the aspect). ``fov_deg`` is the
        deprecated name of ``fov_x_deg``.
    target : (x, y, z)
        Point looked at, metres (default the screen centre).
    pupil_diameter : float
        Diameter of the pupil in metres; 0 is a pinhole. Only the Mitsuba path models this pupil
        (its ``thinlens`` sensor, focused on ``target``); the analytic predictor needs a pinhole.
        For a pupil over any per-pinhole predictor use :class:`Eye`.
    """

    position: tuple[float, float, float]
    resolution: tuple[int, int] = (320, 180)
    fov_x_deg: float | None = None
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pupil_diameter: float = 0.0

    def __init__(self, position, resolution=(320, 180), fov_x_deg=None, target=(0.0, 0.0, 0.0),
                 pupil_diameter=0.0, *, fov_y_deg=None, fov_deg=_UNSET):
        pos = check_eye_positions(position)[0]
        object.__setattr__(self, "position", tuple(float(v) for v in pos))
        tgt = np.asarray(target, dtype=np.float64)
        if tgt.shape != (3,) or not np.all(np.isfinite(tgt)):
            raise LfsimError(f"eye target must be a finite (x, y, z) point (got {target!r})")
        object.__setattr__(self, "target", tuple(float(v) for v in tgt))
        if np.linalg.norm(tgt - pos) < 1e-6:
            raise LfsimError("eye target coincides with the eye position; look at the screen")
        res = resolution
        if (not isinstance(res, (tuple, list)) or len(res) != 2
                or not all(isinstance(r, (int, np.integer)) and r >= 1 for r in res)):
            raise LfsimError(f"eye resolution must be (width, height) >= 1 pixels (got {res!r})")
        object.__setattr__(self, "resolution", (int(res[0]), int(res[1])))
        object.__setattr__(self, "fov_x_deg",
                           _fov_x(self.resolution, "EyeCamera", fov_x_deg, fov_y_deg, fov_deg))
        if not (isinstance(pupil_diameter, (int, float)) and 0 <= pupil_diameter < 0.05):
            raise LfsimError(f"pupil_diameter must be in [0, 0.05) m (got {pupil_diameter!r})")
        object.__setattr__(self, "pupil_diameter", pupil_diameter)

    @property
    def fov_deg(self) -> float | None:
        """Deprecated: the horizontal field of view (:attr:`fov_x_deg`)."""
        return self.fov_x_deg

    @property
    def fov_y_deg(self) -> float | None:
        """Vertical field of view in degrees (from :attr:`fov_x_deg` and the aspect; ``None``
        while the FOV is automatic)."""
        if self.fov_x_deg is None:
            return None
        return fov_pair(self.resolution, fov_x_deg=self.fov_x_deg)[1]

    # -- the Camera interface (needs a fixed FOV: see resolved) --------------------------------
    def resolved(self, screen_size: tuple[float, float]) -> EyeCamera:
        """This eye with its FOV fixed for a screen of ``screen_size`` m (itself if given)."""
        if self.fov_x_deg is not None:
            return self
        return replace(self, fov_x_deg=self.auto_fov_deg(screen_size))

    def _fixed(self) -> None:
        if self.fov_x_deg is None:
            raise LfsimError("this EyeCamera's FOV is automatic (fov_x_deg=None); call "
                             ".resolved(screen_size) first or give fov_x_deg")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit ``(right, up, forward)``; ``right = -left`` of :meth:`frame`."""
        left, up, fwd = self.frame()
        return -left, up, fwd

    def tan_half(self) -> tuple[float, float]:
        """``(t_x, t_y)``: ``t_x = tan(fov_x / 2)``, ``t_y = t_x H / W``."""
        self._fixed()
        tx = math.tan(math.radians(self.fov_x_deg) / 2)
        return tx, tx * self.resolution[1] / self.resolution[0]

    @property
    def footprint(self):
        """The pinhole footprint ``2 t_x / W`` (:func:`~lfsim.camera.pinhole_footprint`)."""
        return pinhole_footprint(self.tan_half()[0], self.resolution[0])

    def directions_numpy(self) -> np.ndarray:
        """``(H, W, 3)`` unit directions (:func:`~lfsim.camera.pinhole_directions`)."""
        self._fixed()
        return pinhole_directions(self)

    def generate_rays(self, module):
        """All pixel rays on a Dr.Jit backend (:func:`~lfsim.camera.pinhole_rays`)."""
        self._fixed()
        return pinhole_rays(self, module)

    def project(self, points) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of world points
        (:func:`~lfsim.camera.project_points`)."""
        self._fixed()
        return project_points(self, points)

    # -- frame -------------------------------------------------------------------------------
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(left, up, forward)`` unit vectors of Mitsuba's ``look_at`` (up hint ``+y``)."""
        pos, tgt = np.asarray(self.position), np.asarray(self.target)
        fwd = (tgt - pos) / np.linalg.norm(tgt - pos)
        left = np.cross([0.0, 1.0, 0.0], fwd)
        if np.linalg.norm(left) < 1e-9:
            raise LfsimError("eye looks straight up or down; give a target in front of it")
        left /= np.linalg.norm(left)
        return left, np.cross(fwd, left), fwd

    def screen_tangents(self, screen_size: tuple[float, float]) -> tuple[float, float]:
        """Largest ``|tangent|`` of the screen corners along ``left`` and ``up`` (the half-widths
        of the image plane at unit distance that the whole screen of ``screen_size`` m needs)."""
        left, up, fwd = self.frame()
        (w, h) = screen_size
        corners = np.array([[sx * w / 2, sy * h / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        rel = corners - np.asarray(self.position)
        z = rel @ fwd
        if np.any(z <= 0):
            raise LfsimError("the screen is not entirely in front of the eye; look at the screen "
                             "centre or give fov_x_deg")
        return float(np.abs(rel @ left / z).max()), float(np.abs(rel @ up / z).max())

    def auto_fov_deg(self, screen_size: tuple[float, float], margin: float = 1.05) -> float:
        """Horizontal FOV (deg) that shows the whole screen of ``screen_size`` (m), ``margin``
        times the tightest one."""
        (W, H) = self.resolution
        tx, ty = self.screen_tangents(screen_size)
        return math.degrees(2 * math.atan(max(tx, ty * W / H) * margin))

    @classmethod
    def at_acuity(cls, position, screen_size: tuple[float, float], *,
                  target=(0.0, 0.0, 0.0), fov_x_deg: float | None = None,
                  arcmin_per_pixel: float = 1.0, margin: float = 1.05,
                  pupil_diameter: float = 0.0, fov_deg=_UNSET) -> EyeCamera:
        """A pinhole whose central pixel subtends ``arcmin_per_pixel`` (default 1 arcmin, the
        acuity of a normal eye), wide enough for the whole screen.

        The pixel pitch on the image plane at unit distance is ``theta = arcmin_per_pixel``
        (radians), so ``W = ceil(2 t_x / theta)`` and ``H = ceil(2 t_y / theta)``, where ``t_x``,
        ``t_y`` are ``margin`` times the screen's :meth:`screen_tangents` (or ``t_x`` from the
        horizontal ``fov_x_deg``; ``fov_deg`` is its deprecated name); then ``fov_x_deg`` is reset to ``2 atan(W theta / 2)`` so the pitch
        is exactly ``theta`` (pixels away from the centre subtend less, by ``cos^2`` of their
        angle: never coarser than acuity). For the ``holovizio72`` virtual observer
        ``V = (0, 0, 2)`` m this gives 2888 x 1625 px and a 45.6 deg horizontal FOV; for an eye
        at 1.5 m on the axis 3851 x 2166 px (58.5 deg).
        """
        if not (isinstance(arcmin_per_pixel, (int, float)) and 0.05 <= arcmin_per_pixel <= 60):
            raise LfsimError(f"arcmin_per_pixel must be in [0.05, 60] (got {arcmin_per_pixel!r})")
        fov_x_deg = deprecated_fov(fov_deg, "x", "EyeCamera.at_acuity", fov_x_deg=fov_x_deg)
        theta = math.radians(arcmin_per_pixel / 60.0)
        probe = cls(position, target=target, fov_x_deg=fov_x_deg)
        tx, ty = probe.screen_tangents(screen_size)
        tx = math.tan(math.radians(fov_x_deg) / 2) if fov_x_deg is not None else tx * margin
        W, H = math.ceil(2 * tx / theta - 1e-9), math.ceil(2 * ty * margin / theta - 1e-9)
        return cls(position, resolution=(W, H),
                   fov_x_deg=math.degrees(2 * math.atan(W * theta / 2)), target=target,
                   pupil_diameter=pupil_diameter)

    def fov_for(self, screen_size: tuple[float, float]) -> float:
        """The horizontal FOV in degrees used for this eye on a screen of ``screen_size``."""
        return self.fov_x_deg if self.fov_x_deg is not None else self.auto_fov_deg(screen_size)

    def ray_directions(self, screen_size: tuple[float, float]) -> np.ndarray:
        """Unit direction of every pixel centre, ``(H, W, 3)``, the FOV resolved for
        ``screen_size``: the NumPy path (:meth:`directions_numpy`)."""
        return self.resolved(screen_size).directions_numpy()

    def __repr__(self) -> str:
        x, y, z = self.position
        fov = "auto" if self.fov_x_deg is None else f"{self.fov_x_deg:g} deg (horizontal)"
        pupil = "pinhole" if self.pupil_diameter == 0 else f"pupil {self.pupil_diameter * 1e3:g} mm"
        return (f"EyeCamera(at ({x:g}, {y:g}, {z:g}) m looking at {self.target}, "
                f"{self.resolution[0]}x{self.resolution[1]} px, fov {fov}, {pupil})")


# -- the eye model: a thin-lens pupil built from pinholes ------------------------------------------
#: pupil diameter of a light-adapted eye looking at a bright display (m)
PUPIL_DIAMETER = 0.004
#: interocular distance of an adult (m), the median of Dodgson (2004)
IPD = 0.063
#: pinholes on the pupil disc by default
PUPIL_SAMPLES = 32
_GOLDEN_ANGLE = math.pi * (3.0 - math.sqrt(5.0))


def pupil_disc(samples: int) -> np.ndarray:
    """``(n, 2)`` points of the unit disc, equal-area (Vogel's sunflower / Fibonacci disc):
    ``r_k = sqrt((k + 1/2) / n)``, ``phi_k = k * golden angle``. Deterministic; every point stands
    for the same area ``pi / n``, so an unweighted mean over them is the uniform disc's mean."""
    k = np.arange(samples) + 0.5
    r, phi = np.sqrt(k / samples), (k - 0.5) * _GOLDEN_ANGLE
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


@dataclass(frozen=True)
class Eye:
    """A thin-lens eye: pupil of diameter ``pupil_diameter`` focused on a plane, as pinholes.

    Parameters
    ----------
    position : (x, y, z)
        Centre of the pupil, metres (``z > 0``).
    resolution, fov_x_deg, target :
        The image of the pupil centre's pinhole (:attr:`camera`): ``(W, H)`` pixels, the
        **horizontal** field of view in degrees (``None``: the whole screen; or give the vertical
        ``fov_y_deg``; ``fov_deg`` is the deprecated name of ``fov_x_deg``) and the point looked
        at (the eye's axis runs from ``position`` to ``target``).
    pupil_diameter : float
        ``A`` in metres, default 4 mm; 0 is the pinhole :attr:`camera` itself.
    focus : "screen" or float
        The focus plane is perpendicular to the axis. ``"screen"``: through the point where the
        axis meets the screen plane ``z = 0`` (for an eye looking at the screen centre, the
        screen centre); a number: through the point of the axis at display depth ``z = focus``
        metres (``> 0`` in front of the screen, ``< 0`` behind it). :meth:`focus_distance` is the
        distance ``f`` from the pupil to that plane along the axis.
    samples : int
        ``n`` pinholes on the pupil (:func:`pupil_disc`, default 32).

    Model
    -----
    A thin lens images the focus plane sharply, and a point at axial distance ``d`` onto a disc
    whose angular diameter is the circle of confusion ``c = A |1/f - 1/d|`` radians (``1/f - 1/d``
    is the defocus in dioptres). Built from pinholes: the pinhole at ``p`` on the pupil (a vector
    perpendicular to the axis) keeps the centre camera's axes, so a point of the focus plane seen
    by the centre at tangent ``a`` is seen by it at ``a - p / f``; its image, translated by
    ``p / f`` (``W p / (2 t_x f)`` pixels along ``left`` and ``up``), puts every focus-plane point
    back where the centre sees it, and a point at distance ``d`` at ``a + p (1/f - 1/d)``. The
    mean over an equal-area pupil disc is thus the uniform disc of diameter ``c`` (in tangent
    units, so exact across the image, not only near the axis). The pinhole images are rendered
    ``pad`` pixels larger on every side (same pitch), translated with bilinear interpolation
    (``scipy.ndimage.shift``, order 1: it adds at most half a pixel of blur to in-focus detail)
    and cropped. ``n`` points draw a defocused point as ``n`` dots once ``c`` exceeds a few
    pixels; raise ``samples`` when ``c`` spans many pixels. Diffraction (Airy disc 0.6 arcmin
    for 4 mm at 550 nm) and the eye's aberrations are not modelled.
    """

    position: tuple[float, float, float]
    resolution: tuple[int, int] = (320, 180)
    fov_x_deg: float | None = None
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pupil_diameter: float = PUPIL_DIAMETER
    focus: str | float = "screen"
    samples: int = PUPIL_SAMPLES

    def __init__(self, position, resolution=(320, 180), fov_x_deg=None, target=(0.0, 0.0, 0.0),
                 pupil_diameter=PUPIL_DIAMETER, focus="screen", samples=PUPIL_SAMPLES, *,
                 fov_y_deg=None, fov_deg=_UNSET):
        probe = EyeCamera(position, resolution, None, target)      # validates the pinhole
        fov_x_deg = _fov_x(probe.resolution, "Eye", fov_x_deg, fov_y_deg, fov_deg)
        for k, v in (("position", position), ("resolution", resolution), ("fov_x_deg", fov_x_deg),
                     ("target", target), ("pupil_diameter", pupil_diameter), ("focus", focus),
                     ("samples", samples)):
            object.__setattr__(self, k, v)
        self.__post_init__()

    @property
    def fov_deg(self) -> float | None:
        """Deprecated: the horizontal field of view (:attr:`fov_x_deg`)."""
        return self.fov_x_deg

    def __post_init__(self) -> None:
        cam = self.camera                                           # validates the pinhole
        object.__setattr__(self, "position", cam.position)
        object.__setattr__(self, "target", cam.target)
        object.__setattr__(self, "resolution", cam.resolution)
        if not (isinstance(self.pupil_diameter, (int, float)) and 0 <= self.pupil_diameter < 0.05):
            raise LfsimError(f"pupil_diameter must be in [0, 0.05) m (got {self.pupil_diameter!r})")
        if not (isinstance(self.samples, (int, np.integer)) and self.samples >= 1):
            raise LfsimError(f"pupil samples must be an integer >= 1 (got {self.samples!r})")
        if self.focus != "screen" and not (isinstance(self.focus, (int, float))
                                           and math.isfinite(self.focus)):
            raise LfsimError(f"focus must be 'screen' or a depth z in metres (got {self.focus!r})")
        self.focus_distance()                                       # the plane is in front

    @classmethod
    def from_camera(cls, camera: EyeCamera, **kwargs) -> Eye:
        """An eye whose pupil centre sees exactly ``camera`` (its resolution, FOV and target)."""
        return cls(camera.position, resolution=camera.resolution, fov_x_deg=camera.fov_x_deg,
                   target=camera.target, **kwargs)

    @classmethod
    def at_acuity(cls, position, screen_size: tuple[float, float], *, target=(0.0, 0.0, 0.0),
                  fov_x_deg: float | None = None, arcmin_per_pixel: float = 1.0,
                  fov_deg=_UNSET, **kwargs) -> Eye:
        """An eye whose image has one pixel per ``arcmin_per_pixel``
        (:meth:`EyeCamera.at_acuity`; ``fov_deg``: deprecated name of ``fov_x_deg``)."""
        fov_x_deg = deprecated_fov(fov_deg, "x", "Eye.at_acuity", fov_x_deg=fov_x_deg)
        cam = EyeCamera.at_acuity(position, screen_size, target=target, fov_x_deg=fov_x_deg,
                                  arcmin_per_pixel=arcmin_per_pixel)
        return cls.from_camera(cam, **kwargs)

    # -- geometry ------------------------------------------------------------------------
    @property
    def camera(self) -> EyeCamera:
        """The pinhole at the centre of the pupil (the pupil -> 0 limit of this eye)."""
        return EyeCamera(self.position, resolution=self.resolution, fov_x_deg=self.fov_x_deg,
                         target=self.target)

    def focus_distance(self) -> float:
        """``f``: distance (m) along the axis from the pupil to the focus plane."""
        _, _, fwd = self.camera.frame()
        z = 0.0 if self.focus == "screen" else float(self.focus)
        f = (z - self.position[2]) / fwd[2] if abs(fwd[2]) > 1e-12 else -1.0
        if not f > 0:
            raise LfsimError(f"focus plane at depth z = {z:g} m is not in front of the eye at "
                             f"{self.position}; focus on a depth between the eye and the scene")
        return float(f)

    def circle_of_confusion(self, distance: float) -> float:
        """Angular diameter (rad) of the blur disc of a point at axial ``distance`` (m):
        ``A |1/f - 1/d|`` (exact in tangent units, see the class docstring)."""
        return self.pupil_diameter * abs(1.0 / self.focus_distance() - 1.0 / float(distance))

    def pupil_points(self) -> np.ndarray:
        """``(n, 3)`` pinhole positions on the pupil disc, metres (just the centre if ``A = 0``)."""
        if self.pupil_diameter == 0:
            return np.asarray([self.position])
        left, up, _ = self.camera.frame()
        disc = pupil_disc(self.samples) * (self.pupil_diameter / 2)
        return np.asarray(self.position) + disc[:, :1] * left + disc[:, 1:] * up

    def image_shifts(self, screen_size: tuple[float, float]) -> np.ndarray:
        """``(n, 2)`` ``(dx, dy)`` pixels: the pinhole image of pupil point ``k`` shows at
        ``(x + dx_k, y + dy_k)`` what the eye shows at ``(x, y)`` (``W p / (2 t_x f)``)."""
        left, up, _ = self.camera.frame()
        p = self.pupil_points() - np.asarray(self.position)
        tx = math.tan(math.radians(self.camera.fov_for(screen_size)) / 2)
        scale = self.resolution[0] / (2 * tx * self.focus_distance())
        return np.stack([p @ left, p @ up], axis=-1) * scale

    def pad_for(self, screen_size: tuple[float, float]) -> int:
        """Pixels the pinhole images need on every side for the largest shift."""
        if self.pupil_diameter == 0:
            return 0
        return math.ceil(np.abs(self.image_shifts(screen_size)).max()) + 1

    # -- pinholes in, eye image out --------------------------------------------------------
    def cameras(self, screen_size: tuple[float, float], pad: int | None = None) -> list[EyeCamera]:
        """The pinhole :class:`EyeCamera` of every pupil point: parallel axes, the centre's
        pixel pitch, ``(W + 2 pad, H + 2 pad)`` pixels (default :meth:`pad_for`)."""
        pad = self.pad_for(screen_size) if pad is None else int(pad)
        if pad == 0 and self.pupil_diameter == 0:
            return [self.camera]
        (W, H), cam = self.resolution, self.camera
        tx = math.tan(math.radians(cam.fov_for(screen_size)) / 2) * (W + 2 * pad) / W
        aim = np.asarray(self.target) - np.asarray(self.position)    # same axis for every pinhole
        return [EyeCamera(tuple(p), resolution=(W + 2 * pad, H + 2 * pad),
                          fov_x_deg=math.degrees(2 * math.atan(tx)), target=tuple(p + aim))
                for p in self.pupil_points()]

    def combine(self, images, screen_size: tuple[float, float]) -> np.ndarray:
        """The eye's image ``(H, W, C)`` from the pinhole images ``(n, H + 2 pad, W + 2 pad, C)``
        of :meth:`cameras` (in that order): each translated by its :meth:`image_shifts`, cropped
        and averaged."""
        from scipy.ndimage import shift

        imgs = np.asarray(images, dtype=np.float64)
        (W, H) = self.resolution
        pad = (imgs.shape[2] - W) // 2
        n = len(self.pupil_points())
        if imgs.ndim != 4 or imgs.shape[0] != n or imgs.shape[1:3] != (H + 2 * pad, W + 2 * pad):
            raise LfsimError(f"eye images must be ({n}, {H} + 2 pad, {W} + 2 pad, C), one per "
                             f"pupil camera (got shape {imgs.shape})")
        if self.pupil_diameter == 0:
            return imgs[0, pad:pad + H, pad:pad + W].astype(np.float32)
        out = np.zeros((H, W, imgs.shape[3]))
        for img, (dx, dy) in zip(imgs, self.image_shifts(screen_size)):
            # out(y, x) = img(y + pad + dy, x + pad + dx); ndimage.shift gives in(x - s)
            moved = shift(img, (-dy, -dx, 0.0), order=1, mode="nearest")
            out += moved[pad:pad + H, pad:pad + W]
        return (out / n).astype(np.float32)

    def view(self, render, screen_size: tuple[float, float]) -> np.ndarray:
        """The eye's image, ``(H, W, C)``: ``render(cameras)`` (any per-pinhole predictor that
        returns ``(n, H', W', C)``, e.g. ``lambda cams: predict_views(display, images, cams)``)
        on :meth:`cameras`, then :meth:`combine`."""
        return eye_views([self], render, screen_size)[0]

    def __repr__(self) -> str:
        x, y, z = self.position
        focus = "screen" if self.focus == "screen" else f"z = {self.focus:g} m"
        fov = "auto" if self.fov_x_deg is None else f"{self.fov_x_deg:g} deg (horizontal)"
        return (f"Eye(at ({x:g}, {y:g}, {z:g}) m looking at {self.target}, "
                f"{self.resolution[0]}x{self.resolution[1]} px, fov {fov}, "
                f"pupil {self.pupil_diameter * 1e3:g} mm x {self.samples} pinholes, focus {focus})")


def eye_views(eyes, render, screen_size: tuple[float, float]) -> np.ndarray:
    """The images of several :class:`Eye` s of one resolution, ``(K, H, W, C)``, with all their
    pinholes rendered in one ``render(cameras)`` call (one shared padding, so one batch)."""
    eyes = list(eyes)
    if not eyes or len({e.resolution for e in eyes}) != 1:
        raise LfsimError("eye_views needs at least one Eye, all of one resolution")
    pad = max(e.pad_for(screen_size) for e in eyes)
    cams = [e.cameras(screen_size, pad) for e in eyes]
    out = np.asarray(render([c for cs in cams for c in cs]))
    if out.shape[0] != sum(len(c) for c in cams):
        raise LfsimError(f"render returned {out.shape[0]} images for "
                         f"{sum(len(c) for c in cams)} cameras; return one per camera")
    starts = np.cumsum([0] + [len(c) for c in cams])
    return np.stack([e.combine(out[a:b], screen_size)
                     for e, a, b in zip(eyes, starts[:-1], starts[1:])])


@dataclass(frozen=True)
class EyePair:
    """Two :class:`Eye` s ``ipd`` metres apart (default 63 mm), centred on ``centre`` along the
    interocular axis (the centre eye's ``left``, horizontal and perpendicular to the line of
    sight), both converging on ``target``. ``eye`` holds the other :class:`Eye` parameters;
    ``fov_x_deg=None`` is resolved to one FOV for both (the wider), so both render as one batch.
    """

    centre: tuple[float, float, float]
    ipd: float = IPD
    eye: dict | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.ipd, (int, float)) and 0 < self.ipd < 0.2):
            raise LfsimError(f"ipd must be in (0, 0.2) m (got {self.ipd!r})")
        _ = self.left, self.right                                   # validate both eyes

    def _eye(self, side: float, fov_x_deg=None) -> Eye:
        kw = dict(self.eye or {})
        if fov_x_deg is not None:
            kw["fov_x_deg"] = fov_x_deg
        centre = Eye(self.centre, **{k: v for k, v in kw.items()
                                     if k in ("target", "fov_x_deg", "fov_y_deg", "fov_deg")},
                     pupil_diameter=0.0)
        left, _, _ = centre.camera.frame()
        return Eye(tuple(np.asarray(centre.position) + side * self.ipd / 2 * left), **kw)

    @property
    def left(self) -> Eye:
        """The viewer's left eye (``+ ipd/2`` along the frame's ``left``)."""
        return self._eye(+1.0)

    @property
    def right(self) -> Eye:
        return self._eye(-1.0)

    def eyes(self, screen_size: tuple[float, float]) -> tuple[Eye, Eye]:
        """``(left, right)`` with one resolved horizontal FOV."""
        l, r = self.left, self.right
        if l.fov_x_deg is not None:
            return l, r
        fov = max(e.camera.auto_fov_deg(screen_size) for e in (l, r))
        return self._eye(+1.0, fov), self._eye(-1.0, fov)

    def views(self, render, screen_size: tuple[float, float]) -> np.ndarray:
        """``(2, H, W, C)``: the left and the right eye's images (:func:`eye_views`)."""
        return eye_views(self.eyes(screen_size), render, screen_size)
