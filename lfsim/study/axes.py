"""Swept axes: lists and ranges, crossed or zipped into dimensions, expanded into configurations.

A :class:`Dimension` is one axis of the result Dataset: a crossed axis alone, or a zip group of
axes of equal length walked together. The configurations are the C-order product of the
dimensions (the last varies fastest); configuration ``k`` is task ``k``.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass

import numpy as np

from ..errors import LfsimError

RANGE_KEYS = {"start", "stop", "num", "step"}


def dim_name(key: str) -> str:
    """The Dataset name of an axis key: ``'observer.h'`` -> ``'observer_h'``."""
    return key.replace(".", "_")


def is_range(v) -> bool:
    """A ``{start, stop, num | step}`` table (as opposed to a nested table of keys)."""
    return isinstance(v, dict) and bool(v) and set(v) <= RANGE_KEYS and "start" in v


def expand(where: str, raw) -> tuple:
    """The values of one axis from a list or a range table.

    ``{start, stop, num}``: ``num`` values from ``start`` to ``stop``, both included
    (``numpy.linspace``). ``{start, stop, step}``: ``start, start + step, ...`` up to ``stop``
    (included when it is hit to within ``1e-9`` of a step). Integers stay integers when start and
    step are integers. Raises :class:`LfsimError` for an empty axis, a malformed range or a value
    that is not a number, string, bool or list.
    """
    if is_range(raw):
        values = _range(where, raw)
    elif isinstance(raw, list):
        values = tuple(raw)
    else:
        raise LfsimError(f"{where}: an axis is a list of values or a range "
                         f"{{start, stop, num}} / {{start, stop, step}} (got {raw!r})")
    if not values:
        raise LfsimError(f"{where}: the axis is empty; give at least one value")
    for v in values:
        if not isinstance(v, (int, float, str, bool, list)):
            raise LfsimError(f"{where}: value {v!r} is not a number, string, bool or list")
    return values


def _range(where: str, r: dict) -> tuple:
    if ("num" in r) == ("step" in r) or "stop" not in r:
        raise LfsimError(f"{where}: a range needs start, stop and one of num or step (got {r})")
    start, stop = r["start"], r["stop"]
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
               for v in (start, stop)):
        raise LfsimError(f"{where}: range start and stop must be finite numbers (got {r})")
    if "num" in r:
        n = r["num"]
        if not isinstance(n, int) or isinstance(n, bool) or n < 0:
            raise LfsimError(f"{where}: range num must be an integer >= 1 (got {n!r})")
        return tuple(float(v) for v in np.linspace(start, stop, n))
    step = r["step"]
    if not (isinstance(step, (int, float)) and not isinstance(step, bool) and step != 0
            and math.isfinite(step)):
        raise LfsimError(f"{where}: range step must be a non-zero finite number (got {step!r})")
    n = math.floor((stop - start) / step + 1e-9) + 1
    ints = all(isinstance(v, int) for v in (start, step))
    return tuple((start + k * step) if ints else float(start + k * step) for k in range(max(n, 0)))


def coordinate(values: tuple) -> np.ndarray:
    """The Dataset coordinate of an axis: numbers and strings as they are, lists as JSON text."""
    if any(isinstance(v, list) for v in values):
        return np.array([json.dumps(v) for v in values])
    if any(isinstance(v, str) for v in values):
        return np.array([str(v) for v in values])
    return np.array(values)


@dataclass(frozen=True)
class Axis:
    key: str
    values: tuple

    @property
    def name(self) -> str:
        return dim_name(self.key)


@dataclass(frozen=True)
class Dimension:
    """One Dataset dimension: ``axes`` (one if crossed, several if zipped) of equal length."""

    name: str
    axes: tuple[Axis, ...]

    def __len__(self) -> int:
        return len(self.axes[0].values)

    def point(self, i: int) -> dict:
        """Key -> value of every axis at index ``i``."""
        return {a.key: a.values[i] for a in self.axes}


def crossed(key: str, raw) -> Dimension:
    axis = Axis(key, expand(f"sweep.{key}", raw))
    return Dimension(axis.name, (axis,))


def zipped(name: str, table: dict) -> Dimension:
    """A zip group: every entry an axis, all of one length."""
    if not table:
        raise LfsimError(f"sweep.zip {name!r} has no axes; give two or more keys, or drop it")
    axes = tuple(Axis(k, expand(f"sweep.zip {name!r}: {k}", v)) for k, v in table.items())
    lengths = {a.key: len(a.values) for a in axes}
    if len(set(lengths.values())) != 1:
        raise LfsimError(f"sweep.zip {name!r}: zipped axes must have one length (got "
                         f"{', '.join(f'{k} {n}' for k, n in lengths.items())})")
    return Dimension(name, axes)


def configurations(dims: tuple[Dimension, ...]) -> list[dict]:
    """Every configuration (key -> value), C order over ``dims``: task ``k`` is entry ``k``.
    No dimensions: one configuration, the base."""
    out = []
    for idx in itertools.product(*(range(len(d)) for d in dims)):
        c = {}
        for d, i in zip(dims, idx):
            c.update(d.point(i))
        out.append(c)
    return out


def shape(dims: tuple[Dimension, ...]) -> tuple[int, ...]:
    return tuple(len(d) for d in dims)
