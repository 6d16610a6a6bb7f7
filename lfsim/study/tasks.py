"""One study task: one display configuration, rendered once, every observer predicted from it.

The task, as a list of stages (runs in a Dask worker process)::

    configuration k ──► display, placement, transfer function, diffuser (spec.py)
        ──► the worker's light-field renderer of this volume, re-targeted (set_display, ...)
        ──► converge: the projector images (N, H, W, 4)
        ──► every eye: perceived view (analytic predictor, flat-normalised) and ideal view,
            through the pupil when the eyes have one (observer.eye.eye_views), each one batch
        ──► the study's metrics (metrics.py) ──► a TaskResult (a few numbers per eye)

Working-set reuse: a worker keeps one :class:`LightFieldRenderer` per (store, working-set
settings) in :data:`_RENDERERS`; a later task of the same volume re-targets it (display, placement,
transfer function) and its ``converge`` starts from the cut the earlier task left, so a change of
``h`` or of the observers does not reload the volume from the root of the octree.
"""

from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass

import numpy as np

#: per worker process: (store, render settings, voxels_per_pixel) -> LightFieldRenderer
_RENDERERS: dict = {}
_PREPARED: str | None = None          # the backend this process was set up for


@dataclass
class TaskResult:
    """What a task sends back: its flat index, every metric output (output -> array of its
    ``per`` shape) and its cost (frames to converge, seconds)."""

    index: int
    values: dict
    frames: int
    render_seconds: float
    task_seconds: float
    #: seconds per stage: retarget (renderer set to the configuration), converge, predicted
    #: (the eyes' perceived views), ideal, metrics
    phases: dict | None = None


def run_task(spec, index: int, backend_name: str) -> TaskResult:
    """Run configuration ``index`` of ``spec`` (a :class:`~.spec.StudySpec` whose ``store`` is
    built) on ``backend_name``; see the module docstring."""
    t0 = time.perf_counter()
    _prepare(spec, backend_name)
    from ..observer.eye import eye_views
    from ..observer.ideal import ideal_views
    from ..observer.quality import perceived_views
    from .metrics import MetricContext, evaluate

    config = spec.configurations()[index]
    display = spec.display_for(config)
    tf = spec.tf_for(config)
    lf = _renderer(spec, config, display, tf)
    t1 = time.perf_counter()
    frame = lf.converge(max_frames=spec.render.max_frames, timeout=spec.render.timeout)
    t2 = time.perf_counter()
    render_seconds = t2 - t1
    images = frame.projector_images(display)          # stays on the device
    diffuser = spec.diffuser_for(config, display)
    screen = display.screen_size
    eyes = spec.observers.eyes(screen)
    flat = [e for row in eyes for e in row]
    n_obs, n_eye = len(eyes), len(eyes[0])
    predicted = eye_views(flat, lambda cams: perceived_views(display, images, cams,
                                                             diffuser=diffuser), screen)
    t3 = time.perf_counter()
    ideal = eye_views(flat, lambda cams: ideal_views(lf.renderer, cams, screen), screen)
    t4 = time.perf_counter()
    shape = (n_obs, n_eye) + predicted.shape[1:]
    ctx = MetricContext(spec=spec, config=config, display=display, placement=lf.placement, tf=tf,
                        store=lf.store, renderer=lf, frame=frame, diffuser=diffuser,
                        observers=spec.observers, eyes=eyes,
                        cameras=[[e.camera for e in row] for row in eyes],
                        predicted=predicted.reshape(shape), ideal=ideal.reshape(shape))
    values = evaluate(spec.metrics, ctx)
    t5 = time.perf_counter()
    phases = {"retarget": t1 - t0, "converge": t2 - t1, "predicted": t3 - t2, "ideal": t4 - t3,
              "metrics": t5 - t4}
    return TaskResult(index, values, len(frame.frames), render_seconds, t5 - t0, phases)


def _prepare(spec, backend_name: str) -> None:
    """The parent's backend in this process (the workers start without the CLI's --backend) and
    the study's plug-in modules imported (they register their metrics on import)."""
    from .. import backend

    global _PREPARED
    if _PREPARED != backend_name:
        backend.select(backend_name)
        _PREPARED = backend_name
        threads = os.environ.get("LFSIM_STUDY_THREADS")   # set by the runner's LocalCluster
        if threads and backend_name == "llvm":
            import drjit as dr
            dr.set_thread_count(int(threads))
    for mod in spec.plugins:
        importlib.import_module(mod)


def _renderer(spec, config: dict, display, tf):
    """This worker's renderer of the study's volume, re-targeted to ``config``."""
    from ..display_model.lightfield import LightFieldRenderer
    from ..renderer.kernel.raycaster import RenderSettings
    from ..renderer.octree.working_set import WorkingSetSettings
    from ..store.reader import BrickStore

    r = spec.render
    vpp = float(config.get("render.voxels_per_pixel", r.voxels_per_pixel))
    key = (str(spec.store), r, vpp)
    lf = _RENDERERS.get(key)
    if lf is None:
        store = BrickStore(spec.store)
        shape, spacing = tuple(store.layout.shape), tuple(store.manifest["source"]["spacing_xyz"])
        scene = getattr(spec, "scene", None)             # the study's scene file, if any
        settings = RenderSettings(step=r.step)
        if scene is not None:
            settings = scene.render_settings(settings)
        lf = LightFieldRenderer(
            store, display, tf, placement=spec.placement_for(config, display, shape, spacing),
            resolution=r.resolution, settings=settings,
            working_set=WorkingSetSettings(cache_bytes=int(r.cache_mb * 2**20),
                                           voxels_per_pixel=vpp), lod=r.lod,
            enhancers=scene.chain() if scene is not None else (),
            compositor=scene.compositor_object(settings.early_termination) if scene else None)
        _RENDERERS[key] = lf
        return lf
    shape = tuple(lf.store.layout.shape)
    spacing = tuple(lf.store.manifest["source"]["spacing_xyz"])
    lf.set_display(display, resolution=r.resolution, lod=r.lod)
    placement = spec.placement_for(config, display, shape, spacing)
    if placement != lf.placement:       # the placement is kernel input: nothing recompiles
        lf.set_placement(placement)
    lf.set_transfer_function(tf)
    return lf


def close_renderers() -> None:
    """Close this process's renderers (their loader threads); the runner calls it at the end."""
    while _RENDERERS:
        _, lf = _RENDERERS.popitem()
        lf.close()


def empty_values(spec) -> dict:
    """Every output of ``spec`` filled with NaN, shaped as a task returns it (for templates)."""
    n_obs, n_eye = len(spec.observers), len(spec.observers.eye_labels)
    shapes = {"eye": (n_obs, n_eye), "observer": (n_obs,), "config": ()}
    return {o: np.full(shapes[per], np.nan) for o, per in spec.outputs().items()}
