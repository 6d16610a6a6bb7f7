"""The light-field display as configuration: screen, optics, projector row, virtual observer.

A :class:`Display` is a frozen, validated record (SPEC §1, §2). It is built from a TOML file, a
nested dict of the same shape, or a named preset in ``presets/``::

    [screen]      width, height (m), pixel_size (s0, m), fov_deg, angular_accuracy_deg (Phi)
    [projectors]  count, resolution = [width, height], layout = "line" | "arc",
                  distance (m) or lens_fov_deg, spacing (m, optional), mirrors (bool),
                  split (bool: side mirrors split every image, see :mod:`.projectors`)
    [observer]    x, height, distance (the virtual observer V, m), h (Eq. 1 multi-view factor)

plus a top-level ``name``. Unknown keys are errors, so a misspelt key never falls back to a default.

A split layout (``split = true``, the seed's display) needs only ``count`` and ``resolution``
under ``[projectors]`` and no ``angular_accuracy_deg``: the row spacing ``W / N``, the mirrors,
the distance ``D = W / (2 tan(FOV/2))`` and ``Phi`` (:func:`angular_accuracy_for_pitch`) are
derived, so changing ``count`` alone gives a valid display; :meth:`Display.design` does the same
from Python. Explicit values override the derived ones.
Coordinates are metres with the screen centred at the origin, ``y`` up, ``x`` right and ``z`` out
of the screen towards the viewers; projectors sit at ``z < 0``, the observer at ``z > 0``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._params import is_number, number, reject_unknown
from ..errors import LfsimError

if TYPE_CHECKING:   # for the signatures only: projectors imports this module
    from .projectors import MirrorPlane, Projector, VirtualCentre

PRESETS_DIR = Path(__file__).with_name("presets")
LAYOUTS = ("line", "arc")

#: default horizontal lens field of view (deg) when neither distance nor lens_fov_deg is given
#: (whole-screen layouts; a split layout's lens covers the display's FOV)
DEFAULT_LENS_FOV_DEG = 40.0
#: largest lobe-overlap ripple (relative, +-) the derived Phi allows (angular_accuracy_for_pitch)
RIPPLE_BOUND = 0.04
#: Phi is derived in steps of this many degrees (how a screen's diffuser is specified)
PHI_STEP_DEG = 0.1

# TOML section -> key -> Display field. ``lens_fov_deg`` is not a field: it resolves to distance.
_SCHEMA: dict[str, dict[str, str]] = {
    "screen": {"width": "screen_width", "height": "screen_height", "pixel_size": "pixel_size",
               "fov_deg": "fov_deg", "angular_accuracy_deg": "angular_accuracy_deg"},
    "projectors": {"count": "projector_count", "resolution": "projector_resolution",
                   "layout": "layout", "distance": "projector_distance",
                   "spacing": "projector_spacing", "mirrors": "mirrors", "split": "split"},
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
    split : bool
        Split layout: a row spanning the screen width whose on-axis images the mirrors split into
        a direct and a reflected part (:mod:`.projectors`, "Layouts"); default False (every image
        covers exactly the screen).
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
    split: bool = False

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "display") -> Display:
        """Build from a nested dict shaped like the TOML file; ``source`` names it in errors."""
        if not isinstance(d, dict):
            raise LfsimError(f"{source}: expected a table of sections, got {type(d).__name__}")
        reject_unknown(d, [*_SCHEMA, "name"], source)
        values: dict[str, Any] = {"name": d.get("name", source)}
        for section, keys in _SCHEMA.items():
            table = d.get(section, {})
            if not isinstance(table, dict):
                raise LfsimError(f"{source}: [{section}] must be a table")
            allowed = set(keys) | ({"lens_fov_deg"} if section == "projectors" else set())
            reject_unknown(table, allowed, source, prefix=f"{section}.")
            for key, field_name in keys.items():
                if key in table:
                    values[field_name] = table[key]
        values.setdefault("projector_spacing", None)
        values.setdefault("split", False)
        split = values["split"] is True
        values.setdefault("mirrors", split)
        values.setdefault("layout", "line")
        values.setdefault("observer_x", 0.0)
        values.setdefault("h", 1.0)
        _resolve_distance(values, d.get("projectors", {}), source)
        if split:
            _resolve_split_phi(values)
        missing = [_KEY_OF[f.name] for f in fields(cls) if f.name not in values]
        if missing:
            raise LfsimError(f"{source}: missing key(s) {', '.join(missing)}")
        try:
            return cls(**values)
        except LfsimError as e:
            raise LfsimError(f"{source}: {e}") from None

    @classmethod
    def from_toml(cls, path: str | Path, overrides: dict[str, Any] | None = None) -> Display:
        """Load a display from a TOML file (see the module docstring for the keys); ``overrides``
        maps dotted keys (``projectors.count``) to values set before validation."""
        path = Path(path)
        try:
            with path.open("rb") as f:
                d = tomllib.load(f)
        except FileNotFoundError:
            raise LfsimError(f"display file {path} not found") from None
        except tomllib.TOMLDecodeError as e:
            raise LfsimError(f"{path}: not valid TOML ({e})") from None
        d.setdefault("name", path.stem)
        if overrides:
            from .._overrides import apply_overrides

            d = apply_overrides(d, overrides, str(path))
        return cls.from_dict(d, source=str(path))

    @classmethod
    def load(cls, spec: str | Path, overrides: dict[str, Any] | None = None) -> Display:
        """A preset name (:func:`available_presets`) or a TOML file path: what ``--display``
        accepts. ``overrides`` (dotted keys, e.g. ``{"projectors.count": 48}``) are set on the
        table before validation, so an unknown key is the same error as in a file."""
        spec = str(spec)
        if spec.endswith(".toml") or Path(spec).is_file():
            return cls.from_toml(spec, overrides)
        display = cls.preset(spec)                        # an unknown name: the preset's error
        return cls.from_toml(PRESETS_DIR / f"{spec}.toml", overrides) if overrides else display

    @classmethod
    def preset(cls, name: str = "holovizio72") -> Display:
        """A display shipped in ``presets/``: ``'holovizio72'`` (the seed's display, split
        layout), ``'unsplit72'`` (the same screen with 72 whole-screen projectors) or ``'small'``."""
        path = PRESETS_DIR / f"{name}.toml"
        if not path.is_file():
            raise LfsimError(f"unknown display preset {name!r}; available: "
                             f"{', '.join(available_presets())}")
        return cls.from_toml(path)

    @classmethod
    def design(cls, count: int, *, fov_deg: float = 50.0, width: float = 1.60,
               height: float = 0.90, pixel_size: float = 0.0015, distance: float | None = None,
               phi_deg: float | None = None, resolution: tuple[int, int] = (800, 600),
               mirrors: bool = True, observer: tuple[float, float, float] = (0.0, 0.0, 2.0),
               h: float = 1.0, name: str | None = None) -> Display:
        """A display of ``count`` projectors whose layout is derived, not configured.

        ``mirrors=True`` (default): the split layout of the seed's display (:mod:`.projectors`).
        A row spanning the screen width, spacing ``W / N``, at ``D = W / (2 tan(FOV/2))`` (the
        on-axis lens FOV equals the display's; a deeper row leaves the edges of the FOV dark,
        a shallower one wastes beams beyond it); mirrors at ``x = +-W/2`` split each image; the
        virtual row over ``[-W, W]`` is seen at pitch ``p = W / (N D)`` from every screen point.
        ``mirrors=False``: a whole-screen row without mirrors, at ``D`` (default the split one),
        spanning the full FOV from every screen point: spacing ``d = (W + 2 D tan(FOV/2)) / N``,
        pitch ``p = d / D``.

        ``Phi`` defaults to :func:`angular_accuracy_for_pitch` ``(p)`` (lobe-overlap ripple
        <= 4 %, 0.1 deg steps): 0.8 deg for the seed's 72 projectors. Lengths in metres, angles in
        degrees; ``observer`` is ``V``. Raises :class:`LfsimError` if the result cannot light the
        whole screen from ``V`` (:func:`check_lit_from_observer`), naming why.
        """
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise LfsimError(f"design: count must be an integer >= 1 (got {count!r})")
        cfg: dict[str, Any] = {
            "name": name or f"design{count}{'' if mirrors else '_unsplit'}",
            "screen": {"width": width, "height": height, "pixel_size": pixel_size,
                       "fov_deg": fov_deg},
            "projectors": {"count": count, "resolution": list(resolution), "split": bool(mirrors),
                           "mirrors": bool(mirrors)},
            "observer": {"x": observer[0], "height": observer[1], "distance": observer[2], "h": h}}
        if distance is not None:
            cfg["projectors"]["distance"] = distance
        if phi_deg is not None:
            cfg["screen"]["angular_accuracy_deg"] = phi_deg
        if not mirrors:
            if not (_is_real(fov_deg) and 0 < fov_deg < 180 and _is_real(width) and width > 0):
                raise LfsimError("design: fov_deg must be in (0, 180) and width > 0")
            t = math.tan(math.radians(fov_deg) / 2)
            dist = distance if distance is not None else width / (2 * t)
            if not (_is_real(dist) and dist > 0):
                raise LfsimError(f"design: distance must be > 0 m (got {distance!r})")
            spacing = (width + 2 * dist * t) / count
            cfg["projectors"].update(distance=dist, spacing=spacing)
            cfg["screen"].setdefault("angular_accuracy_deg",
                                     angular_accuracy_for_pitch(spacing / dist))
        display = cls.from_dict(cfg, source="design")
        check_lit_from_observer(display)
        return display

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
        for f in ("mirrors", "split"):
            if not isinstance(getattr(self, f), bool):
                raise LfsimError(f"{_KEY_OF[f]} must be true or false (got {getattr(self, f)!r})")
        from .projectors import check_layout
        check_layout(self)
        if self.split:
            check_lit_from_observer(self)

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
    def projectors(self) -> tuple[Projector, ...]:
        """The projectors, left to right, as a tuple of :class:`.projectors.Projector`."""
        from .projectors import projector_row
        return projector_row(self)

    @property
    def projector_positions(self) -> np.ndarray:
        """Unfolded centres of projection ``C`` (:attr:`.Projector.position`: the hardware on a
        split layout, the virtual centre of a whole-screen projector folded by a mirror), shape
        (count, 3), m. A pixel's own centre: :meth:`.Projector.pixel_centres`."""
        return np.array([p.position for p in self.projectors])

    @property
    def mirror_planes(self) -> tuple[MirrorPlane, ...]:
        """The side mirrors as :class:`.projectors.MirrorPlane` rectangles (left, right), or
        ``()`` without mirrors."""
        from .projectors import mirror_planes
        return mirror_planes(self)

    def virtual_centres(self) -> tuple[VirtualCentre, ...]:
        """The centres of projection seen from the screen, left to right, as
        :class:`.projectors.VirtualCentre` (``2N`` uniform ones on a split layout)."""
        from .projectors import virtual_centres
        return virtual_centres(self)

    @property
    def virtual_pitch(self) -> float:
        """Largest slope step (tan units) between neighbouring virtual centres seen from the
        screen centre; ``W / (N D)`` on a split layout."""
        e = np.array([c.position for c in self.virtual_centres()])
        a = np.sort(e[:, 0] / -e[:, 2])
        return float(np.diff(a).max()) if len(a) > 1 else float("inf")

    def viewing_zone(self, z: float) -> tuple[float, float]:
        """``(x_min, x_max)`` in metres of the eyes at distance ``z`` (m) that every screen point
        sees within the field of view, ``|x| + W/2 <= z tan(FOV/2)``; on a row that covers the
        full FOV from every screen point (:mod:`.projectors`, "Coverage") these eyes see the whole
        screen lit. Empty (``x_min > x_max``) closer than ``W / (2 tan(FOV/2))``."""
        half = float(z) * math.tan(self.fov / 2) - self.screen_width / 2
        return (-half, half)

    def spatial_resolution(self, z: float | np.ndarray) -> float | np.ndarray:
        """``s(z)`` in metres at distance ``z`` (m) from the screen (SPEC §1); array in, array out."""
        from .resolution import spatial_resolution
        return spatial_resolution(z, self.pixel_size, self.angular_accuracy_deg)

    def __repr__(self) -> str:
        nx, ny = self.projector_resolution
        spacing = ("auto" if self.projector_spacing is None else f"{self.projector_spacing:.4g} m")
        step = np.degrees(np.diff([p.angle for p in self.projectors]))
        pitch = f"pitch {step.min():.3g}-{step.max():.3g} deg" if step.size else "one projector"
        if self.split:
            pitch = (f"split into {len(self.virtual_centres())} virtual centres, pitch "
                     f"{math.degrees(math.atan(self.virtual_pitch)):.3g} deg")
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
    # a split layout's on-axis lens spans the display's FOV (D = W / (2 tan(FOV/2)))
    default = values.get("fov_deg") if values.get("split") is True else DEFAULT_LENS_FOV_DEG
    fov = table.get("lens_fov_deg", default)
    if not _is_real(fov) or not 0.0 < fov < 180.0:
        raise LfsimError(f"{source}: projectors.lens_fov_deg must be a number in (0, 180) deg "
                         f"(got {fov!r})")
    width = values.get("screen_width")
    if _is_real(width) and width > 0:
        values["projector_distance"] = 0.5 * width / math.tan(math.radians(fov) / 2)
    elif "screen_width" in values:
        values["projector_distance"] = 1.0  # placeholder: validation reports screen.width first


def angular_accuracy_for_pitch(pitch: float, ripple: float = RIPPLE_BOUND,
                               step_deg: float = PHI_STEP_DEG) -> float:
    """``Phi`` (deg) for a row seen at the uniform slope pitch ``pitch`` (tan units).

    A Gaussian lobe of slope FWHM ``w = 2 tan(Phi/2)`` (``sigma = w / 2.3548``) repeated at pitch
    ``p`` sums, by Poisson's formula, to ``(1/p) (1 + 2 sum_k exp(-2 pi^2 k^2 sigma^2 / p^2)
    cos(2 pi k a / p))``: a relative ripple of ``+-2 exp(-2 pi^2 sigma^2 / p^2)`` (the ``k = 1``
    term; the next is below 1e-6 here). It stays within ``ripple`` for
    ``sigma >= p sqrt(ln(2 / ripple) / (2 pi^2))``, i.e. ``w >= 1.048 p`` at 4 %. The smallest such
    ``Phi``, rounded up to ``step_deg``, is returned. The seed's display: ``p = W / (N D) =
    0.01295`` (0.742 deg) for 72 projectors, ``w >= 0.01358``, ``Phi >= 0.778 deg`` -> 0.8 deg, which
    leaves a ripple of +-3.2 %.
    """
    sigma = pitch * math.sqrt(math.log(2.0 / ripple) / (2.0 * math.pi ** 2))
    phi = math.degrees(2.0 * math.atan(sigma * 2.0 * math.sqrt(2.0 * math.log(2.0)) / 2.0))
    return round(math.ceil(phi / step_deg - 1e-9) * step_deg, 9)


def lobe_ripple(pitch: float, phi_deg: float) -> float:
    """The relative lobe-overlap ripple ``2 exp(-2 pi^2 sigma^2 / p^2)`` of a Gaussian lobe of
    FWHM ``phi_deg`` on a row at slope pitch ``pitch`` (see :func:`angular_accuracy_for_pitch`)."""
    sigma = 2.0 * math.tan(math.radians(phi_deg) / 2) / (2.0 * math.sqrt(2.0 * math.log(2.0)))
    return 2.0 * math.exp(-2.0 * math.pi ** 2 * (sigma / pitch) ** 2)


def _resolve_split_phi(values: dict) -> None:
    """Derived ``Phi`` of a split layout when not given: the pitch is ``W / (N D)``."""
    if "angular_accuracy_deg" in values:
        return
    w, n, dist = (values.get(k) for k in ("screen_width", "projector_count", "projector_distance"))
    if _is_real(w) and _is_real(dist) and isinstance(n, int) and w > 0 and dist > 0 and n >= 1:
        values["angular_accuracy_deg"] = angular_accuracy_for_pitch(w / (n * dist))


def check_lit_from_observer(display: Display, samples: int = 161) -> None:
    """Raise :class:`LfsimError` if some screen point cannot light the virtual observer ``V``.

    For screen points ``X`` across the width, ``V`` must be seen within the display's FOV
    (``|V_x - X_x| / V_z <= tan(FOV/2)``) and within the beams arriving at ``X`` (the slopes
    ``(X_x - E'_x) / -E'_z`` of the virtual centres lighting ``X``, widened by half a pitch).
    """
    v, t = display.observer, math.tan(display.fov / 2)
    centres = display.virtual_centres()
    e = np.array([c.position for c in centres])
    rng = np.array([c.screen_range for c in centres])
    slopes = np.sort((0.0 - e[:, 0]) / -e[:, 2])
    half_pitch = 0.5 * float(np.diff(slopes).max()) if len(slopes) > 1 else 0.0
    for x in np.linspace(-display.screen_width / 2, display.screen_width / 2, samples):
        a_v = (v[0] - x) / v[2]
        if abs(a_v) > t + 1e-9:
            raise LfsimError(
                f"the layout leaves the screen partly unlit from V: screen x = {x:+.3f} m sees V "
                f"at {math.degrees(math.atan(abs(a_v))):.1f} deg, outside the field of view "
                f"(+-{display.fov_deg / 2:g} deg); move V back to z >= "
                f"{(display.screen_width / 2 + abs(v[0])) / t:.3g} m")
        lit = (rng[:, 0] <= x + 1e-12) & (x - 1e-12 <= rng[:, 1])
        a = (x - e[lit, 0]) / -e[lit, 2]
        if not lit.any() or not a.min() - half_pitch <= a_v <= a.max() + half_pitch:
            raise LfsimError(
                f"the layout leaves the screen partly unlit from V: no projector beam through "
                f"screen x = {x:+.3f} m continues towards V; the row is too narrow for "
                f"projectors.distance = {display.projector_distance:.4g} m (a split row needs "
                f"D <= W / (2 tan(FOV/2)) = {display.screen_width / (2 * t):.4g} m)")


_is_real = is_number   # a finite number, not a bool


def _check_real(obj, field_name: str, lo=None, hi=None, lo_open=False, hi_open=False) -> None:
    v = number(getattr(obj, field_name), _KEY_OF[field_name], lo=lo, hi=hi, lo_open=lo_open,
               hi_open=hi_open)
    object.__setattr__(obj, field_name, v)


def _check_count(v, key: str) -> None:
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise LfsimError(f"{key} must be an integer >= 1 (got {v!r})")
