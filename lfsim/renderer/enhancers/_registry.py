"""The enhancer registry and configuration as data: the layer below the plugins.

Each plugin file ends with ``register("name", Class)`` (Mitsuba's habit: a plugin registers into a
lower layer, here this module, never back into its package). :func:`from_config` builds one
enhancer from a dict with a ``type`` key, :func:`chain_from_config` a chain from a list of them,
:func:`chain_from_toml` from ``[[enhancer]]`` tables; unknown types and keys are errors that list
what is accepted.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields
from pathlib import Path

from ..._params import reject_unknown
from ...errors import LfsimError
from .base import Enhancer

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
    reject_unknown(config, [f.name for f in fields(cls)] + ["type"], f"enhancer {name!r}")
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
    reject_unknown(data, ["enhancer"], f"{path} (write [[enhancer]] tables)")
    return chain_from_config(data.get("enhancer", []))


def _tuples(v):
    return tuple(_tuples(x) for x in v) if isinstance(v, (list, tuple)) else v
