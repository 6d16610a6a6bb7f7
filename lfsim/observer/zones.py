"""Viewing-zone maps: how well the display reproduces the ideal view across the workspace.

Eyes stand on a grid of ``x`` (across the viewing zone) and ``z`` (distance from the screen) at one
height, by default the virtual observer's ``V_y`` (SPEC §2). For every eye the perceived view
(:func:`.quality.perceived_views`) is compared with the ideal view (:func:`.ideal.ideal_views`)
over the screen's bounding box in the eye image: PSNR, SSIM and optionally FLIP, stored as
``(n_z, n_x)`` arrays (row ``i`` is ``z[i]``, column ``j`` is ``x[j]``). With ``h = 1`` every
eye at the distance of ``V`` sees correct parallax, so the map falls off with the distance from
that line, and sideways where the projector row stops reaching the screen's far edge.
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
from .ideal import ideal_views, screen_mask
from .quality import compare_views, perceived_views


@dataclass(frozen=True)
class ZoneMap:
    """Metrics over a grid of eye positions.

    x, z : (n_x,), (n_z,) metres. height : the eyes' ``y`` (m). psnr, ssim : (n_z, n_x).
    flip : (n_z, n_x) or None. observer : the display's virtual observer ``V`` (m).
    """

    x: np.ndarray
    z: np.ndarray
    height: float
    psnr: np.ndarray
    ssim: np.ndarray
    flip: np.ndarray | None
    observer: tuple[float, float, float]
    settings: dict = field(default_factory=dict)

    def best(self, metric: str = "ssim") -> tuple[float, float]:
        """``(x, z)`` of the best-scoring eye for ``metric``: ``'psnr'``, ``'ssim'`` or ``'flip'``
        (lowest wins)."""
        v = getattr(self, metric)
        if v is None:
            raise LfsimError(f"this zone map has no {metric!r} values")
        i, j = np.unravel_index(np.nanargmin(v) if metric == "flip" else np.nanargmax(v), v.shape)
        return float(self.x[j]), float(self.z[i])

    def to_dict(self) -> dict:
        """JSON-able record (non-finite PSNR, i.e. identical images, as ``null``)."""
        def grid(a):
            return None if a is None else [[_num(v) for v in row] for row in np.asarray(a)]
        return {"x": [float(v) for v in self.x], "z": [float(v) for v in self.z],
                "height": self.height, "observer": list(self.observer),
                "psnr": grid(self.psnr), "ssim": grid(self.ssim), "flip": grid(self.flip),
                "best_ssim": dict(zip(("x", "z"), self.best("ssim"))),
                "best_psnr": dict(zip(("x", "z"), self.best("psnr"))), "settings": self.settings}

    def write_json(self, path) -> Path:
        path = Path(path)
        path.write_text(json.dumps(self.to_dict(), indent=1))
        return path

    def __repr__(self) -> str:
        return (f"ZoneMap({len(self.x)} x {len(self.z)} eyes, "
                f"x {self.x.min():g}..{self.x.max():g} m, z {self.z.min():g}..{self.z.max():g} m, at y = {self.height:g} m, "
                f"best SSIM at {self.best('ssim')})")


def _num(v) -> float | None:
    return float(v) if math.isfinite(float(v)) else None


def viewing_zone_map(display, images, renderer, x: Sequence[float], z: Sequence[float], *,
                     height: float | None = None, resolution: tuple[int, int] = (64, 36),
                     fov_deg: float | None = None, method: str = "analytic",
                     normalise: str = "flat", with_flip: bool = False) -> ZoneMap:
    """Compare perceived and ideal views for every eye ``(x[j], height, z[i])``.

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
    cams = [EyeCamera(tuple(e), resolution=tuple(resolution), fov_deg=fov_deg) for e in eyes]
    seen = perceived_views(display, images, cams, method=method, normalise=normalise)
    ideals = _ideal_views_grouped(renderer, cams, display.screen_size)
    scores = {"psnr": [], "ssim": [], "flip": []}
    for cam, view, ideal in zip(cams, seen, ideals):
        if not ideal.max() > 0:
            raise LfsimError(f"the ideal view from {cam.position} is black: the volume is not in "
                             "view; check the placement and transfer function")
        m = compare_views(view, ideal, mask=screen_mask(cam, display.screen_size),
                          with_flip=with_flip)
        for k in scores:
            scores[k].append(m.get(k, np.nan))
    shape = (zs.size, xs.size)
    settings = {"resolution": list(resolution), "fov_deg": fov_deg, "method": method,
                "normalise": normalise, "display": display.name}
    return ZoneMap(xs, zs, y, np.reshape(scores["psnr"], shape), np.reshape(scores["ssim"], shape),
                   np.reshape(scores["flip"], shape) if with_flip else None,
                   tuple(float(v) for v in display.observer), settings)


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
    """Heat maps of PSNR and SSIM (and FLIP) over ``x`` (across) and ``z`` (distance), seen from
    above, the virtual observer marked; written as a PNG."""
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
        ax.plot(zone.observer[0], zone.observer[2], marker="*", color="red", markersize=12,
                linestyle="none", label="virtual observer V")
        ax.set_xlabel("eye x (m)")
        ax.set_ylabel("eye distance z (m)")
        ax.set_title(f"{label} at y = {zone.height:g} m", fontsize=9)
        ax.invert_yaxis()          # screen at the top, viewers below: a plan view
        fig.colorbar(im, ax=ax, label=label)
        if k == 0:
            ax.legend(loc="lower right", fontsize=7)
    path = Path(path)
    fig.savefig(path)
    return path
