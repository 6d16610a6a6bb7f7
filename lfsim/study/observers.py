"""The observers of a study: a grid, a list, or a population drawn with a fixed seed.

An observer is a head: a centre position ``(x, y, z)`` in display metres (``y`` the eye height,
``z`` the distance from the screen), an interocular distance and a pupil diameter. It has one eye
(``"centre"``, at its position) or, binocular, two (``"left"``, ``"right"``, an
:class:`~lfsim.observer.eye.EyePair` ``ipd`` apart, both looking at the screen centre).

A population draws every quantity from its own stream of one ``numpy.random.default_rng(seed)``
in a fixed order (x, y, z, ipd, pupil), so a seed gives the same people on every machine and
adding a quantity's spread does not move the others. Each quantity is a number (constant),
``[lo, hi]`` (uniform) or ``{mean, std}`` (normal; ipd and pupil are clipped to the ranges the
eye model accepts: ``(0, 0.2)`` m and ``[0, 0.05)`` m).

``fov_x_deg`` is the horizontal field of view of every eye (:class:`~lfsim.observer.eye.Eye`'s);
the old key ``fov_deg`` (the same, horizontal) is still read with a :class:`DeprecationWarning`,
and both at once is an error.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from .. import _params
from ..errors import LfsimError
from .axes import expand

KINDS = ("grid", "list", "population")
_COMMON = {"kind", "resolution", "fov_x_deg", "binocular", "ipd", "pupil", "pupil_samples"}
_OLD = {"fov_deg"}                             # deprecated names, still read (fov_x_deg's)
_KEYS = {"grid": _COMMON | {"x", "y", "z"}, "list": _COMMON | {"positions"},
         "population": _COMMON | {"count", "seed", "x", "y", "z"}}
#: population defaults: a seated audience around the virtual observer
DEFAULT_IPD = 0.063
QUANTITIES = ("x", "y", "z", "ipd", "pupil")


@dataclass(frozen=True)
class Observers:
    """The observers, as arrays along the ``observer`` dimension.

    positions : (n, 3) metres. ipd, pupil : (n,) metres. resolution : eye image ``(W, H)`` px.
    fov_x_deg : horizontal FOV of every eye, degrees (None: the widest an eye needs to see the
    screen, one for all eyes so they render as one batch). pupil_samples : pinholes per pupil.
    """

    positions: np.ndarray
    ipd: np.ndarray
    pupil: np.ndarray
    resolution: tuple[int, int]
    fov_x_deg: float | None = None
    binocular: bool = False
    pupil_samples: int = 8

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def fov_deg(self) -> float | None:
        """Deprecated: the horizontal field of view (:attr:`fov_x_deg`)."""
        warnings.warn("Observers.fov_deg is the horizontal field of view; read fov_x_deg "
                      "(fov_deg is deprecated)", DeprecationWarning, stacklevel=2)
        return self.fov_x_deg

    @property
    def eye_labels(self) -> tuple[str, ...]:
        return ("left", "right") if self.binocular else ("centre",)

    def eye_positions(self) -> np.ndarray:
        """``(n, n_eyes, 3)`` metres."""
        from ..observer.eye import EyePair

        if not self.binocular:
            return self.positions[:, None, :].copy()
        return np.array([[EyePair(tuple(p), ipd=float(d)).left.position,
                          EyePair(tuple(p), ipd=float(d)).right.position]
                         for p, d in zip(self.positions, self.ipd)])

    def eyes(self, screen_size: tuple[float, float]) -> list[list]:
        """Per observer, its :class:`~lfsim.observer.eye.Eye` s on a screen of ``screen_size``,
        all of one resolution and horizontal FOV."""
        from ..observer.eye import Eye, EyeCamera

        pos = self.eye_positions()
        fov = self.fov_x_deg
        if fov is None:
            fov = max(EyeCamera(tuple(p)).auto_fov_deg(screen_size) for p in pos.reshape(-1, 3))
        return [[Eye(tuple(p), resolution=self.resolution, fov_x_deg=fov,
                     pupil_diameter=float(a), samples=self.pupil_samples) for p in row]
                for row, a in zip(pos, self.pupil)]


def parse(table: dict, where: str = "observers") -> Observers:
    """:class:`Observers` from the study's ``[observers]`` table (see :mod:`lfsim.study`)."""
    if not isinstance(table, dict):
        raise LfsimError(f"[{where}] must be a table")
    kind = table.get("kind", "grid")
    if kind not in KINDS:
        raise LfsimError(f"{where}.kind {kind!r} is not one of {', '.join(KINDS)}")
    unknown = sorted(set(table) - _KEYS[kind] - _OLD)
    if unknown:
        raise LfsimError(f"{where}: unknown key {unknown[0]!r} for kind {kind!r}; expected one of "
                         f"{', '.join(sorted(_KEYS[kind]))}")
    if kind == "grid":
        pos = _grid(table, where)
    elif kind == "list":
        pos = _list(table, where)
    if kind == "population":
        pos, ipd, pupil = _population(table, where)
    else:
        n = len(pos)
        ipd = np.full(n, _number(table.get("ipd", DEFAULT_IPD), f"{where}.ipd"))
        pupil = np.full(n, _number(table.get("pupil", 0.0), f"{where}.pupil"))
    fov_key = _params.renamed_key(table, "fov_deg", "fov_x_deg", where,
                                  "the horizontal field of view of every eye")
    obs = Observers(positions=pos, ipd=ipd, pupil=pupil,
                    resolution=_resolution(table.get("resolution", [48, 27]), where),
                    fov_x_deg=None if fov_key is None else _fov(table[fov_key],
                                                                f"{where}.{fov_key}"),
                    binocular=_bool(table, "binocular", where),
                    pupil_samples=table.get("pupil_samples", 8))
    _validate(obs, where)
    return obs


def _grid(t: dict, where: str) -> np.ndarray:
    axes = []
    for k, default in (("x", 0.0), ("y", 0.0), ("z", 2.0)):
        v = t.get(k, default)
        axes.append(np.array([v], float) if _is_number(v)
                    else np.array(expand(f"{where}.{k}", v), float))
    xx, yy, zz = np.meshgrid(*axes, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel(), zz.ravel()], axis=-1)


def _list(t: dict, where: str) -> np.ndarray:
    p = t.get("positions")
    try:
        a = np.array(p, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise LfsimError(f"{where}.positions must be a non-empty list of [x, y, z] (got {p!r})")
    return a


def _population(t: dict, where: str):
    n, seed = t.get("count"), t.get("seed")
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
        raise LfsimError(f"{where}.count must be an integer >= 1 (got {n!r})")
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        raise LfsimError(f"{where}: a population needs seed = an integer >= 0 (got {seed!r}), "
                         "so that it is the same on every run")
    defaults = {"x": 0.0, "y": 0.0, "z": 2.0, "ipd": DEFAULT_IPD, "pupil": 0.0}
    streams = np.random.default_rng(seed).spawn(len(QUANTITIES))   # one stream per quantity
    v = {q: _draw(t.get(q, defaults[q]), n, rng, f"{where}.{q}")
         for q, rng in zip(QUANTITIES, streams)}
    ipd = np.clip(v["ipd"], 1e-3, 0.199)
    pupil = np.clip(v["pupil"], 0.0, 0.0499)
    return np.stack([v["x"], v["y"], v["z"]], axis=-1), ipd, pupil


def _draw(spec, n: int, rng, where: str) -> np.ndarray:
    if _is_number(spec):
        return np.full(n, float(spec))
    if isinstance(spec, list) and len(spec) == 2 and all(_is_number(s) for s in spec):
        lo, hi = float(spec[0]), float(spec[1])
        if not lo <= hi:
            raise LfsimError(f"{where}: uniform range [{lo:g}, {hi:g}] runs backwards")
        return rng.uniform(lo, hi, n)
    if isinstance(spec, dict) and set(spec) == {"mean", "std"} and all(
            _is_number(s) for s in spec.values()) and spec["std"] >= 0:
        return rng.normal(float(spec["mean"]), float(spec["std"]), n)
    raise LfsimError(f"{where} must be a number, [lo, hi] (uniform) or {{mean, std >= 0}} "
                     f"(normal) (got {spec!r})")


def _validate(obs: Observers, where: str) -> None:
    from ..observer.eye import check_eye_positions

    try:
        check_eye_positions(obs.eye_positions().reshape(-1, 3))
    except LfsimError as e:
        raise LfsimError(f"{where}: {e}") from None
    if not (0 < obs.ipd.min() and obs.ipd.max() < 0.2):
        raise LfsimError(f"{where}.ipd must be in (0, 0.2) m")
    if not (0 <= obs.pupil.min() and obs.pupil.max() < 0.05):
        raise LfsimError(f"{where}.pupil must be in [0, 0.05) m")
    s = obs.pupil_samples
    if not (isinstance(s, int) and not isinstance(s, bool) and s >= 1):
        raise LfsimError(f"{where}.pupil_samples must be an integer >= 1 (got {s!r})")


def _fov(v, where: str) -> float:
    """A field of view in (0, 180) degrees."""
    if not (_is_number(v) and 0 < v < 180):
        raise LfsimError(f"{where} must be in (0, 180) degrees (got {v!r})")
    return float(v)


def _resolution(v, where: str) -> tuple[int, int]:
    if not (isinstance(v, list) and len(v) == 2
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in v)):
        raise LfsimError(f"{where}.resolution must be [width, height] pixels >= 1 (got {v!r})")
    return int(v[0]), int(v[1])


def _bool(t: dict, key: str, where: str) -> bool:
    v = t.get(key, False)
    if not isinstance(v, bool):
        raise LfsimError(f"{where}.{key} must be true or false (got {v!r})")
    return v


def _number(v, where: str) -> float:
    if not _is_number(v):
        raise LfsimError(f"{where} must be a number (got {v!r})")
    return float(v)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
