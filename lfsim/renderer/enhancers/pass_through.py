"""The enhancer that does nothing: a chain of them renders exactly what no chain does (tested)."""

from __future__ import annotations

from dataclasses import dataclass

from ._registry import register
from .base import Enhancer


@dataclass(frozen=True)
class PassThrough(Enhancer):
    """Does nothing: a chain of them renders exactly what no chain does."""


register("pass_through", PassThrough)
