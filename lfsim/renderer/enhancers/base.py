"""The enhancer interface (SPEC §3 "Enhancers"): a plain value with three hooks, the record it
rewrites and the chain the ray caster runs.

An enhancer is a frozen dataclass whose fields are the tool's parameters (its *constant state*,
shared by all rays). The ray caster's :class:`EnhancerChain` calls, per frame, inside the one fused
kernel:

``ray_start(m, ray) -> state``             per-ray variable state (a PyTree; ``()`` for none)
``sample(record, state, active) -> (record, state)``   each segment, before shading/compositing
``ray_end(rgba, state) -> rgba``           the finished pixel

A tool writes the three *bound* forms instead, :meth:`Enhancer.start`, :meth:`~Enhancer.step` and
:meth:`~Enhancer.end`, which receive ``k``: the parameters as opaque Dr.Jit values
(:meth:`Enhancer.bind`: a float becomes an opaque ``Float``, a 3-tuple an ``Array3f``, a tuple of
floats a tuple of ``Float``; bools and strings stay Python values and select the kernel). The ray
caster binds them *outside* its frozen recording (:meth:`EnhancerChain.bind`), so a new pose or
threshold is array input of the replay: nothing is traced or compiled; a different chain
(:meth:`Enhancer.structure`: types, order, structural parameters, lengths of tuples) records a
new kernel.

The :class:`SampleRecord` an enhancer sees and may rewrite: ``position``
(world m), ``direction`` (unit, world; followed by refracted rays), ``t`` (m), ``scalar``,
``gradient`` (∇s per metre, world), ``c_alpha`` (premultiplied colour), ``alpha``, ``importance``,
``refraction``, ``material`` and, when the class sets ``needs_level_gradients``, ``fine_gradient``
and ``coarse_gradient`` (the leaf's and its parent's level, unblended).
The view direction of SPEC §4 is ``v = record.direction`` (from the eye into the scene).

Conventions: premultiplied colour — scaling opacity by ``f`` scales ``c_alpha`` by ``f`` too;
scaling intensity by ``g`` scales ``c_alpha`` alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass
from types import SimpleNamespace
from typing import Any, ClassVar

import drjit as dr

from ..._params import is_number
from ...errors import LfsimError
from ..kernel.shading import Material


class Enhancer:
    """Base of all enhancers (subclasses are ``@dataclass(frozen=True)``).

    Class attributes: ``needs_gradient`` (the kernel must sample ∇s even when unshaded),
    ``needs_level_gradients`` (fill ``record.fine_gradient`` and ``record.coarse_gradient``).
    """

    needs_gradient: ClassVar[bool] = False
    needs_level_gradients: ClassVar[bool] = False

    # -- the seam the ray caster calls -------------------------------------------------------
    def ray_start(self, m, ray, params: dict | None = None):
        """``params``: this enhancer's :meth:`bind` as a dict, made outside a frozen recording
        (then a new pose or threshold is array input of the replay); bound here when None."""
        k = self.bind(m) if params is None else SimpleNamespace(**params)
        object.__setattr__(self, "_k", k)          # the frame's opaque parameters (not a field)
        return self.start(k, m, ray)

    def structure(self) -> tuple:
        """What of this enhancer shapes the kernel (its type, bool / string / None fields, the
        lengths of tuple fields): two enhancers of equal structure share a recording, whatever
        their numbers. A tool whose Python code branches on a number adds that test here."""
        names = [f.name for f in fields(self)] if is_dataclass(self) else []
        return (type(self).__qualname__,
                tuple((name, _shape(getattr(self, name))) for name in names))

    def sample(self, record, state, active):
        return self.step(self._k, record, state, active)

    def ray_end(self, rgba, state):
        return self.end(self._k, rgba, state)

    def max_importance(self, bound):
        """Bound on importance after this enhancer, given the bound before it."""
        return bound

    # -- what a tool overrides -----------------------------------------------------------------
    def bind(self, m) -> SimpleNamespace:
        """The fields as opaque Dr.Jit values (see the module docstring)."""
        names = [f.name for f in fields(self)] if is_dataclass(self) else []
        return SimpleNamespace(**{name: _opaque(m, getattr(self, name)) for name in names})

    def start(self, k, m, ray):
        return ()

    def step(self, k, record, state, active):
        return record, state

    def end(self, k, rgba, state):
        return rgba


# =============================================================================================
# The seam the ray caster calls: one record per segment, and the chain
# =============================================================================================
@dataclass
class SampleRecord:
    """One segment as enhancers see it, between sampling and shading.

    position : Array3f world metres (segment end). direction : Array3f world unit ray direction.
    t : Float metres along the ray. scalar : Float source units; gradient : Array3f ∇s per metre
    (world axes; zero in unshaded kernels). c_alpha, alpha, importance, refraction : the
    pre-integrated segment (Eq. 2). material : :class:`~lfsim.renderer.kernel.shading.Material`.
    fine_gradient, coarse_gradient : Array3f ∇s per metre at the leaf's level and at its parent's
    (the leaf's where it has no parent), unblended (``gradient`` is their blend by the level of
    detail); only when an enhancer of the chain sets ``needs_level_gradients``, else None.
    """

    position: Any
    direction: Any
    t: Any
    scalar: Any
    gradient: Any
    c_alpha: Any
    alpha: Any
    importance: Any
    refraction: Any
    material: Material
    fine_gradient: Any = None
    coarse_gradient: Any = None


class EnhancerChain:
    """Enhancers applied in order. Each provides ``ray_start(m, ray) -> state`` (a PyTree),
    ``sample(record, state, active) -> (record, state)`` and ``ray_end(rgba, state) -> rgba``.

    Parameters must enter the kernel as opaque values (``dr.opaque``), made in ``ray_start``: a
    literal recompiles per value, and a literal 0 can fold loop state into a constant, which
    ``dr.while_loop`` rejects.
    """

    def __init__(self, enhancers=()):
        self.enhancers = tuple(enhancers)

    def __repr__(self) -> str:
        return f"EnhancerChain({', '.join(repr(e) for e in self.enhancers)})"

    def needs(self, what: str) -> bool:
        """Whether an enhancer sets ``needs_gradient`` / ``needs_level_gradients`` (``what``)."""
        return any(getattr(e, f"needs_{what}", False) for e in self.enhancers)

    def max_importance(self, bound):
        """Bound on the importance after the chain (MImDA's termination test), given the TF's:
        an enhancer that rewrites importance provides ``max_importance(bound)``."""
        for e in self.enhancers:
            bound = e.max_importance(bound) if hasattr(e, "max_importance") else bound
        return bound

    def bind(self, m) -> tuple:
        """Every enhancer's opaque parameters, one dict each (a PyTree: a frozen frame takes
        them as input arrays)."""
        return tuple(vars(e.bind(m)) if isinstance(e, Enhancer) else None
                     for e in self.enhancers)

    def structure(self) -> tuple:
        """The chain's :meth:`Enhancer.structure`, in order. A duck-typed enhancer (not an
        :class:`Enhancer`) binds its own parameters inside the recording, so it is keyed on its
        identity and every plain attribute: any change records anew."""
        return tuple(e.structure() if isinstance(e, Enhancer) else plain_state(e)
                     for e in self.enhancers)

    def ray_start(self, m, ray, params: tuple | None = None) -> tuple:
        """``ray``: the walker's :class:`~lfsim.renderer.kernel.traversal.VoxelRay`;
        ``params``: :meth:`bind`'s output, or None to bind here."""
        params = params if params is not None else (None,) * len(self.enhancers)
        return tuple(e.ray_start(m, ray) if p is None else e.ray_start(m, ray, p)
                     for e, p in zip(self.enhancers, params))

    def sample(self, record: SampleRecord, states: tuple, active):
        out = []
        for e, s in zip(self.enhancers, states):
            record, s = e.sample(record, s, active)
            out.append(s)
        return record, tuple(out)

    def ray_end(self, rgba, states: tuple):
        for e, s in zip(self.enhancers, states):
            rgba = e.ray_end(rgba, s)
        return rgba


# =============================================================================================
# Helpers for tools: kernel math and parameter checks
# =============================================================================================
def smoothstep(x, a, b):
    """Cubic step from 0 at ``a`` to 1 at ``b`` (``a < b``; Dr.Jit or Python numbers)."""
    t = dr.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def trapezoid(s, band):
    """Membership in the band ``(s0, s1, s2, s3)``: 0 ≤ s0, ramps to 1 at s1, 1 to s2, 0 at s3.
    A vertical edge (``s0 == s1``) is a step."""
    s0, s1, s2, s3 = band
    up = dr.clip((s - s0) / dr.maximum(s1 - s0, 1e-30), 0.0, 1.0)
    down = dr.clip((s3 - s) / dr.maximum(s3 - s2, 1e-30), 0.0, 1.0)
    return dr.select((s >= s0) & (s <= s3), dr.minimum(up, down), 0.0)


def scale_opacity(record, factor):
    """Multiply a segment's opacity (and so its premultiplied colour) by ``factor``."""
    record.alpha = record.alpha * factor
    record.c_alpha = record.c_alpha * factor
    return record


def check(ok: bool, tool: str, key: str, value: Any, what: str) -> None:
    """A compound check (several fields at once), worded like :mod:`lfsim._params`'s."""
    if not ok:
        raise LfsimError(f"{tool}: {key}={value!r} must be {what}")


finite = is_number   # a finite number, not a bool


def vector3(tool: str, key: str, v, *, unit: bool = False) -> tuple[float, float, float]:
    """A validated 3-tuple of floats (normalised when ``unit``)."""
    ok = isinstance(v, (tuple, list)) and len(v) == 3 and all(finite(c) for c in v)
    check(ok, tool, key, v, "three finite numbers (x, y, z)")
    v = tuple(float(c) for c in v)
    if unit:
        n = math.sqrt(sum(c * c for c in v))
        check(n > 0, tool, key, v, "a non-zero direction")
        v = tuple(c / n for c in v)
    return v


def band4(tool: str, key: str, v) -> tuple[float, float, float, float]:
    """A validated trapezoid ``(s0 ≤ s1 ≤ s2 ≤ s3)`` with ``s0 < s3``."""
    ok = (isinstance(v, (tuple, list)) and len(v) == 4 and all(finite(c) for c in v)
          and all(a <= b for a, b in zip(v, v[1:])) and v[0] < v[3])
    check(ok, tool, key, v, "four ordered numbers s0 <= s1 <= s2 <= s3 with s0 < s3 (source units)")
    return tuple(float(c) for c in v)


def plain_state(obj) -> tuple:
    """An object's type, identity and public plain-value attributes (what a recording of an
    object that binds its numbers itself depends on)."""
    items = [(k, v) for k, v in sorted(vars(obj).items()) if not k.startswith("_")
             and isinstance(v, (bool, int, float, str, tuple, type(None)))]
    return (type(obj).__qualname__, id(obj), tuple(items))


def _shape(v):
    """A field's structural part: bools, strings and None as they are, a number as ``float``,
    a tuple by the shapes of its items."""
    if isinstance(v, (bool, str)) or v is None:
        return v
    if isinstance(v, (tuple, list)):
        return tuple(_shape(c) for c in v)
    return type(v).__name__


def _opaque(m, v):
    if isinstance(v, bool) or isinstance(v, str) or v is None:
        return v
    if isinstance(v, (int, float)):
        return dr.opaque(m.Float, float(v))
    if isinstance(v, tuple) and len(v) == 3 and all(isinstance(c, (int, float)) for c in v):
        return m.Array3f(*(dr.opaque(m.Float, float(c)) for c in v))
    if isinstance(v, tuple):
        return tuple(_opaque(m, c) for c in v)
    return v
