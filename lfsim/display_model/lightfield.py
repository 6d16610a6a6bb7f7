"""All projector images of the display from one render process (SPEC §1, §2, §5 "Several views").

The frame as a list of stages::

    placement ──► VolumeGeometry (voxel → display metres)
    display, views ──► Eq. 1 rays of every pixel of every owned projector (one RayBatch)
    one VolumeRenderer: one brick cache, one cut, one spatial index for all views
        ──► one kernel over all views' rays ──► images (n, H, W, 4) + one visibility array
        (the images stay on the device: read back on first use, or handed to the observer)
    meshes (optional) ──► their depth clips the volume rays (occluding) or they shine through
    overlay (optional) ──► composited over each view (or its depth clips the volume rays)

Level of detail. The display shows, at distance ``|z|`` from the screen, features no finer than
``s(z) = s0 + 2 |z| tan(Φ/2)`` (SPEC §1). That footprint, ``Footprint(s0, 2 tan(Φ/2), 'screen')``,
is both the loader's accuracy criterion (a node of level ``L`` is too coarse where
``L > λ`` at its box's smallest ``|z|``, see :mod:`lfsim.renderer.octree.cut`) and the kernel's blend
between levels, with one ``λ = log2(s(z) / (voxel_size · voxels_per_pixel)) + lod_bias``
(:mod:`lfsim.renderer.kernel.sampling`). ``lod='anisotropic'`` takes the level from the vertical
resolution where it is finer (horizontal parallax only: :func:`display_footprint`). Neither
depends on the projector, so every projector asks the cut for the same resolution; the views differ in what
they *see*, which the one combined visibility array records (the union over views, as the cut of
a process must serve all its projectors). A preview resolution (fewer pixels than the display)
keeps the display's ``s0``: the working set is the one the real display needs.

Per-view statistics come from the kernel's per-lane counters: lanes are ordered view by view
(:class:`.rays.RayBatch`), so a view's samples and leaves are sums over its block of lanes. One
kernel renders every view, so a view's share of the render time is *estimated* as its share of
the work (samples + leaf visits).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import drjit as dr
import numpy as np

from .. import backend
from ..errors import LfsimError
from ..renderer.octree.cut import View
from ..renderer.images import DeviceImages
from ..renderer.kernel.raycaster import RenderSettings
from ..renderer.rays import Footprint, Rays, VolumeGeometry
from ..renderer.renderer import Frame, VolumeRenderer
from ..renderer.tf.transfer_function import TransferFunction
from ..renderer.octree.working_set import WorkingSetSettings
from ..store.reader import BrickStore
from .display import Display
from .meshes import compose as compose_meshes
from .meshes import mesh_set
from .overlays import Overlay, composite_overlay
from .placement import Placement
from .rays import RayBatch, generate_rays


# -- small pieces ------------------------------------------------------------------------------
LOD_MODES = ("isotropic", "anisotropic")


def display_footprint(display: Display, lod: str = "isotropic") -> Footprint:
    """The display's resolution as a ray-caster footprint (depth ``'screen'``).

    ``'isotropic'``: ``s(z) = s0 + 2 |z| tan(Φ/2)`` (SPEC §1) in every direction.
    ``'anisotropic'``: the display has horizontal parallax only, so ``s(z)`` is its *horizontal*
    resolution; vertically it resolves the projector rows, ``p_v (V_z − z) / V_z`` with
    ``p_v = H / rows`` (:func:`.resolution.vertical_resolution`, derived there from Eq. 1). The
    renderer takes one level per sample, from the smaller size: vertical detail is kept, and the
    horizontal blur to ``s(z)`` is left to the display, whose lobe of width Φ applies it
    optically (prefiltering it as well would blur the vertical axis by up to ``s(z)`` for nothing
    the display could not show). Cost: the working set follows ``p_v``, nearly constant in depth.
    """
    if lod not in LOD_MODES:
        raise LfsimError(f"level of detail {lod!r} is not one of {', '.join(LOD_MODES)}")
    vertical = None
    if lod == "anisotropic":
        vertical = (display.screen_height / display.projector_resolution[1],
                    display.observer_distance)
    return Footprint(display.pixel_size, 2.0 * math.tan(display.phi / 2.0), "screen", vertical)


def store_orientation(store: BrickStore) -> np.ndarray:
    """The volume's own turn ``O`` (3x3) for a store: a patient-frame (RAS) volume upright and
    seen from the front by viewers at +z, else the file's own frame (identity for most files) --
    the turn ``lfsim render`` gives its default view (:func:`lfsim.renderer.camera.view_rotation`),
    so the desktop picture and the display's agree."""
    from ..renderer.camera import view_rotation

    source = store.manifest["source"]
    return view_rotation(source.get("orientation"), source.get("space"))


def for_store(placement: Placement, store: BrickStore) -> Placement:
    """``placement`` with the store's own turn filled in where it has none (``orientation``
    ``None``); a placement that states one (a render record's) keeps it."""
    if placement.orientation is not None:
        return placement
    return placement.with_orientation(store_orientation(store))


def placement_geometry(store: BrickStore, placement: Placement) -> VolumeGeometry:
    """Where ``placement`` puts the store's volume in display metres (the renderer's world); the
    one place a light-field placement becomes a geometry, so the store's orientation is applied
    here (:func:`for_store`) for every path (lightfield, display show, observe, study,
    sequence)."""
    shape = tuple(store.layout.shape)
    spacing = tuple(store.manifest["source"]["spacing_xyz"])
    return VolumeGeometry(shape, for_store(placement, store).index_to_display(shape, spacing))


def default_placement(store: BrickStore, display: Display) -> Placement:
    """The largest centred placement that fits the display's workspace (:meth:`Placement.fit`),
    the volume turned by its own orientation (:func:`store_orientation`)."""
    return Placement.fit(display, tuple(store.layout.shape),
                         tuple(store.manifest["source"]["spacing_xyz"]),
                         orientation=store_orientation(store))


def parse_views(text: str, count: int) -> list[int]:
    """Projector indices from ``"0-7,12"`` (inclusive ranges and single indices, in order).

    Raises :class:`LfsimError` for empty or malformed parts, reversed ranges, indices outside
    ``[0, count - 1]`` and repeats.
    """
    out: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi if sep else lo)
        except ValueError:
            raise LfsimError(f"views {text!r}: {part!r} is not an index or a range A-B; "
                             "write e.g. 0-7,12") from None
        if a > b:
            raise LfsimError(f"views {text!r}: range {part!r} runs backwards; write {b}-{a}")
        out.extend(range(a, b + 1))
    bad = [k for k in out if not 0 <= k < count]
    if bad:
        raise LfsimError(f"views {text!r}: index {bad[0]} is outside the display's projectors "
                         f"0-{count - 1}")
    if len(set(out)) != len(out):
        raise LfsimError(f"views {text!r} names a projector twice")
    return out


# -- the frame record ----------------------------------------------------------------------------
@dataclass
class LightFieldFrame:
    """One light field: every owned projector's image and what it cost.

    images : (n_views, H, W, 4) float32, premultiplied linear RGBA, rows top first, read back
        from the device on first access (34.6 MPixel are 553 MB: a frame that is only measured,
        or handed to the observer with :meth:`projector_images`, never copies them).
    views : projector index of each image. resolution : ``(W, H)``.
    frames : the renderer's :class:`~lfsim.renderer.renderer.Frame` of every frame rendered (the
        images are the last one's; the earlier ones keep only their totals). per_view : one dict
        per view (see :func:`per_view_stats`).
    overlay_ms : time to trace the overlay and the meshes (0 without them).
    """

    views: list[int]
    resolution: tuple[int, int]
    frames: list[Frame]
    per_view: list[dict]
    overlay_ms: float = 0.0
    #: the images on the device; None where meshes or an overlay were composited on the host
    device: DeviceImages | None = field(default=None, repr=False)
    _images: np.ndarray | None = field(default=None, repr=False)

    @property
    def images(self) -> np.ndarray:
        if self._images is None:
            self._images = self.device.numpy()
        return self._images

    def projector_images(self, display: Display):
        """The images as the observer takes them (:class:`~lfsim.observer.ProjectorImages`),
        made on the device from the frame's colour (no read-back, no upload); every projector of
        ``display`` must be one of the frame's views, in order."""
        from ..observer import ProjectorImages, prepare_images
        if self.views != list(range(display.projector_count)):
            raise LfsimError(f"projector_images: the frame holds views {_ranges(self.views)}, "
                             f"the display has {display.projector_count} projectors; render all")
        if self.device is None:
            return prepare_images(self.images[..., :3], display)
        return ProjectorImages.of(self.device)

    @property
    def in_view(self) -> bool:
        """Whether any ray of any view reached the volume's box."""
        return any(v["rays_hitting_volume"] > 0 for v in self.per_view)

    def summary(self) -> dict:
        """JSON-able totals (the last frame's working set and timings) and per-view stats."""
        last = self.frames[-1].summary()
        return {"views": list(self.views), "resolution": list(self.resolution),
                "frames": len(self.frames), "in_view": self.in_view,
                "total": {**last, "samples": int(sum(v["samples"] for v in self.per_view)),
                          "leaves": int(sum(v["leaves"] for v in self.per_view)),
                          "overlay_ms": round(self.overlay_ms, 3)},
                "per_view": self.per_view,
                "history": [f.summary() for f in self.frames]}


def per_view_stats(frame: Frame, views: list[int], n_pixels: int) -> list[dict]:
    """Samples, leaf visits and rays hitting the volume of each view, from the kernel's per-lane
    counters (lanes view by view), summed per view on the device (3 numbers per view come back,
    not 2 per lane); ``time_share`` estimates the view's share of the render time by its share
    of samples + leaf visits, ``render_ms`` that share of the frame's render time."""
    out = frame.output
    m = backend.module_of(out.samples)
    sums = (dr.block_sum(m.UInt64(out.samples), n_pixels),
            dr.block_sum(m.UInt64(out.leaves), n_pixels),
            dr.block_sum(m.UInt32(out.leaves > 0), n_pixels))
    dr.eval(*sums)
    return _per_view_dicts(frame, views, n_pixels, *(np.asarray(a, np.int64) for a in sums))


def per_view_stats_reference(frame: Frame, views: list[int], n_pixels: int) -> list[dict]:
    """:func:`per_view_stats` from the counters read back to NumPy (the slow oracle)."""
    out = frame.output
    samples = np.asarray(out.samples, np.int64).reshape(len(views), n_pixels)
    leaves = np.asarray(out.leaves, np.int64).reshape(len(views), n_pixels)
    return _per_view_dicts(frame, views, n_pixels, samples.sum(1), leaves.sum(1),
                           (leaves > 0).sum(1))


def _per_view_dicts(frame, views, n_pixels, samples, leaves, hitting) -> list[dict]:
    work = samples + leaves
    total = max(int(work.sum()), 1)
    render_ms = frame.timings_ms.get("render", 0.0)
    return [{"view": int(v), "samples": int(samples[k]), "leaves": int(leaves[k]),
             "rays_hitting_volume": int(hitting[k]),
             "samples_per_ray": round(float(samples[k] / n_pixels), 3),
             "time_share": round(work[k] / total, 5),
             "render_ms": round(render_ms * work[k] / total, 3)}
            for k, v in enumerate(views)]


# -- the renderer --------------------------------------------------------------------------------
class LightFieldRenderer:
    """One render process of the display: a set of projectors sharing one working set.

    Parameters
    ----------
    store : a :class:`BrickStore` or its path. display : the :class:`Display` (its ``h`` and
        virtual observer shape the rays). tf : the transfer function.
    placement : where the model floats in display space (default :func:`default_placement`).
    views : projector indices this process owns (default all).
    resolution : ``(W, H)`` per view (default the display's projector resolution).
    settings : ray-caster settings. working_set : cache / loader settings; its
        ``voxels_per_pixel`` scales ``s(z)`` (1: one finest-level voxel per ``s(z)``).
    culling : refine only what the last frame saw. enhancers : the ray caster's enhancer chain.
    compositor : the ray caster's compositor (default front-to-back;
        :class:`~lfsim.renderer.kernel.mimda.MImDA`).
    overlay : an :class:`~.overlays.Overlay` drawn over every view (default none).
    overlay_depth : the overlay's depth clips the volume rays (default: it shines through).
    meshes : :class:`~.meshes.MeshOverlay` surfaces (or a :class:`~.meshes.MeshSet`), traced along
        the projector pixels' Eq. 1 rays and composited by depth (:mod:`.meshes`); ``'model'``
        meshes follow ``placement``.
    module : Dr.Jit array namespace (default :func:`lfsim.backend.array_module`).
    lod : level-of-detail footprint, ``'isotropic'`` (``s(z)``) or ``'anisotropic'`` (vertical
        from the projector rows), see :func:`display_footprint`.
    overlap : update the working set for the next frame while this frame's kernel runs
        (:class:`~lfsim.renderer.renderer.VolumeRenderer`; interactive sequences).
    """

    def __init__(self, store, display: Display, tf: TransferFunction, *,
                 placement: Placement | None = None, views=None, resolution=None,
                 settings: RenderSettings = RenderSettings(),
                 working_set: WorkingSetSettings = WorkingSetSettings(), culling: bool = True,
                 enhancers=(), compositor=None, overlay: Overlay | None = None,
                 overlay_depth: bool = False, meshes=(), module=None, lod: str = "isotropic",
                 overlap: bool = False):
        if not isinstance(display, Display):
            raise LfsimError(f"display must be a Display (got {type(display).__name__})")
        self.store = store if isinstance(store, BrickStore) else BrickStore(store)
        self.display = display
        self.module = module or backend.array_module()
        self.placement = (default_placement(self.store, display) if placement is None
                          else for_store(placement, self.store))
        self.batch: RayBatch = generate_rays(display, views, resolution=_resolution(resolution),
                                             module=self.module)
        self.views = (list(range(display.projector_count)) if views is None
                      else [int(v) for v in views])         # generate_rays validated them
        self.footprint = display_footprint(display, lod)
        self.rays = Rays(self.batch.origin, self.batch.direction, self.footprint,
                         width=self.batch.resolution[0])
        # s(z) is the same for every projector: one View states the need of all of them
        self.cut_views = [View(self.footprint)]
        self.renderer = VolumeRenderer(self.store, tf, placement_geometry(self.store, self.placement),
                                       settings=settings, working_set=working_set, culling=culling,
                                       enhancers=enhancers, compositor=compositor,
                                       module=self.module, overlap=overlap)
        self.overlay, self.overlay_depth = overlay, bool(overlay_depth)
        self._overlay_hits, self.overlay_ms = None, 0.0
        self.meshes, self._mesh_hits = mesh_set(meshes, self.placement), None

    def __repr__(self) -> str:
        nx, ny = self.batch.resolution
        return (f"LightFieldRenderer[{self.display.name}, views {_ranges(self.views)} at "
                f"{nx}x{ny}, h={self.display.h:g}, {self.placement!r}, footprint {self.footprint}, "
                f"overlay={'none' if self.overlay is None else len(self.overlay.glyphs)} glyphs"
                f"{' (depth)' if self.overlay_depth else ''}, "
                f"meshes={len(self.meshes.meshes) if self.meshes else 0}, {self.renderer!r}]")

    def __enter__(self) -> "LightFieldRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.renderer.close()

    @property
    def n_pixels(self) -> int:
        nx, ny = self.batch.resolution
        return nx * ny

    # -- changes between frames ----------------------------------------------------------
    def set_placement(self, placement: Placement) -> None:
        """Move the model (takes effect on the next frame; the cut follows). The store's
        orientation is filled in (:func:`for_store`); the same placement again changes nothing
        (the recorded kernels stay)."""
        placement = for_store(placement, self.store)
        if placement == self.placement:
            return
        self.placement = placement
        self.renderer.set_geometry(placement_geometry(self.store, placement))
        if self.meshes and any(m.frame == "model" for m in self.meshes.meshes):
            self.meshes, self._mesh_hits = mesh_set(self.meshes.meshes, placement), None

    def set_transfer_function(self, tf: TransferFunction) -> None:
        self.renderer.set_transfer_function(tf)

    def set_display(self, display: Display, *, resolution=None, lod: str = "isotropic") -> None:
        """Re-target to another display of the same volume (new Eq. 1 rays and ``s(z)``; all its
        projectors, no overlay). The working set stays: the next :meth:`converge` refines from
        the current cut instead of from the root (a study's tasks reuse it, :mod:`lfsim.study`)."""
        if not isinstance(display, Display):
            raise LfsimError(f"display must be a Display (got {type(display).__name__})")
        self.display = display
        self.batch = generate_rays(display, None, resolution=_resolution(resolution),
                                   module=self.module)
        self.views = list(range(display.projector_count))
        self.footprint = display_footprint(display, lod)
        self.rays = Rays(self.batch.origin, self.batch.direction, self.footprint,
                         width=self.batch.resolution[0])
        self.cut_views = [View(self.footprint)]
        self.overlay, self._overlay_hits = None, None
        self._mesh_hits = None                                # the meshes stay; the rays changed

    def set_views(self, views) -> None:
        """Own other projectors of the same display (new Eq. 1 rays at the same resolution); the
        working set and cache stay, so views migrating between render nodes (:mod:`lfsim.cluster`)
        keep what the node already loaded. Not with an overlay or meshes (their hits are per ray)."""
        if self.overlay is not None or self.meshes:
            raise LfsimError("set_views: a renderer with an overlay or meshes cannot change views")
        self.batch = generate_rays(self.display, views, resolution=self.batch.resolution,
                                   module=self.module)
        self.views = [int(v) for v in views]
        self.rays = Rays(self.batch.origin, self.batch.direction, self.footprint,
                         width=self.batch.resolution[0])

    # -- frames ----------------------------------------------------------------------------
    def frame(self) -> LightFieldFrame:
        """Render one frame of every view (the working set refines once)."""
        t_max = self._t_max()
        return self._record([self.renderer.frame(self.rays, self.cut_views, t_max=t_max)])

    def converge(self, *, max_frames: int = 100, timeout: float = 30.0,
                 on_frame=None) -> LightFieldFrame:
        """Render frames until the cut stops changing and nothing is left to load;
        ``on_frame(frame)`` after each (a progress bar)."""
        if max_frames < 1:
            raise LfsimError(f"max_frames {max_frames} must be >= 1")
        frames = self.renderer.converge(self.rays, self.cut_views, max_frames=max_frames,
                                        timeout=timeout, t_max=self._t_max(),
                                        on_frame=on_frame)
        return self._record(frames)

    def _t_max(self):
        t = self._hits().t if self.overlay is not None and self.overlay_depth else None
        if self.meshes and self.meshes.occludes:
            t_mesh = self._meshes_hits().t
            t = t_mesh if t is None else dr.minimum(t, t_mesh)
        return t

    def _meshes_hits(self):
        """The meshes along the (fixed) rays, traced once (their time adds to ``overlay_ms``)."""
        if self._mesh_hits is None:
            t0 = time.perf_counter()
            self._mesh_hits = self.meshes.trace(self.batch)
            dr.eval(self._mesh_hits.front, self._mesh_hits.occluder, self._mesh_hits.t)
            dr.sync_thread()
            self.overlay_ms += (time.perf_counter() - t0) * 1e3
        return self._mesh_hits

    def _hits(self):
        """The overlay along the (fixed) rays, traced once."""
        if self._overlay_hits is None:
            t0 = time.perf_counter()
            self._overlay_hits = self.overlay.trace(self.batch)
            dr.eval(self._overlay_hits.rgba, self._overlay_hits.t)
            dr.sync_thread()
            self.overlay_ms += (time.perf_counter() - t0) * 1e3
        return self._overlay_hits

    def _record(self, frames: list[Frame]) -> LightFieldFrame:
        nx, ny = self.batch.resolution
        last = frames[-1]
        record = LightFieldFrame(views=list(self.views), resolution=(nx, ny), frames=frames,
                                 per_view=per_view_stats(last, self.views, self.n_pixels),
                                 overlay_ms=self.overlay_ms,
                                 device=last.output.images(len(self.views), nx, ny))
        if self.meshes or self.overlay is not None:      # composited on the host, read back now
            images = record.images
            if self.meshes:
                images = compose_meshes(images, *self._meshes_hits().images(len(self.views),
                                                                            (nx, ny)))
            if self.overlay is not None:
                over = self._hits().to_images(len(self.views), (nx, ny))
                images = composite_overlay(images, over, depth_test=self.overlay_depth)
            record._images, record.device = np.ascontiguousarray(images, np.float32), None
            record.overlay_ms = self.overlay_ms
        return record


def render_lightfield(store, display: Display, tf: TransferFunction, *,
                      placement: Placement | None = None, views=None, resolution=None,
                      settings: RenderSettings = RenderSettings(),
                      working_set: WorkingSetSettings = WorkingSetSettings(),
                      culling: bool = True, overlay: Overlay | None = None,
                      overlay_depth: bool = False, meshes=(), converge: bool = True,
                      frames: int = 1, module=None, lod: str = "isotropic") -> LightFieldFrame:
    """Render a still light field: until converged (``converge=True``), or ``frames`` frames.

    See :class:`LightFieldRenderer` for the parameters; the loader thread is closed on return.
    """
    if not converge and (int(frames) != frames or frames < 1):
        raise LfsimError(f"frames {frames!r} must be an integer >= 1")
    with LightFieldRenderer(store, display, tf, placement=placement, views=views,
                            resolution=resolution, settings=settings, working_set=working_set,
                            culling=culling, overlay=overlay, overlay_depth=overlay_depth,
                            meshes=meshes, module=module, lod=lod) as r:
        if converge:
            return r.converge()
        out = [r.frame() for _ in range(int(frames))]
        last = out[-1]
        last.frames = [f for o in out for f in o.frames]
        return last


# -- helpers ------------------------------------------------------------------------------------
def _resolution(resolution):
    if resolution is None:
        return None
    res = tuple(resolution)
    if len(res) != 2 or any(int(v) != v or v < 1 for v in res):
        raise LfsimError(f"resolution {resolution!r} must be two integers >= 1 (width, height)")
    return tuple(int(v) for v in res)


def _ranges(views: list[int]) -> str:
    """``[0, 1, 2, 3, 7]`` -> ``'0-3,7'``."""
    parts, start = [], None
    for k, v in enumerate(views):
        if start is None:
            start = v
        if k + 1 == len(views) or views[k + 1] != v + 1:
            parts.append(f"{start}" if start == v else f"{start}-{v}")
            start = None
    return ",".join(parts)
