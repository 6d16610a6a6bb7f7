"""Transfer functions: the optical properties of the scalar ``s`` (SPEC §3).

A :class:`TransferFunction` gives, for every scalar, five attributes as piecewise-linear functions
of control points:

==============  ==========================  =======================================================
attribute       range                       meaning
==============  ==========================  =======================================================
``extinction``  ``τ ≥ 0``                   absorption + out-scattering, per unit length (below)
``color``       ``c ∈ [0, 1]³`` (RGB)       emitted colour; ``k̃ = τ c`` is what gets integrated
``importance``  ``i ∈ [0, 1]``              MImDA importance (SPEC Eq. 3)
``refraction``  ``n > 0``                   refraction index for continuous refraction
==============  ==========================  =======================================================

Conventions
-----------
*Scalar axis.* Control points sit on a **normalised axis** ``u ∈ [0, 1]``, so one preset serves
volumes of any dtype and range. ``value_range = (lo, hi)`` (source units) maps ``u = 0`` to ``lo``
and ``u = 1`` to ``hi``; it can be stored with the transfer function or given when the tables are
bound (typically the volume's ``[min, max]`` or a CT window). Beyond the first and last control
point, and beyond ``[lo, hi]``, every attribute keeps its end value.

*Length unit of τ.* Extinction is per unit length in **normalised model coordinates, where the
volume's longest edge has length 1** (the volume fits the unit cube). Optical depth then does not
depend on the voxel resolution: a 128³ and a 512³ scan of the same object look the same, and
``τ = 50`` means transmittance ``e⁻¹`` over 2 % of the volume. The ray caster converts its step
length to this unit.

*Importance range.* ``[0, 1]`` rather than the open ``(0, 1)`` of SPEC §3: MImDA's ``β = 1 − γ δ``
stays ≥ ``1 − γ > 0`` for any importance in ``[0, 1]`` because ``γ < 1``, and the band picker (SPEC
§4) uses exactly 0 and 1.

Sources: :meth:`TransferFunction.from_dict`, :meth:`~TransferFunction.from_toml`,
:meth:`~TransferFunction.preset` (TOML files in ``presets/``). Example TOML::

    name = "ct_bone"
    extinction = [[0.0, 0.0], [0.35, 0.0], [0.5, 150.0]]    # [u, τ]
    color = [[0.0, 0.9, 0.8, 0.7], [1.0, 1.0, 1.0, 1.0]]    # [u, r, g, b]
    importance = [[0.0, 0.2], [0.5, 1.0]]                   # optional, default 0.5
    refraction = [[0.0, 1.0], [0.5, 1.3]]                   # optional, default 1.0
    value_range = [0.0, 4095.0]                             # optional, default: given at bind time
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..._params import reject_unknown
from ...errors import LfsimError

PRESET_DIR = Path(__file__).with_name("presets")

#: attribute -> (number of values per control point, check of one value, what the check demands)
_ATTRIBUTES = {
    "extinction": (1, lambda v: v >= 0.0, ">= 0 (per unit length, volume's longest edge = 1)"),
    "color":      (3, lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
    "importance": (1, lambda v: 0.0 <= v <= 1.0, "in [0, 1]"),
    "refraction": (1, lambda v: v > 0.0, "> 0"),
}
_DEFAULTS = {"importance": ((0.0, 0.5),), "refraction": ((0.0, 1.0),)}
_KEYS = ("type", "name", "description", "value_range", *_ATTRIBUTES)

Points = tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class TransferFunction:
    """Piecewise-linear transfer function on the normalised scalar axis ``u ∈ [0, 1]``.

    Each attribute is a tuple of control points ``(u, value)`` (``(u, r, g, b)`` for ``color``)
    with strictly increasing ``u``; one point means a constant. See the module docstring for
    units and ranges. Construction validates everything and raises :class:`LfsimError`.

    Parameters
    ----------
    extinction, color : control points, required.
    importance, refraction : control points; default constant 0.5 and 1.0.
    value_range : ``(lo, hi)`` in source units mapped to ``u = 0, 1``, or ``None`` to leave it
        to bind time (where ``None`` again means the scalars are already normalised).
    name, description : for logs and presets.
    """

    extinction: Points
    color: Points
    importance: Points = _DEFAULTS["importance"]
    refraction: Points = _DEFAULTS["refraction"]
    value_range: tuple[float, float] | None = None
    name: str = "custom"
    description: str = ""

    def __post_init__(self) -> None:
        for attr in _ATTRIBUTES:
            object.__setattr__(self, attr, _validate_points(self.name, attr, getattr(self, attr)))
        if self.value_range is not None:
            object.__setattr__(self, "value_range", validate_value_range(self.value_range,
                                                                          f"{self.name}: value_range"))

    # -- construction ----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: dict, *, name: str | None = None) -> "TransferFunction":
        """Build from a dict with the TOML keys (unknown keys are an error)."""
        if not isinstance(d, dict):
            raise LfsimError(f"a transfer function must be a table/dict, got {type(d).__name__}")
        label = name or str(d.get("name", "custom"))
        reject_unknown(d, _KEYS, f"transfer function {label!r}")
        if d.get("type", "piecewise_linear") != "piecewise_linear":
            raise LfsimError(f"transfer function {label!r}: type {d['type']!r} is not supported; "
                             "use type = \"piecewise_linear\" or leave it out")
        for required in ("extinction", "color"):
            if required not in d:
                raise LfsimError(f"transfer function {label!r}: missing {required!r} control points "
                                 f"(e.g. {required} = [[0.0, ...], [1.0, ...]])")
        kwargs = {k: d[k] for k in (*_ATTRIBUTES, "value_range", "description") if k in d}
        return cls(name=label, **kwargs)

    def to_dict(self) -> dict:
        """Every control point, the value range, name and description as JSON-able lists:
        ``TransferFunction.from_dict(tf.to_dict()) == tf`` (floats round-trip exactly)."""
        out = {"type": "piecewise_linear", "name": self.name, "description": self.description}
        out.update({a: [list(p) for p in getattr(self, a)] for a in _ATTRIBUTES})
        if self.value_range is not None:
            out["value_range"] = list(self.value_range)
        return out

    def same_function(self, other: "TransferFunction") -> bool:
        """True if ``other`` has the same control points and value range (name and description
        aside): the two render identical images."""
        strip = lambda d: {k: v for k, v in d.items() if k not in ("name", "description")}  # noqa: E731
        return strip(self.to_dict()) == strip(other.to_dict())

    @classmethod
    def from_toml(cls, path: str | Path, overrides: dict | None = None) -> "TransferFunction":
        """Load a TOML file (keys as in the module docstring); ``name`` defaults to the file stem.
        ``overrides`` maps dotted keys to values set before validation (:mod:`lfsim._overrides`)."""
        path = Path(path)
        try:
            with open(path, "rb") as f:
                d = tomllib.load(f)
        except FileNotFoundError:
            raise LfsimError(f"transfer function file {path} not found") from None
        except tomllib.TOMLDecodeError as e:
            raise LfsimError(f"transfer function file {path} is not valid TOML: {e}") from None
        except UnicodeDecodeError:
            raise LfsimError(f"transfer function file {path} is not text (binary data); give a "
                             "TOML file or a preset name") from None
        if overrides:
            from ..._overrides import apply_overrides

            d = apply_overrides(d, overrides, f"transfer function {path.stem!r}")
        return cls.from_dict(d, name=str(d.get("name", path.stem)))

    @classmethod
    def load(cls, spec: str | Path, overrides: dict | None = None) -> "TransferFunction":
        """A preset name (:meth:`presets`) or a TOML file path: what ``--tf`` accepts.
        ``overrides`` (dotted keys, e.g. ``{"extinction": [[0, 0], [1, 20]]}``) are set on the
        table before validation, so an unknown key is the same error as in a file."""
        spec = str(spec)
        if spec.endswith(".toml") or Path(spec).exists():
            from ...volume.source import check_input

            return cls.from_toml(check_input(spec, "file"), overrides)   # a pipe would hang
        tf = cls.preset(spec)                             # an unknown name: the preset's error
        return cls.from_toml(PRESET_DIR / f"{spec}.toml", overrides) if overrides else tf

    @classmethod
    def preset(cls, name: str) -> "TransferFunction":
        """One of the presets shipped in ``presets/`` (see :meth:`presets`)."""
        if name not in cls.presets():
            raise LfsimError(f"unknown transfer function preset {name!r}; "
                             f"available: {', '.join(cls.presets())}")
        return cls.from_toml(PRESET_DIR / f"{name}.toml")

    @staticmethod
    def presets() -> tuple[str, ...]:
        """Names of the shipped presets, sorted."""
        return tuple(sorted(p.stem for p in PRESET_DIR.glob("*.toml")))

    # -- evaluation (NumPy, float64) -------------------------------------------------------
    def evaluate(self, attr: str, u) -> np.ndarray:
        """Attribute ``attr`` at normalised scalars ``u`` (any shape ``S``).

        Returns shape ``S`` (``S + (3,)`` for ``color``); ends are held constant.
        """
        if attr not in _ATTRIBUTES:
            raise LfsimError(f"unknown attribute {attr!r}; use one of {', '.join(_ATTRIBUTES)}")
        pts = np.asarray(getattr(self, attr), dtype=np.float64)
        u = np.asarray(u, dtype=np.float64)
        cols = [np.interp(u, pts[:, 0], pts[:, k]) for k in range(1, pts.shape[1])]
        return cols[0] if len(cols) == 1 else np.stack(cols, axis=-1)

    def weighted_color(self, u) -> np.ndarray:
        """Extinction-weighted colour ``k̃ = τ c`` at ``u``, shape ``S + (3,)``."""
        return self.evaluate("extinction", u)[..., None] * self.evaluate("color", u)

    @property
    def max_importance(self) -> float:
        """Largest importance anywhere (``i_max^TF`` of SPEC Eq. 3's termination bound)."""
        return max(p[1] for p in self.importance)

    def breakpoints(self) -> np.ndarray:
        """Sorted union of all control point positions (where some attribute has a kink)."""
        return np.unique([p[0] for a in _ATTRIBUTES for p in getattr(self, a)])

    def __repr__(self) -> str:
        def pts(points: Points) -> str:
            return "[" + ", ".join("(" + ", ".join(f"{v:g}" for v in p) + ")" for p in points) + "]"
        vr = "None" if self.value_range is None else f"({self.value_range[0]:g}, {self.value_range[1]:g})"
        body = ", ".join(f"{a}={pts(getattr(self, a))}" for a in _ATTRIBUTES)
        return f"TransferFunction(name={self.name!r}, value_range={vr}, {body})"


# -- validation helpers -------------------------------------------------------------------------
def validate_value_range(value_range, what: str = "value_range") -> tuple[float, float]:
    """``(lo, hi)`` as floats with ``lo < hi``, both finite; else :class:`LfsimError`."""
    try:
        lo, hi = (float(v) for v in value_range)
    except (TypeError, ValueError):
        raise LfsimError(f"{what} must be two numbers [lo, hi], got {value_range!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise LfsimError(f"{what} must be finite with lo < hi, got [{lo:g}, {hi:g}]")
    return lo, hi


def _real(v) -> float:
    """``float(v)``, but a bool is a TypeError (``True`` is not the number 1, see lfsim._params)."""
    if isinstance(v, (bool, np.bool_)):
        raise TypeError("a bool is not a number")
    return float(v)


def _validate_points(tf: str, attr: str, points) -> Points:
    """Control points as a tuple of float tuples, checked for shape, order, finiteness, range."""
    width, ok, demand = _ATTRIBUTES[attr]
    where = f"transfer function {tf!r}: {attr}"
    shape = "[u, r, g, b]" if width == 3 else "[u, value]"
    if isinstance(points, (str, bytes)) or not hasattr(points, "__len__") or len(points) == 0:
        raise LfsimError(f"{where} must be a non-empty list of control points {shape}")
    out = []
    for k, p in enumerate(points):
        try:
            p = tuple(_real(v) for v in p)
        except (TypeError, ValueError):
            raise LfsimError(f"{where} control point {k} must be numbers {shape}, got {p!r}") from None
        if len(p) != width + 1:
            raise LfsimError(f"{where} control point {k} has {len(p)} numbers; expected {shape}")
        if not all(math.isfinite(v) for v in p):
            raise LfsimError(f"{where} control point {k} {list(p)} holds NaN or Inf; use finite numbers")
        if not 0.0 <= p[0] <= 1.0:
            raise LfsimError(f"{where} control point {k} sits at u={p[0]:g}; positions are on the "
                             "normalised axis [0, 1] (map source units with value_range)")
        if out and p[0] <= out[-1][0]:
            raise LfsimError(f"{where}: non-monotonic control points: point {k} at u={p[0]:g} does "
                             f"not come after point {k - 1} at u={out[-1][0]:g}; positions must be "
                             "strictly increasing")
        bad = [v for v in p[1:] if not ok(v)]
        if bad:
            raise LfsimError(f"{where} control point {k} has value {bad[0]:g}; {attr} must be {demand}")
        out.append(p)
    return tuple(out)
