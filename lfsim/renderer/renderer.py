"""One render process: the frame as a list of stages (SPEC §5).

::

    visibility of the last frame ─┐
    views (footprints) ──────────► working set: loader → cache → cut → spatial index
                                   ray caster: traversal → sampling → enhancers → shading → compositing
                                   ─► image + visibility (for the next frame)

Several views (the projectors a process owns, or one desktop camera) share one working set: the
rays of all of them go through one kernel launch, and the cut is the finest any of them needs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from .. import backend
from ..errors import LfsimError
from ..store.reader import BrickStore
from .kernel.compositing import FrontToBack
from .octree.cut import View, find_keys
from .tf.preintegration import PreintegratedTF
from .kernel.raycaster import RayCaster, RenderOutput, RenderSettings
from .rays import Rays, VolumeGeometry
from .tf.transfer_function import TransferFunction
from .octree.visibility import read_back
from .octree.working_set import FrameStats, WorkingSet, WorkingSetSettings


@dataclass
class Frame:
    """One rendered frame: the ray caster's output, the working set's stats, stage timings (ms)."""

    output: RenderOutput | None     # None once released (:meth:`release`): the totals stay
    stats: FrameStats
    timings_ms: dict = field(default_factory=dict)
    stale: bool = False      # overlap: the update saw an older tree's visibility (not settled)
    _totals: tuple[int, int] | None = field(default=None, repr=False)

    def totals(self) -> tuple[int, int]:
        """``(samples, leaf visits)`` over every lane, summed on the device."""
        if self._totals is None:
            o = self.output
            m = backend.module_of(o.samples)
            s, n = dr.sum(m.UInt64(o.samples)), dr.sum(m.UInt64(o.leaves))
            dr.eval(s, n)
            self._totals = (int(s[0]), int(n[0]))
        return self._totals

    def release(self) -> None:
        """Drop the per-lane output (the image, counters, visibility: 28 bytes a ray, ~1 GB for
        the 34.6-MPixel light field), keeping :meth:`totals`; converging keeps only the last
        frame's."""
        if self.output is not None:
            self.totals()
            self.output = None

    @property
    def settled(self) -> bool:
        """Nothing changed and nothing is waiting: the loader only, or nothing, is left."""
        return not (self.stats.changed or self.stale)

    def summary(self) -> dict:
        """JSON-able stats of the frame."""
        s = self.stats
        d = {k: getattr(s, k) for k in ("frame", "nodes", "working_set_bricks", "visible_bricks",
                                        "requested", "loaded", "uploaded", "evictions", "resident",
                                        "cache_bytes", "bits_per_node", "split", "coarsened",
                                        "holes", "pending", "failed_bricks")}
        d["timings_ms"] = {**{f"working_set.{k}": round(v, 3) for k, v in s.timings_ms.items()},
                           **{k: round(v, 3) for k, v in self.timings_ms.items()}}
        return d


class VolumeRenderer:
    """Renders rays through an out-of-core store, refining its working set frame by frame.

    Parameters
    ----------
    store : a :class:`BrickStore` (or its path). tf : the :class:`TransferFunction`.
    geometry : where the volume sits in the world (default: centred, longest edge 1 m).
    settings : ray-caster settings. working_set : cache / loader / level-of-detail settings.
    culling : refine only what the last frame saw (visibility feedback); off: everything in
        view and too coarse is refined (the baseline of the seed's comparison).
    enhancers : enhancer chain of the ray caster (illustrative tools, :mod:`.enhancers`).
    compositor : the ray caster's compositor (default front-to-back; :class:`~.mimda.MImDA`).
    overlap : update the working set for the next frame while the kernel of this one runs
        (see :meth:`frame`); the cut then follows the visibility of the frame before the last.
    """

    def __init__(self, store, tf: TransferFunction, geometry: VolumeGeometry | None = None, *,
                 settings: RenderSettings = RenderSettings(),
                 working_set: WorkingSetSettings = WorkingSetSettings(), culling: bool = True,
                 enhancers=(), compositor=None, module=None, overlap: bool = False):
        self.store = store if isinstance(store, BrickStore) else BrickStore(store)
        shape = self.store.layout.shape
        spacing = tuple(self.store.manifest["source"]["spacing_xyz"])
        self.module = module or backend.array_module()
        self.geometry = geometry or VolumeGeometry.centred(shape, spacing)
        # one level of detail for cut and kernel: the cut refines for lod_bias, the blend
        # follows voxels_per_pixel (see sampling.py)
        self.ws = WorkingSet(self.store, self.geometry, self.module, working_set,
                             lod_bias=settings.lod_bias)
        self.tf = tf
        self.ptf = PreintegratedTF.bind(tf, value_range=self.store.value_range,
                                        float_type=self.module.Float)
        self.caster = RayCaster(settings, compositor=compositor, enhancers=enhancers,
                                voxels_per_pixel=working_set.voxels_per_pixel)
        self.culling = culling
        self.overlap = bool(overlap)
        self._visibility = None
        self._seen = None            # overlap: (index keys, visibility) of the last frame, host
        self._next = None            # overlap: (index, stats) prepared for the next frame

    def __repr__(self) -> str:
        return (f"VolumeRenderer[{self.store!r}, tf={self.tf.name!r}, culling={self.culling}, "
                f"{self.caster!r}, {self.ws!r}]")

    def __enter__(self) -> "VolumeRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.ws.close()

    # -- changes between frames ----------------------------------------------------------------
    def set_transfer_function(self, tf: TransferFunction) -> None:
        """Takes effect on the next frame, without recompiling kernels."""
        self.tf = tf
        self.ptf.update(tf, value_range=self.store.value_range)

    def set_enhancers(self, enhancers) -> None:
        """New tool poses / parameters for the next frame; the same chain of types reuses the
        kernel."""
        self.caster.set_enhancers(enhancers)

    def set_compositor(self, compositor) -> None:
        """Front-to-back (None) or e.g. :class:`~.mimda.MImDA` from the next frame on."""
        self.caster.compositor = compositor or FrontToBack(self.caster.settings.early_termination)

    def set_geometry(self, geometry: VolumeGeometry) -> None:
        """Move the model (same volume)."""
        self.geometry = geometry
        self.ws.geometry = geometry

    # -- frames ----------------------------------------------------------------------------------
    def frame(self, rays: Rays, views: list[View], *, t_max=None, sync: bool = True) -> Frame:
        """Render one frame of ``rays``; ``views`` are the footprints the cut must satisfy.

        ``sync`` waits for the kernel so that the stage timings are true; without it the kernel
        runs on while the caller goes on (the next frame's working-set update then waits for it).
        """
        if not views:
            raise LfsimError("a frame needs at least one view")
        if self.overlap:
            return self._overlapped_frame(rays, views, t_max)
        t0 = time.perf_counter()
        index, stats = self.ws.update(views, self.tf, self._visibility if self.culling else None)
        t1 = time.perf_counter()
        out = self.caster.render(rays, index, self.ws.cache.atlas, self.ptf, self.geometry,
                                 t_max=t_max)
        if sync:
            dr.sync_thread()
        t2 = time.perf_counter()
        self._visibility = out.visibility
        return Frame(out, stats, {"working_set": (t1 - t0) * 1e3, "render": (t2 - t1) * 1e3,
                                  "total": (t2 - t0) * 1e3})

    def _overlapped_frame(self, rays, views, t_max) -> Frame:
        """Launch the kernel with the index prepared by the last call, update the working set for
        the next frame while it runs, then wait for it.

        The update cannot use this frame's visibility (reading it back would wait for the kernel),
        so it uses the last frame's, carried over by node key to the current tree; nodes that
        are new since then count as not seen yet and are refined a frame later. Stats are those
        of that update (the index of the next frame).
        """
        t0 = time.perf_counter()
        if self._next is None:                   # first frame: nothing to overlap with yet
            self._next = self.ws.update(views, self.tf, None)
        index, _ = self._next
        keys = self.ws.arrays.key
        out = self.caster.render(rays, index, self.ws.cache.atlas, self.ptf, self.geometry,
                                 t_max=t_max)
        t1 = time.perf_counter()
        seen, stale = None, False
        if self.culling and self._seen is not None:
            seen = _carry_over(*self._seen, self.ws.arrays.key)
            stale = not np.array_equal(self._seen[0], self.ws.arrays.key)
        self._next = self.ws.update(views, self.tf, seen)
        t2 = time.perf_counter()
        self._seen = keys, read_back(out.visibility)      # waits for the kernel
        t3 = time.perf_counter()
        self._visibility = out.visibility
        return Frame(out, self._next[1], {"launch": (t1 - t0) * 1e3, "working_set": (t2 - t1) * 1e3,
                                          "wait": (t3 - t2) * 1e3, "total": (t3 - t0) * 1e3},
                     stale=stale)

    def converge(self, rays: Rays, views: list[View], *, max_frames: int = 100,
                 timeout: float = 30.0, t_max=None, on_frame=None) -> list[Frame]:
        """Render frames until the cut stops changing and nothing is left to load;
        ``on_frame(frame)`` after each (a progress bar). Every frame but the last is
        released (:meth:`Frame.release`) once the next one starts."""
        frames = []
        for _ in range(max_frames):
            if frames:
                frames[-1].release()
            frames.append(self.frame(rays, views, t_max=t_max))
            if on_frame is not None:
                on_frame(frames[-1])
            stats = frames[-1].stats
            if frames[-1].settled:
                if stats.pending == 0:
                    break
                self.ws.loader.wait(timeout)
        return frames


def _carry_over(keys, visibility, new_keys) -> np.ndarray:
    """Per node of the tree ``new_keys``, the visibility its key had in the tree ``keys``; 0 for
    nodes that tree did not have (not seen yet)."""
    at, found = find_keys(keys, new_keys)
    return np.where(found, visibility[at], 0).astype(np.uint8)
