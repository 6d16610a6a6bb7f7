"""Command-line overrides of configuration keys: ``-D display.projectors.count=48``.

Mitsuba's ``-D key=value`` applied to lfsim's TOML files. An override is a dotted key path into the
nested table the TOML file reads as (``projectors.count`` is ``[projectors] count``) and a value
written as a TOML literal (``48``, ``1.5``, ``true``, ``"arc"``, ``[96, 72]``); a bare word that is
not a TOML literal is taken as a string, so ``layout=arc`` works without quotes. Overrides are
applied to the table before the stage builds from it, so an unknown key or a bad value is rejected
by the stage's own validation (``Display.from_dict``, ``TransferFunction.from_dict``), with the
message it gives for the same mistake in a file.
"""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Mapping
from typing import Any

from .errors import LfsimError


def parse_assignment(text: str) -> tuple[str, Any]:
    """``'a.b=48'`` -> ``('a.b', 48)``; the value is a TOML literal (a bare word is a string)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key or any(not part for part in key.split(".")):
        raise LfsimError(f"-D {text!r}: expected KEY=VALUE with a dotted key, e.g. "
                         "display.projectors.count=48")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        if not raw.strip() or any(c in raw for c in "[]{}\"'=,"):
            raise LfsimError(f"-D {text!r}: {raw.strip()!r} is not a TOML value (numbers, true/"
                             "false, \"strings\", [arrays])") from None
        value = raw.strip()                           # a bare word: layout=arc
    return key, value


def apply_overrides(table: Mapping[str, Any], overrides: Mapping[str, Any] | None,
                    source: str) -> dict[str, Any]:
    """A deep copy of ``table`` with each dotted key of ``overrides`` set (missing tables are
    created; a key below a value that is not a table is an error naming ``source``)."""
    out = copy.deepcopy(dict(table))
    for key, value in (overrides or {}).items():
        *parents, leaf = key.split(".")
        node = out
        for i, part in enumerate(parents):
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise LfsimError(f"{source}: cannot set {key}: {'.'.join(parents[:i + 1])} is a "
                                 "value, not a table")
        node[leaf] = value
    return out


def split_overrides(assignments: list[str], targets: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``['display.a.b=1', 'tf.name="x"']`` -> ``{'display': {'a.b': 1}, 'tf': {'name': 'x'}}``;
    the first part of every key must be one of ``targets``."""
    out: dict[str, dict[str, Any]] = {t: {} for t in targets}
    for text in assignments:
        key, value = parse_assignment(text)
        target, _, rest = key.partition(".")
        if target not in out or not rest:
            raise LfsimError(f"-D {text!r}: the key must start with "
                             f"{' or '.join(t + '.' for t in targets)} (e.g. "
                             f"{targets[0]}.KEY=VALUE)")
        out[target][rest] = value
    return out
