"""The metric registry of studies and the built-in metrics (``psnr``, ``ssim``, ``flip``,
``breakdown``); the plug-in interface is described in :mod:`lfsim.study` (c).

A metric is registered by name with the names of the dataset variables it fills and their shape
(``per``): ``"eye"`` ``(n_observers, n_eyes)``, ``"observer"`` ``(n_observers,)`` or
``"config"`` (one float). The worker calls every metric of the study once per configuration with
a :class:`MetricContext`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..errors import LfsimError

PER = ("eye", "observer", "config")


@dataclass(frozen=True)
class Metric:
    """A registered metric: ``fn(context) -> {output: value}``."""

    name: str
    fn: Callable[["MetricContext"], dict]
    outputs: tuple[str, ...]
    per: str = "eye"


@dataclass
class MetricContext:
    """What a metric sees of one configuration (arrays numpy, lengths metres).

    predicted, ideal : ``(n_observers, n_eyes, H, W, 3)`` perceived (flat-normalised,
    :func:`lfsim.observer.quality.perceived_views`) and ideal views (through the pupil when the
    eyes have one). eyes, cameras : per observer, its :class:`~lfsim.observer.eye.Eye` s and their
    centre pinholes. frame : the :class:`~lfsim.display_model.LightFieldFrame` (its
    ``images``, ``(N, H, W, 4)``, are read back from the device only by a metric that asks,
    :attr:`images`). scratch : shared by the metrics of one task (e.g. a breakdown computed once).
    """

    spec: Any
    config: dict
    display: Any
    placement: Any
    tf: Any
    store: Any
    renderer: Any
    frame: Any
    diffuser: Any
    observers: Any
    eyes: list
    cameras: list
    predicted: np.ndarray
    ideal: np.ndarray
    scratch: dict = field(default_factory=dict)

    @property
    def images(self) -> np.ndarray:
        """The projector images ``(N, H, W, 4)`` (read back on first use)."""
        return self.frame.images

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_observers, n_eyes)``."""
        return self.predicted.shape[:2]


_REGISTRY: dict[str, Metric] = {}


def register_metric(name: str, fn: Callable, *, outputs=None, per: str = "eye") -> Metric:
    """Add ``fn`` under ``name``; ``outputs`` (default ``(name,)``) are the variables it returns.

    Re-registering a name replaces it (a module imported twice registers twice). An output
    already filled by another metric is an error: two metrics may not write one variable.
    """
    outputs = (name,) if outputs is None else tuple(outputs)
    if per not in PER:
        raise LfsimError(f"metric {name!r}: per must be one of {', '.join(PER)} (got {per!r})")
    if not outputs or not all(isinstance(o, str) and o.isidentifier() for o in outputs):
        raise LfsimError(f"metric {name!r}: outputs must be identifiers (got {outputs!r})")
    for other in _REGISTRY.values():
        clash = set(other.outputs) & set(outputs)
        if other.name != name and clash:
            raise LfsimError(f"metric {name!r}: output {sorted(clash)[0]!r} is already filled "
                             f"by metric {other.name!r}; rename it")
    metric = Metric(name, fn, outputs, per)
    _REGISTRY[name] = metric
    return metric


def get_metric(name: str) -> Metric:
    if name not in _REGISTRY:
        raise LfsimError(f"unknown metric {name!r}; registered: {', '.join(metric_names())}")
    return _REGISTRY[name]


def metric_names() -> list[str]:
    """The registered metric names, sorted: the built-ins and every plug-in imported so far
    (what a study's ``metrics`` may list)."""
    return sorted(_REGISTRY)


def evaluate(metrics, context: MetricContext) -> dict[str, np.ndarray]:
    """Run ``metrics`` (names) on ``context``: output name -> float64 array of the metric's shape
    (``()`` for ``per="config"``). A missing output or a wrong shape is an error naming it."""
    n_obs, n_eye = context.shape
    shapes = {"eye": (n_obs, n_eye), "observer": (n_obs,), "config": ()}
    out = {}
    for name in metrics:
        m = get_metric(name)
        got = m.fn(context)
        for o in m.outputs:
            if o not in got:
                raise LfsimError(f"metric {name!r} returned no {o!r} (it declares {m.outputs})")
            a = np.asarray(got[o], np.float64)
            if a.shape != shapes[m.per]:
                raise LfsimError(f"metric {name!r}: {o!r} has shape {a.shape}, expected "
                                 f"{shapes[m.per]} (per={m.per!r})")
            out[o] = a
    return out


# -- built-in metrics --------------------------------------------------------------------------
def _eye_metrics(context: MetricContext) -> dict:
    """:func:`lfsim.observer.quality.eye_metrics` of every eye, computed once per task
    (FLIP only when a FLIP output is asked for)."""
    key = "eye_metrics"
    if key not in context.scratch:
        from ..observer.quality import eye_metrics

        want_flip = "flip" in context.spec.metrics
        n_obs, n_eye = context.shape
        table = {k: np.full((n_obs, n_eye), np.nan) for k in ("psnr", "ssim", "flip", "flip_ppd")}
        for i in range(n_obs):
            for j in range(n_eye):
                ideal = context.ideal[i, j]
                if not ideal.max() > 0:             # volume not in view: no metric
                    continue
                m = eye_metrics(context.predicted[i, j], ideal, context.cameras[i][j],
                                context.display.screen_size, with_flip=want_flip)
                for k in table:
                    if k in m:
                        table[k][i, j] = m[k]
        context.scratch[key] = table
    return context.scratch[key]


def _breakdown(context: MetricContext) -> dict:
    """:func:`lfsim.observer.breakdown.error_breakdown` of every eye (pinholes: the breakdown's
    chain is defined for a pinhole eye, so a pupil's eye is split at its centre pinhole)."""
    from ..observer.breakdown import PARTS, error_breakdown

    n_obs, n_eye = context.shape
    cams = [c for row in context.cameras for c in row]
    pinhole = all(e.pupil_diameter == 0 for row in context.eyes for e in row)
    predicted = context.predicted.reshape((-1,) + context.predicted.shape[2:]) if pinhole else None
    parts = error_breakdown(context.renderer.renderer, context.display, context.images, cams,
                            predicted=predicted, diffuser=context.diffuser)
    out = {"mse": np.array([b.total_mse for b in parts]).reshape(n_obs, n_eye)}
    for p in PARTS:
        out[f"share_{p}"] = np.array([b.share[p] for b in parts]).reshape(n_obs, n_eye)
    return out


register_metric("psnr", lambda c: {"psnr": _eye_metrics(c)["psnr"]})
register_metric("ssim", lambda c: {"ssim": _eye_metrics(c)["ssim"]})
register_metric("flip", lambda c: {k: _eye_metrics(c)[k] for k in ("flip", "flip_ppd")},
                outputs=("flip", "flip_ppd"))
register_metric("breakdown", _breakdown,
                outputs=("mse", "share_geometric", "share_spatial", "share_angular",
                         "share_coverage"))
