"""The observer's eye: where it may stand, and the camera it looks through.

An eye is a pinhole (or, optionally, a thin lens of the pupil's diameter) at ``position`` looking
at ``target`` (default the screen centre) with ``y`` up. Its image follows Mitsuba's
``perspective`` sensor exactly: pixel ``(x, y)`` (column from the left, row from the top, centres
at ``+ 1/2``) looks along ``left * (1 - 2u) t_x + up * (1 - 2v) t_y + forward`` with
``u = (x + 1/2) / W``, ``v = (y + 1/2) / H``, ``t_x = tan(fov_x / 2)`` and ``t_y = t_x H / W``, where
``left = normalize(up x forward)``; so the analytic predictor and the Mitsuba scene see the same
rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


@dataclass(frozen=True)
class EyeCamera:
    """An eye looking at the screen.

    Parameters
    ----------
    position : (x, y, z)
        Eye position in metres, ``z > 0`` (validated by :func:`check_eye_positions`).
    resolution : (W, H)
        Image size in pixels.
    fov_deg : float or None
        Horizontal field of view in degrees, in (0, 180); ``None``: just wide enough to see the
        whole screen (see :meth:`auto_fov_deg`).
    target : (x, y, z)
        Point looked at, metres (default the screen centre).
    pupil_diameter : float
        Diameter of the pupil in metres; 0 is a pinhole. Only the Mitsuba path models a pupil (a
        thin lens focused on ``target``); the analytic predictor needs a pinhole.
    """

    position: tuple[float, float, float]
    resolution: tuple[int, int] = (320, 180)
    fov_deg: float | None = None
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pupil_diameter: float = 0.0

    def __post_init__(self) -> None:
        pos = check_eye_positions(self.position)[0]
        object.__setattr__(self, "position", tuple(float(v) for v in pos))
        tgt = np.asarray(self.target, dtype=np.float64)
        if tgt.shape != (3,) or not np.all(np.isfinite(tgt)):
            raise LfsimError(f"eye target must be a finite (x, y, z) point (got {self.target!r})")
        object.__setattr__(self, "target", tuple(float(v) for v in tgt))
        if np.linalg.norm(tgt - pos) < 1e-6:
            raise LfsimError("eye target coincides with the eye position; look at the screen")
        res = self.resolution
        if (not isinstance(res, (tuple, list)) or len(res) != 2
                or not all(isinstance(r, (int, np.integer)) and r >= 1 for r in res)):
            raise LfsimError(f"eye resolution must be (width, height) >= 1 pixels (got {res!r})")
        object.__setattr__(self, "resolution", (int(res[0]), int(res[1])))
        if self.fov_deg is not None and not (isinstance(self.fov_deg, (int, float))
                                             and 0 < self.fov_deg < 180):
            raise LfsimError(f"eye fov_deg must be in (0, 180) degrees or None (got {self.fov_deg!r})")
        if not (isinstance(self.pupil_diameter, (int, float)) and 0 <= self.pupil_diameter < 0.05):
            raise LfsimError(f"pupil_diameter must be in [0, 0.05) m (got {self.pupil_diameter!r})")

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

    def auto_fov_deg(self, screen_size: tuple[float, float], margin: float = 1.05) -> float:
        """Horizontal FOV (deg) that shows the whole screen of ``screen_size`` (m), ``margin``
        times the tightest one."""
        left, up, fwd = self.frame()
        (w, h), (W, H) = screen_size, self.resolution
        corners = np.array([[sx * w / 2, sy * h / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        rel = corners - np.asarray(self.position)
        z = rel @ fwd
        if np.any(z <= 0):
            raise LfsimError("the screen is not entirely in front of the eye; look at the screen "
                             "centre or give fov_deg")
        tx = max(np.abs(rel @ left / z).max(), np.abs(rel @ up / z).max() * W / H) * margin
        return math.degrees(2 * math.atan(tx))

    def fov_for(self, screen_size: tuple[float, float]) -> float:
        """The horizontal FOV in degrees used for this eye on a screen of ``screen_size``."""
        return self.fov_deg if self.fov_deg is not None else self.auto_fov_deg(screen_size)

    def ray_directions(self, screen_size: tuple[float, float]) -> np.ndarray:
        """Unit direction of every pixel centre, ``(H, W, 3)``: the slow NumPy reference."""
        left, up, fwd = self.frame()
        (W, H) = self.resolution
        tx = math.tan(math.radians(self.fov_for(screen_size)) / 2)
        ty = tx * H / W
        u = (np.arange(W) + 0.5) / W
        v = (np.arange(H) + 0.5) / H
        d = (left * ((1 - 2 * u)[None, :, None] * tx) + up * ((1 - 2 * v)[:, None, None] * ty)
             + fwd)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def __repr__(self) -> str:
        x, y, z = self.position
        fov = "auto" if self.fov_deg is None else f"{self.fov_deg:g} deg"
        pupil = "pinhole" if self.pupil_diameter == 0 else f"pupil {self.pupil_diameter * 1e3:g} mm"
        return (f"EyeCamera(at ({x:g}, {y:g}, {z:g}) m looking at {self.target}, "
                f"{self.resolution[0]}x{self.resolution[1]} px, fov {fov}, {pupil})")
