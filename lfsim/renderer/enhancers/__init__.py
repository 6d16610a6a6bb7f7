"""Composable view-dependent enhancers (SPEC §3 "Enhancers", §4): registry and configuration.

Every enhancer is a frozen dataclass of its parameters (:mod:`.base`), registered by name in one
line at the bottom of its file. A chain is a sequence of them, passed to the ray caster
(``RayCaster(..., enhancers=chain)``, ``VolumeRenderer(..., enhancers=chain)``); it is traced into
the one fused kernel, each enhancer receiving the previous one's record.

Configuration is data: ``from_config({"type": "clip_plane", "normal": [0, 0, 1]})``; a list gives a
chain (:func:`chain_from_config`), a TOML file ``[[enhancer]]`` tables (:func:`chain_from_toml`).
Unknown types and unknown keys are errors that list what is accepted.

Adding an enhancer: one file in this package with a ``@dataclass(frozen=True)`` subclass of
:class:`~.base.Enhancer`, its ``step`` (and ``start`` / ``end`` if it keeps per-ray state), and
``register("name", Class)`` at the bottom; import it below.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields
from pathlib import Path

from ...errors import LfsimError
from .base import Enhancer, PassThrough

_REGISTRY: dict[str, type] = {}


def register(name: str, cls: type) -> type:
    """Register an enhancer class under ``name`` (the ``type`` of its configuration)."""
    if not (isinstance(cls, type) and issubclass(cls, Enhancer)):
        raise TypeError(f"{cls!r} is not an Enhancer subclass")
    if name in _REGISTRY and _REGISTRY[name] is not cls:
        raise ValueError(f"enhancer name {name!r} is already registered to {_REGISTRY[name]!r}")
    _REGISTRY[name] = cls
    return cls


def registered() -> tuple[str, ...]:
    """Names of the registered enhancers."""
    return tuple(sorted(_REGISTRY))


def from_config(config: dict) -> Enhancer:
    """One enhancer from a dict with a ``type`` key (lists become tuples)."""
    if isinstance(config, Enhancer):
        return config
    if not isinstance(config, dict) or "type" not in config:
        raise LfsimError(f"an enhancer configuration must be a table with a 'type' key "
                         f"(one of {', '.join(registered())}), got {config!r}")
    name = config["type"]
    if name not in _REGISTRY:
        raise LfsimError(f"unknown enhancer type {name!r}; known: {', '.join(registered())}")
    cls = _REGISTRY[name]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(config) - known - {"type"})
    if unknown:
        raise LfsimError(f"unknown key(s) {', '.join(unknown)} for enhancer {name!r}; "
                         f"known: {', '.join(sorted(known)) or 'none'}")
    return cls(**{k: _tuples(v) for k, v in config.items() if k != "type"})


def chain_from_config(configs) -> tuple[Enhancer, ...]:
    """A chain from a list of configurations (or one)."""
    if isinstance(configs, (dict, Enhancer)):
        configs = [configs]
    return tuple(from_config(c) for c in configs)


def chain_from_toml(path: str | Path) -> tuple[Enhancer, ...]:
    """A chain from a TOML file of ``[[enhancer]]`` tables, in order."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise LfsimError(f"cannot read enhancer chain {path}: {e}") from None
    unknown = sorted(set(data) - {"enhancer"})
    if unknown:
        raise LfsimError(f"{path}: unknown top-level key(s) {', '.join(unknown)}; "
                         f"write [[enhancer]] tables")
    return chain_from_config(data.get("enhancer", []))


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, (list, tuple)) else v


register("pass_through", PassThrough)

from .band_picker import BandPicker  # noqa: E402  (each registers itself)
from .clip_plane import ClipPlane  # noqa: E402
from .layers import ViewLayer  # noqa: E402
from .multilevel_shading import MultilevelShading  # noqa: E402
from .probe import Probe  # noqa: E402

__all__ = ["BandPicker", "ClipPlane", "Enhancer", "MultilevelShading", "PassThrough", "Probe",
           "ViewLayer", "chain_from_config", "chain_from_toml", "from_config", "register",
           "registered"]
