"""Viewing-zone maps: how well the display reproduces the ideal view across the workspace.

Eyes stand on a grid of ``x`` (across the viewing zone) and ``z`` (distance from the screen) at one
height, by default the virtual observer's ``V_y`` (SPEC §2). For every eye the perceived view
(:func:`.quality.perceived_views`) is compared with the ideal view (:func:`.ideal.ideal_views`)
over the screen's bounding box in the eye image: PSNR, SSIM and optionally FLIP, stored as
``(n_z, n_x)`` arrays (row ``i`` is ``z[i]``, column ``j`` is ``x[j]``). With ``h = 1`` every
eye at the distance of ``V`` sees correct parallax, so the map falls off with the distance from
that line, and sideways where the projector row stops reaching the screen's far edge.

The viewing zone
----------------
The eyes at distance ``z`` that see the whole screen lit are ``Display.viewing_zone(z)``
(``|x| + W/2 <= z tan(FOV/2)``, a wedge that opens away from the screen). The map marks every eye
inside it (:attr:`ZoneMap.lit`), draws its edges over the heat maps, and :meth:`ZoneMap.best`
picks the best eye among those only: outside, part of the screen is dark and a high score only
says that the dark part happens to be empty in the ideal view too.

Metrics are those of :func:`.quality.eye_metrics` (the screen-mask box, FLIP at the eye's pixels
per degree); the eye image resolution is part of the map's settings and of the picture's title,
since PSNR and SSIM of blurred views depend on it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import LfsimError
from .eye import EyeCamera, check_eye_positions
from .ideal import ideal_views
from .quality import eye_metrics, perceived_views


@dataclass(frozen=True)
class ZoneMap:
    """Metrics over a grid of eye positions.

    x, z : (n_x,), (n_z,) metres. height : the eyes' ``y`` (m). psnr, ssim : (n_z, n_x).
    flip : (n_z, n_x) or None. observer : the display's virtual observer ``V`` (m).
    lit : (n_z, n_x) bool, the eye sees the whole screen lit (inside ``Display.viewing_zone``);
    None: every eye. edges : (m, 3) rows ``(z, x_min, x_max)`` of the zone's edges for drawing
    (empty rows, ``x_min > x_max``, where the zone has not opened yet); None: not drawn.
    settings : how the map was made (``resolution`` of the eye images, ``fov_deg``, ...).
    """

    x: np.ndarray
    z: np.ndarray
    height: float
    psnr: np.ndarray
    ssim: np.ndarray
    flip: np.ndarray | None
    observer: tuple[float, float, float]
    settings: dict = field(default_factory=dict)
    lit: np.ndarray | None = None
    edges: np.ndarray | None = None

    def inside(self) -> np.ndarray:
        """(n_z, n_x) bool: the eyes inside the viewing zone (all, if the map has no zone)."""
        return np.ones(self.ssim.shape, bool) if self.lit is None else np.asarray(self.lit, bool)

    def best(self, metric: str = "ssim") -> tuple[float, float] | None:
        """``(x, z)`` of the best-scoring eye inside the viewing zone for ``metric``: ``'psnr'``,
        ``'ssim'`` or ``'flip'`` (lowest wins); None if no eye of the grid is inside."""
        v = getattr(self, metric)
        if v is None:
            raise LfsimError(f"this zone map has no {metric!r} values")
        v = np.asarray(v, np.float64)
        sign = -1.0 if metric == "flip" else 1.0
        score = np.where(self.inside() & ~np.isnan(v), sign * v, -np.inf)
        if not np.any(self.inside() & ~np.isnan(v)):
            return None
        i, j = np.unravel_index(np.argmax(score), v.shape)
        return float(self.x[j]), float(self.z[i])

    def to_dict(self) -> dict:
        """JSON-able record (non-finite PSNR, i.e. identical images, as ``null``)."""
        def grid(a):
            return None if a is None else [[_num(v) for v in row] for row in np.asarray(a)]
        return {"x": [float(v) for v in self.x], "z": [float(v) for v in self.z],
                "height": self.height, "observer": list(self.observer),
                "psnr": grid(self.psnr), "ssim": grid(self.ssim), "flip": grid(self.flip),
                "inside_zone": self.inside().tolist(),
                "best_ssim": _point(self.best("ssim")), "best_psnr": _point(self.best("psnr")),
                "settings": self.settings}

    def write_json(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    def __repr__(self) -> str:
        res = self.settings.get("resolution")
        at = f"{res[0]}x{res[1]} px eyes, " if res else ""
        return (f"ZoneMap({len(self.x)} x {len(self.z)} eyes, {at}"
                f"x {self.x.min():g}..{self.x.max():g} m, z {self.z.min():g}..{self.z.max():g} m, "
                f"at y = {self.height:g} m, {int(self.inside().sum())} inside the viewing zone, "
                f"best SSIM there at {self.best('ssim')})")


def _num(v) -> float | None:
    return float(v) if math.isfinite(float(v)) else None


def _point(p) -> dict | None:
    return None if p is None else {"x": p[0], "z": p[1]}


def zone_edges(display, z_lo: float, z_hi: float, n: int = 64) -> np.ndarray:
    """``(n, 3)`` rows ``(z, x_min, x_max)`` of ``display.viewing_zone`` for ``z`` in
    ``[z_lo, z_hi]`` (m)."""
    zs = np.linspace(z_lo, z_hi, n)
    return np.array([(z, *display.viewing_zone(z)) for z in zs], np.float64)


def viewing_zone_map(display, images, renderer, x: Sequence[float], z: Sequence[float], *,
                     height: float | None = None, resolution: tuple[int, int] = (64, 36),
                     fov_deg: float | None = None, method: str = "analytic",
                     normalise: str = "flat", with_flip: bool = False,
                     on_eye=None) -> ZoneMap:
    """Compare perceived and ideal views for every eye ``(x[j], height, z[i])``;
    ``on_eye(k)`` after the metrics of eye ``k`` (a progress bar).

    Parameters
    ----------
    display : Display
        The display the light field ``images`` was rendered for.
    images : array, (N, n_y, n_x, 3 or 4)
        Projector images (premultiplied RGBA or RGB).
    renderer : VolumeRenderer
        The renderer of the light field (store, transfer function, placement), for ideal views.
    x, z : sequences of float
        Eye positions across the zone and distances from the screen, metres (``z > 0``).
    height : float, optional
        Eye height in metres; default the virtual observer's ``V_y``.
    resolution, fov_deg : eye image size and horizontal field of view (None: fit the screen).
    method, normalise : see :func:`.quality.perceived_views`.
    with_flip : also compute FLIP (slower).
    """
    xs, zs = np.asarray(x, np.float64).ravel(), np.asarray(z, np.float64).ravel()
    if xs.size == 0 or zs.size == 0:
        raise LfsimError("a viewing-zone map needs at least one x and one z position")
    y = display.observer_height if height is None else float(height)
    eyes = np.array([[xv, y, zv] for zv in zs for xv in xs])
    check_eye_positions(eyes)
    cams = [EyeCamera(tuple(e), resolution=tuple(resolution), fov_x_deg=fov_deg) for e in eyes]
    seen = perceived_views(display, images, cams, method=method, normalise=normalise)
    ideals = _ideal_views_grouped(renderer, cams, display.screen_size)
    scores = {"psnr": [], "ssim": [], "flip": [], "flip_ppd": []}
    for cam, view, ideal in zip(cams, seen, ideals):
        if not ideal.max() > 0:
            raise LfsimError(f"the ideal view from {cam.position} is black: the volume is not in "
                             "view; check the placement and transfer function")
        m = eye_metrics(view, ideal, cam, display.screen_size, with_flip=with_flip)
        for k in scores:
            scores[k].append(m.get(k, np.nan))
        if on_eye is not None:
            on_eye(len(scores["psnr"]) - 1)
    shape = (zs.size, xs.size)
    lit = np.array([[_in_zone(display, xv, zv) for xv in xs] for zv in zs], bool)
    dz = 0.5 * (zs.max() - zs.min()) / max(zs.size - 1, 1)
    settings = {"resolution": list(resolution), "fov_deg": fov_deg, "method": method,
                "normalise": normalise, "display": display.name,
                "flip_ppd": [[_num(v) for v in row] for row in np.reshape(scores["flip_ppd"], shape)]
                if with_flip else None}
    return ZoneMap(xs, zs, y, np.reshape(scores["psnr"], shape), np.reshape(scores["ssim"], shape),
                   np.reshape(scores["flip"], shape) if with_flip else None,
                   tuple(float(v) for v in display.observer), settings, lit,
                   zone_edges(display, max(zs.min() - dz, 1e-3), zs.max() + dz))


def _in_zone(display, x: float, z: float) -> bool:
    lo, hi = display.viewing_zone(z)
    return bool(lo - 1e-9 <= x <= hi + 1e-9)


def _ideal_views_grouped(renderer, cams, screen_size) -> list[np.ndarray]:
    """Ideal views, one batch (one converged working set) per field of view: a fixed ``fov_deg``
    renders the whole grid at once, automatic ones eye by eye."""
    groups: dict[float, list[int]] = {}
    for k, c in enumerate(cams):
        groups.setdefault(round(c.fov_for(screen_size), 9), []).append(k)
    out: list[np.ndarray] = [None] * len(cams)
    for members in groups.values():
        for k, view in zip(members, ideal_views(renderer, [cams[k] for k in members], screen_size)):
            out[k] = view
    return out


def plot_zone_map(zone: ZoneMap, path) -> Path:
    """:func:`zone_figure` written as a PNG to ``path``."""
    path = Path(path)
    zone_figure(zone).savefig(path)
    return path


def zone_figure(zone: ZoneMap):
    """Heat maps of PSNR and SSIM (and FLIP) over ``x`` (across) and ``z`` (distance), seen from
    above: the viewing zone's edges drawn (lines of ``gid='zone_edge'``), eyes outside it
    crossed, the best eye inside it circled, the virtual observer starred, the eye resolution in
    each title. A matplotlib ``Figure`` (Agg canvas, no global backend switched)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = [("psnr", "PSNR (dB)", "viridis"), ("ssim", "SSIM", "viridis")]
    if zone.flip is not None:
        panels.append(("flip", "FLIP error", "magma_r"))
    fig = Figure(figsize=(4.2 * len(panels), 3.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    for k, (name, label, cmap) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        v = np.asarray(getattr(zone, name), np.float64)
        v = np.where(np.isfinite(v), v, np.nan)
        im = ax.pcolormesh(zone.x, zone.z, v, cmap=cmap, shading="nearest")
        limits = ax.get_xlim(), ax.get_ylim()          # the cells; the zone's edges may run past
        if zone.edges is not None:
            e = np.asarray(zone.edges)
            e = e[e[:, 1] <= e[:, 2]]
            ax.plot(e[:, 1], e[:, 0], color="white", lw=1.5, label="viewing zone edge",
                    gid="zone_edge")
            ax.plot(e[:, 2], e[:, 0], color="white", lw=1.5, gid="zone_edge")
        out = ~zone.inside()
        if out.any():
            xx, zz = np.meshgrid(zone.x, zone.z)
            ax.plot(xx[out], zz[out], "x", color="0.6", markersize=5, linestyle="none",
                    label="outside the zone")
        ax.plot(zone.observer[0], zone.observer[2], marker="*", color="red", markersize=12,
                linestyle="none", label="virtual observer V")
        best = zone.best(name)
        if best is not None:
            ax.plot(*best, marker="o", mfc="none", mec="red", markersize=10, linestyle="none",
                    label="best in the zone")
        ax.set_xlim(*limits[0])
        ax.set_ylim(*limits[1])
        ax.set_xlabel("eye x (m)")
        ax.set_ylabel("eye distance z (m)")
        res = zone.settings.get("resolution")
        px = f", eyes {res[0]}x{res[1]} px" if res else ""
        ax.set_title(f"{label} at y = {zone.height:g} m{px}", fontsize=9)
        ax.invert_yaxis()          # screen at the top, viewers below: a plan view
        fig.colorbar(im, ax=ax, label=label)
        if k == 0:
            ax.legend(loc="lower right", fontsize=7)
    return fig
