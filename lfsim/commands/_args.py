"""Argument types and checks shared by the subcommands (one definition of ``WxH``, ``X,Y,Z``,
``--tf``, ``--display`` and "an output path that can be written"), so every subcommand reads and
rejects them the same way."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..errors import LfsimError


def size(text: str) -> tuple[int, int]:
    """``'WxH'`` -> ``(W, H)`` pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT") from None
    return w, h


def triple(kind):
    """A type for ``X,Y,Z`` (also ``XxYxZ``): three values of ``kind``."""
    def parse(text: str):
        parts = text.replace("x", ",").split(",")
        try:
            values = tuple(kind(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not three comma-separated numbers") from None
        if len(values) != 3:
            raise argparse.ArgumentTypeError(f"{text!r} must have three values")
        return values
    parse.coordinates = True          # marks a coordinate list (see lfsim.cli's argv rewrite)
    return parse


def check_output(flag: str, path, suffixes: tuple[str, ...]) -> None:
    """Fail before any work when ``path`` has the wrong type or its folder does not exist."""
    if path is None:
        return
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise LfsimError(f"{flag} {path}: the file must end in {' or '.join(suffixes)} "
                         f"(got {path.suffix or 'no suffix'!r})")
    if not path.resolve().parent.is_dir():
        raise LfsimError(f"{flag} {path}: folder {path.parent} does not exist; create it first")
