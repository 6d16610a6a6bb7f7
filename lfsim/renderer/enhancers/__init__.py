"""Composable view-dependent enhancers (SPEC §3 "Enhancers", §4): the package's public names.

Every enhancer is a frozen dataclass of its parameters (:mod:`.base`), registered by name in one
line at the bottom of its file into :mod:`._registry` (the layer below the plugins: no plugin
imports this package). A chain is a sequence of them, passed to the ray caster
(``RayCaster(..., enhancers=chain)``, ``VolumeRenderer(..., enhancers=chain)``); it is traced into
the one fused kernel, each enhancer receiving the previous one's record
(:class:`~.base.EnhancerChain`, :class:`~.base.SampleRecord`).

Configuration is data: ``from_config({"type": "clip_plane", "normal": [0, 0, 1]})``; a list gives a
chain (:func:`chain_from_config`), a TOML file ``[[enhancer]]`` tables (:func:`chain_from_toml`).
Unknown types and unknown keys are errors that list what is accepted.

Adding an enhancer: one file in this package with a ``@dataclass(frozen=True)`` subclass of
:class:`~.base.Enhancer`, its ``step`` (and ``start`` / ``end`` if it keeps per-ray state), and
``register("name", Class)`` (from :mod:`._registry`) at the bottom; import it below.
"""

from __future__ import annotations

from ._registry import chain_from_config, chain_from_toml, from_config, register, registered
from .band_picker import BandPicker
from .base import Enhancer, EnhancerChain, SampleRecord
from .clip_plane import ClipPlane
from .layers import ViewLayer
from .multilevel_shading import MultilevelShading
from .pass_through import PassThrough
from .probe import Probe

__all__ = ["BandPicker", "ClipPlane", "Enhancer", "EnhancerChain", "MultilevelShading",
           "PassThrough", "Probe", "SampleRecord", "ViewLayer", "chain_from_config",
           "chain_from_toml", "from_config", "register", "registered"]
