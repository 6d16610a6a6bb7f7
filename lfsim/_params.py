"""Parameter validation: one definition of "a number in (0, 4]", "true or false", "one of …" and
"no unknown keys", shared by every configuration table and settings class.

pbrt's ``ParameterDictionary`` is the model: a table is read through typed getters that mark each
key as used, and :meth:`Params.report_unused` then rejects whatever is left (a misspelt key is an
error, never a silent default). Every message names the key by its full dotted path and says what
is accepted, e.g. ``display.toml: screen.width=True must be a finite number > 0``.

Two layers:

* value checks (:func:`number`, :func:`boolean`, :func:`choice`, :func:`vector`, :func:`string`),
  for settings classes that validate their own fields in ``__post_init__``; :func:`renamed_key`
  reads a key under its new name or, with a :class:`DeprecatedKey` warning, its old one;
* :func:`take` → :class:`Params`, for dicts read from TOML/JSON, whose getters run the value checks
  with the key's dotted path and track the keys used; :func:`reject_unknown` is the one-shot form.

Types are strict on purpose: ``True`` is not the number 1 (Python's ``bool`` is an ``int``
subclass, so ``isinstance(True, int)``), and ``1`` is not ``true``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from .errors import LfsimError

REQUIRED: Any = object()
"""Default of a getter whose key must be present."""


# =============================================================================================
# Value checks
# =============================================================================================
def is_number(v: Any) -> bool:
    """A finite real number, not a bool (NumPy scalars count; bools and NumPy bools do not)."""
    return (isinstance(v, (int, float, np.integer, np.floating))
            and not isinstance(v, (bool, np.bool_)) and math.isfinite(v))


def interval(lo: float | None, hi: float | None, lo_open: bool = False,
             hi_open: bool = False) -> str:
    """The accepted range in words: ``in (0, 4]``, ``> 0``, ``<= 1`` or ``""`` (unbounded)."""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return ""


def _fail(key: str, value: Any, what: str) -> None:
    shown = value.tolist() if isinstance(value, np.ndarray) else value   # one line
    raise LfsimError(f"{key}={shown!r} must be {what}")


def _in_range(v: float, lo, hi, lo_open: bool, hi_open: bool) -> bool:
    return ((lo is None or (v > lo if lo_open else v >= lo))
            and (hi is None or (v < hi if hi_open else v <= hi)))


def number(value: Any, key: str, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False, integer: bool = False,
           unit: str = "") -> float | int:
    """``value`` as a float (an int when ``integer``), or :class:`LfsimError` naming ``key``, the
    range and ``unit``. A bool is rejected; an integral float is accepted where an integer is
    asked for (TOML/JSON write ``1.0`` for 1)."""
    ok = is_number(value) and (not integer or float(value).is_integer())
    if not ok or not _in_range(value, lo, hi, lo_open, hi_open):
        what = " ".join(w for w in ("an integer" if integer else "a finite number",
                                    interval(lo, hi, lo_open, hi_open), unit) if w)
        _fail(key, value, what)
    return int(value) if integer else float(value)


def boolean(value: Any, key: str) -> bool:
    """``value`` if it is ``True`` or ``False`` (a NumPy bool too); 0, 1 and strings are not."""
    if not isinstance(value, (bool, np.bool_)):
        _fail(key, value, "true or false")
    return bool(value)


def choice(value: Any, key: str, options: Iterable[str]) -> str:
    """``value`` if it is one of ``options`` (strings)."""
    options = tuple(options)
    if not isinstance(value, str) or value not in options:
        _fail(key, value, f"one of {', '.join(repr(o) for o in options)}")
    return value


def string(value: Any, key: str) -> str:
    """``value`` if it is a string."""
    if not isinstance(value, str):
        _fail(key, value, "a string")
    return value


def vector(value: Any, key: str, n: int, *, lo: float | None = None, hi: float | None = None,
           nonzero: bool = False, unit: str = "") -> tuple[float, ...]:
    """``value`` as a tuple of ``n`` finite floats (each in ``[lo, hi]``; not all zero when
    ``nonzero``), from a list, tuple or 1-d array."""
    ok = (isinstance(value, (list, tuple, np.ndarray)) and np.ndim(value) == 1
          and len(value) == n and all(is_number(c) and _in_range(c, lo, hi, False, False)
                                      for c in value))
    ok = ok and not (nonzero and all(c == 0 for c in value))
    if not ok:
        rng = interval(lo, hi)
        what = " ".join(w for w in (f"{n} finite numbers", rng and f"each {rng}", unit) if w)
        _fail(key, value, what + (", not all zero" if nonzero else ""))
    return tuple(float(c) for c in value)


def reject_unknown(keys: Iterable[str], accepted: Iterable[str], source: str, *,
                   prefix: str = "", noun: str = "key") -> None:
    """:class:`LfsimError` listing the ``keys`` not in ``accepted`` and what is accepted
    (``prefix`` is the dotted path of the table, e.g. ``"screen."``)."""
    accepted = sorted(accepted)
    unknown = sorted(k for k in keys if k not in accepted)
    if unknown:
        nouns = noun if len(unknown) == 1 else (noun[:-1] + "ies" if noun.endswith("y")
                                                else noun + "s")
        raise LfsimError(f"{source}: unknown {nouns} {', '.join(prefix + k for k in unknown)}; "
                         f"accepted: {', '.join(prefix + k for k in accepted) or 'none'}")


class DeprecatedKey(DeprecationWarning):
    """An input file spells a key by its old name (still read, see :func:`renamed_key`); the CLI
    prints it as one ``lfsim: warning:`` line after the run."""


def renamed_key(table: Mapping[str, Any], old: str, new: str, source: str,
                meaning: str) -> str | None:
    """The key of ``table`` that holds the value renamed from ``old`` to ``new``: ``new``, or
    ``old`` (still read, with a one-line :class:`DeprecatedKey` warning that it is ``meaning``),
    or None when neither is there. Both at once is an :class:`LfsimError` (which one would win is
    a guess). ``source`` names the table, e.g. ``seq.toml: [camera]``."""
    if old in table and new in table:
        raise LfsimError(f"{source}: gives both {old} and {new} (the same value, {meaning}); "
                         f"keep one: {new} ({old} is deprecated)")
    if old not in table:
        return new if new in table else None
    warnings.warn(f"{source} {old} is {meaning}; write {new} ({old} is deprecated)",
                  DeprecatedKey, stacklevel=2)
    return old


# =============================================================================================
# Tables
# =============================================================================================
class Params:
    """A dict read through typed getters; :meth:`report_unused` rejects the keys no getter read.

    ``source`` names the file or object in messages, ``path`` is this table's dotted path inside
    it (``""`` at the top level). Getters take the key's ``default`` when it is absent
    (:data:`REQUIRED`: absence is an error) and return it unchecked (defaults are the code's own).
    """

    def __init__(self, table: Mapping[str, Any], source: str, path: str = "") -> None:
        if not isinstance(table, Mapping):
            where = f"{source}: {path.rstrip('.')}" if path else source
            raise LfsimError(f"{where} must be a table, got {type(table).__name__}")
        self.values, self.source, self.path = table, source, path
        self.used: set[str] = set()

    def key(self, key: str) -> str:
        """``source: dotted.path.key`` for messages."""
        return f"{self.source}: {self.path}{key}"

    def __contains__(self, key: str) -> bool:
        return key in self.values

    def raw(self, key: str, default: Any = REQUIRED) -> Any:
        """The value as given, marked used (no type check)."""
        self.used.add(key)
        if key in self.values:
            return self.values[key]
        if default is REQUIRED:
            raise LfsimError(f"{self.key(key)} is missing")
        return default

    def _get(self, key: str, default: Any, check, *args, **kw) -> Any:
        if key not in self.values and default is not REQUIRED:
            self.used.add(key)
            return default
        return check(self.raw(key), self.key(key), *args, **kw)

    def number(self, key: str, default: Any = REQUIRED, **kw) -> float | int:
        """See :func:`number` (``lo``, ``hi``, ``lo_open``, ``hi_open``, ``integer``, ``unit``)."""
        return self._get(key, default, number, **kw)

    def boolean(self, key: str, default: Any = REQUIRED) -> bool:
        return self._get(key, default, boolean)

    def choice(self, key: str, options: Iterable[str], default: Any = REQUIRED) -> str:
        return self._get(key, default, choice, options)

    def string(self, key: str, default: Any = REQUIRED) -> str:
        return self._get(key, default, string)

    def vector(self, key: str, n: int, default: Any = REQUIRED, **kw) -> tuple[float, ...]:
        """See :func:`vector` (``lo``, ``hi``, ``nonzero``, ``unit``)."""
        return self._get(key, default, vector, n, **kw)

    def table(self, key: str, default: Any = REQUIRED) -> Params:
        """A sub-table as :class:`Params` with the dotted path extended (``{}`` when absent and
        ``default`` is given); call its :meth:`report_unused` too."""
        value = self.raw(key, default)
        return Params(value, self.source, f"{self.path}{key}.")

    def report_unused(self, *, also: Sequence[str] = (), noun: str = "key") -> None:
        """:class:`LfsimError` if the table holds keys no getter read (nor listed in ``also``:
        keys accepted but read elsewhere)."""
        reject_unknown(self.values.keys(), self.used | set(also), self.source, prefix=self.path,
                       noun=noun)


def take(table: Mapping[str, Any], source: str) -> Params:
    """Start reading ``table`` (from ``source``, named in messages) through :class:`Params`."""
    return Params(table, source)
