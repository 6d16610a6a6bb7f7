"""The light-field display as configuration: screen, optics, projector row, virtual observer.

A :class:`Display` is a frozen, validated record (SPEC §1, §2). It is built from a TOML file, a
nested dict of the same shape, or a named preset in ``presets/``::

    [screen]      width, height (m), pixel_size (s0, m), fov_deg, angular_accuracy_deg (Phi)
    [projectors]  count, resolution = [width, height], layout = "line" | "arc",
                  distance (m) or lens_fov_deg, spacing (m, optional), mirrors (bool)
    [observer]    x, height, distance (the virtual observer V, m), h (Eq. 1 multi-view factor)

plus a top-level ``name``. Unknown keys are errors, so a misspelt key never falls back to a default.
Coordinates are metres with the screen centred at the origin, ``y`` up, ``x`` right and ``z`` out
of the screen towards the viewers; projectors sit at ``z < 0``, the observer at ``z > 0``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import LfsimError

PRESETS_DIR = Path(__file__).with_name("presets")
LAYOUTS = ("line", "arc")

#: default horizontal lens field of view (deg) when neither distance nor lens_fov_deg is given
DEFAULT_LENS_FOV_DEG = 40.0

# TOML section -> key -> Display field. ``lens_fov_deg`` is not a field: it resolves to distance.
_SCHEMA: dict[str, dict[str, str]] = {
    "screen": {"width": "screen_width", "height": "screen_height", "pixel_size": "pixel_size",
               "fov_deg": "fov_deg", "angular_accuracy_deg": "angular_accuracy_deg"},
    "projectors": {"count": "projector_count", "resolution": "projector_resolution",
                   "layout": "layout", "distance": "projector_distance",
                   "spacing": "projector_spacing", "mirrors": "mirrors"},
    "observer": {"x": "observer_x", "height": "observer_height",
                 "distance": "observer_distance", "h": "h"},
}
_KEY_OF = {f: f"{s}.{k}" for s, keys in _SCHEMA.items() for k, f in keys.items()}


@dataclass(frozen=True)
class Display:
    """A multi-projector, horizontal-parallax-only light-field display (SPEC §1) and the virtual
    observer of its multiple-centre-of-projection rendering (SPEC §2, Eq. 1).

    Parameters
    ----------
    screen_width, screen_height : float
        Screen size in metres (> 0).
    pixel_size : float
        ``s0``, the pixel size on the screen surface in metres (> 0). Kept as given: the seed's
        1.5 mm is finer than screen width / projector width (2.0 mm for 1.60 m / 800 px).
    fov_deg : float
        Horizontal field of view of the display in degrees, in (0, 180).
    angular_accuracy_deg : float
        ``Phi``, the angular accuracy (horizontal lobe width of the screen) in degrees, in (0, 90).
    projector_count : int
        Number of projectors (>= 1).
    projector_resolution : tuple of int
        ``(width, height)`` pixels of every projector (each >= 1).
    layout : str
        ``"line"`` or ``"arc"`` (see :mod:`.projectors`).
    projector_distance : float
        ``D``, distance of the projector row behind the screen in metres (> 0).
    projector_spacing : float or None
        Distance between neighbouring projectors in metres (arc length on an arc); ``None``
        spaces them so that the row spans ``fov_deg`` seen from the screen centre. The presets
        give ``(W + 2 D tan(FOV/2)) / N`` instead, the full FOV from every screen point (see
        :mod:`.projectors`, "Coverage").
    mirrors : bool
        Side mirrors at ``x = +-W/2`` fold the projector row (see :mod:`.projectors`).
    observer_x, observer_height, observer_distance : float
        Virtual observer ``V = (V_x, V_y, V_z)`` in metres; ``V_z > 0``.
    h : float
        Multi-view factor of Eq. 1 in [0, 1]: 1 is full horizontal parallax, 0 one perspective.
    name : str
        A label for logs.
    """

    screen_width: float
    screen_height: float
    pixel_size: float
    fov_deg: float
    angular_accuracy_deg: float
    projector_count: int
    projector_resolution: tuple[int, int]
    layout: str
    projector_distance: float
    projector_spacing: float | None
    mirrors: bool
    observer_x: float
    observer_height: float
    observer_distance: float
    h: float
    name: str = "display"

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "display") -> Display:
        """Build from a nested dict shaped like the TOML file; ``source`` names it in errors."""
        if not isinstance(d, dict):
            raise LfsimError(f"{source}: expected a table of sections, got {type(d).__name__}")
        known = set(_SCHEMA) | {"name"}
        for key in d:
            if key not in known:
                raise LfsimError(f"{source}: unknown key {key!r}; expected one of "
                                 f"{', '.join(sorted(known))}")
        values: dict[str, Any] = {"name": d.get("name", source)}
        for section, keys in _SCHEMA.items():
            table = d.get(section, {})
            if not isinstance(table, dict):
                raise LfsimError(f"{source}: [{section}] must be a table")
            allowed = set(keys) | ({"lens_fov_deg"} if section == "projectors" else set())
            for key in table:
                if key not in allowed:
                    raise LfsimError(f"{source}: unknown key '{section}.{key}'; expected one of "
                                     f"{', '.join(f'{section}.{k}' for k in sorted(allowed))}")
            for key, field_name in keys.items():
                if key in table:
                    values[field_name] = table[key]
        values.setdefault("projector_spacing", None)
        values.setdefault("mirrors", False)
        values.setdefault("layout", "line")
        values.setdefault("observer_x", 0.0)
        values.setdefault("h", 1.0)
        _resolve_distance(values, d.get("projectors", {}), source)
        missing = [_KEY_OF[f.name] for f in fields(cls) if f.name not in values]
        if missing:
            raise LfsimError(f"{source}: missing key(s) {', '.join(missing)}")
        try:
            return cls(**values)
        except LfsimError as e:
            raise LfsimError(f"{source}: {e}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> Display:
        """Load a display from a TOML file (see the module docstring for the keys)."""
        path = Path(path)
        try:
            with path.open("rb") as f:
                d = tomllib.load(f)
        except FileNotFoundError:
            raise LfsimError(f"display file {path} not found") from None
        except tomllib.TOMLDecodeError as e:
            raise LfsimError(f"{path}: not valid TOML ({e})") from None
        d.setdefault("name", path.stem)
        return cls.from_dict(d, source=str(path))

    @classmethod
    def preset(cls, name: str = "holovizio72") -> Display:
        """A display shipped in ``presets/``: ``'holovizio72'`` (the seed's display) or ``'small'``."""
        path = PRESETS_DIR / f"{name}.toml"
        if not path.is_file():
            raise LfsimError(f"unknown display preset {name!r}; available: "
                             f"{', '.join(available_presets())}")
        return cls.from_toml(path)

    def to_dict(self) -> dict[str, Any]:
        """The nested dict :meth:`from_dict` reads back (distance resolved, no lens_fov_deg)."""
        out: dict[str, Any] = {"name": self.name}
        for section, keys in _SCHEMA.items():
            out[section] = {k: getattr(self, f) for k, f in keys.items()
                            if getattr(self, f) is not None}
        out["projectors"]["resolution"] = list(self.projector_resolution)
        return out

    # -- validation ------------------------------------------------------------------------
    def __post_init__(self) -> None:
        for f in ("screen_width", "screen_height", "pixel_size", "projector_distance",
                  "observer_distance"):
            _check_real(self, f, lo=0.0, lo_open=True)
        if self.projector_spacing is not None:
            _check_real(self, "projector_spacing", lo=0.0, lo_open=True)
        _check_real(self, "fov_deg", lo=0.0, hi=180.0, lo_open=True, hi_open=True)
        _check_real(self, "angular_accuracy_deg", lo=0.0, hi=90.0, lo_open=True, hi_open=True)
        _check_real(self, "h", lo=0.0, hi=1.0)
        _check_real(self, "observer_x")
        _check_real(self, "observer_height")
        _check_count(self.projector_count, "projectors.count")
        res = self.projector_resolution
        if not isinstance(res, (tuple, list)) or len(res) != 2:
            raise LfsimError(f"projectors.resolution must be [width, height] (got {res!r})")
        for r in res:
            _check_count(r, "projectors.resolution")
        object.__setattr__(self, "projector_resolution", (int(res[0]), int(res[1])))
        if self.layout not in LAYOUTS:
            raise LfsimError(f"projectors.layout must be one of {', '.join(LAYOUTS)} "
                             f"(got {self.layout!r})")
        if not isinstance(self.mirrors, bool):
            raise LfsimError(f"projectors.mirrors must be true or false (got {self.mirrors!r})")
        from .projectors import check_layout
        check_layout(self)

    # -- derived quantities ----------------------------------------------------------------
    @property
    def phi(self) -> float:
        """``Phi`` in radians."""
        return math.radians(self.angular_accuracy_deg)

    @property
    def fov(self) -> float:
        """Horizontal field of view in radians."""
        return math.radians(self.fov_deg)

    @property
    def observer(self) -> np.ndarray:
        """The virtual observer ``V = (V_x, V_y, V_z)`` in metres, shape (3,)."""
        return np.array([self.observer_x, self.observer_height, self.observer_distance])

    @property
    def screen_size(self) -> tuple[float, float]:
        """``(width, height)`` of the screen in metres."""
        return (self.screen_width, self.screen_height)

    @cached_property
    def projectors(self):
        """The projectors, left to right, as a tuple of :class:`.projectors.Projector`."""
        from .projectors import projector_row
        return projector_row(self)

    @property
    def projector_positions(self) -> np.ndarray:
        """Centres of projection ``E`` (virtual ones when folded by mirrors), shape (count, 3), m."""
        return np.array([p.position for p in self.projectors])

    def viewing_zone(self, z: float) -> tuple[float, float]:
        """``(x_min, x_max)`` in metres of the eyes at distance ``z`` (m) that every screen point
        sees within the field of view, ``|x| + W/2 <= z tan(FOV/2)``; on a row that covers the
        full FOV from every screen point (:mod:`.projectors`, "Coverage") these eyes see the whole
        screen lit. Empty (``x_min > x_max``) closer than ``W / (2 tan(FOV/2))``."""
        half = float(z) * math.tan(self.fov / 2) - self.screen_width / 2
        return (-half, half)

    def spatial_resolution(self, z):
        """``s(z)`` in metres at distance ``z`` (m) from the screen (SPEC §1); array in, array out."""
        from .resolution import spatial_resolution
        return spatial_resolution(z, self.pixel_size, self.angular_accuracy_deg)

    def __repr__(self) -> str:
        nx, ny = self.projector_resolution
        spacing = ("auto" if self.projector_spacing is None else f"{self.projector_spacing:.4g} m")
        step = np.degrees(np.diff([p.angle for p in self.projectors]))
        pitch = f"pitch {step.min():.3g}-{step.max():.3g} deg" if step.size else "one projector"
        return (
            f"Display[{self.name}](\n"
            f"  screen     = {self.screen_width:g} x {self.screen_height:g} m, "
            f"s0 = {self.pixel_size * 1e3:g} mm, FOV = {self.fov_deg:g} deg, "
            f"Phi = {self.angular_accuracy_deg:g} deg,\n"
            f"  projectors = {self.projector_count} x {nx}x{ny}, {self.layout} at "
            f"D = {self.projector_distance:.4g} m, spacing {spacing} "
            f"({pitch}), mirrors = {self.mirrors},\n"
            f"  observer   = V ({self.observer_x:g}, {self.observer_height:g}, "
            f"{self.observer_distance:g}) m, h = {self.h:g}\n)")


def available_presets() -> list[str]:
    """Names of the presets shipped in ``presets/``."""
    return sorted(p.stem for p in PRESETS_DIR.glob("*.toml"))


# -- helpers ---------------------------------------------------------------------------------
def _resolve_distance(values: dict, table: dict, source: str) -> None:
    """Projector row distance ``D`` from ``distance`` or from the lens field of view.

    A projector on the screen axis whose (horizontal) lens field of view is ``f`` covers the
    screen width ``W`` exactly at ``D = (W / 2) / tan(f / 2)``; projectors off the axis use the
    same ``D`` with shifted (off-axis) frusta, so each still covers exactly the screen.
    """
    if "distance" in table and "lens_fov_deg" in table:
        raise LfsimError(f"{source}: give projectors.distance or projectors.lens_fov_deg, not both")
    if "distance" in table:
        return
    fov = table.get("lens_fov_deg", DEFAULT_LENS_FOV_DEG)
    if not _is_real(fov) or not 0.0 < fov < 180.0:
        raise LfsimError(f"{source}: projectors.lens_fov_deg must be a number in (0, 180) deg "
                         f"(got {fov!r})")
    width = values.get("screen_width")
    if _is_real(width) and width > 0:
        values["projector_distance"] = 0.5 * width / math.tan(math.radians(fov) / 2)
    elif "screen_width" in values:
        values["projector_distance"] = 1.0  # placeholder: validation reports screen.width first


def _is_real(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_real(obj, field_name: str, lo=None, hi=None, lo_open=False, hi_open=False) -> None:
    v = getattr(obj, field_name)
    key = _KEY_OF[field_name]
    lo_s = "" if lo is None else ("(" if lo_open else "[") + f"{lo:g}"
    hi_s = "" if hi is None else f"{hi:g}" + (")" if hi_open else "]")
    rng = (f" in {lo_s}, {hi_s}" if lo is not None and hi is not None
           else f" {'>' if lo_open else '>='} {lo:g}" if lo is not None else "")
    ok = _is_real(v)
    if ok and lo is not None:
        ok = v > lo if lo_open else v >= lo
    if ok and hi is not None:
        ok = v < hi if hi_open else v <= hi
    if not ok:
        raise LfsimError(f"{key} must be a finite number{rng} (got {v!r})")
    object.__setattr__(obj, field_name, float(v))


def _check_count(v, key: str) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise LfsimError(f"{key} must be an integer >= 1 (got {v!r})")
