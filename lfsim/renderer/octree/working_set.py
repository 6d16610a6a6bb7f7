"""The working set of one render process: brick cache + asynchronous loader + cut, giving the ray
caster a fresh :class:`~.spatial_index.SpatialIndex` every frame (SPEC §5 "Working set",
"Visibility feedback", "Several views per process").

One frame of :meth:`WorkingSet.update` is the list of stages::

    visibility   read back the last frame's per-node codes, pull them up to inner nodes
    upload       take what the loader has ready (≤ upload budget), one atlas upload
    cut          holes → coarsen → refine (:class:`~.cut.Cut`)
    pin          pin the cut's bricks, touch the ones waiting for their siblings
    request      hand the loader the new wish list (cancels what is no longer wanted)
    index        lay out and upload the spatial index

All views of the process share the cache, the cut and the index; the cut follows the finest
resolution any of them needs. The frame never waits for the disk: a brick that is not there yet
leaves its parent in the cut. The root brick is read once, synchronously, at start.

While the view or the model moves the tree changes every frame, so no stage may cost what the
whole tree costs when a few nodes change: the cut carries what depends on a node's key alone
(classification, lossy nodes) from one tree to the next, the cache updates its key index in place,
the brick histograms grow in place, and the loader thread, which shares the GIL, starts no new
work while an update runs (issue 17). ``tests/renderer/octree/test_working_set_motion.py``
checks every frame of moving sequences against a rebuild from scratch.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..._params import number
from ...errors import LfsimError
from ...store.bricking import STORED
from ...store.reader import BrickStore
from .cache import DEFAULT_BUDGET_BYTES, DEFAULT_UPLOAD_BUDGET, BrickCache
from .cut import Cut
from .loader import BrickLoader
from ..rays import VolumeGeometry
from .spatial_index import NONE, IndexArrays, SpatialIndex, face_neighbours
from ..tf.tf_emptiness import tf_mask
from ..tf.transfer_function import TransferFunction
from .visibility import PullUp


@dataclass(frozen=True)
class WorkingSetSettings:
    """Configuration of a working set.

    cache_bytes : device brick cache (default the seed's 600 MiB per board); slots = bytes // P³.
    upload_budget : most bricks uploaded per frame.
    voxels_per_pixel : level-of-detail target (desktop: 1 voxel per pixel).
    invisible_frames : coarsen a node after this many frames without a visible child.
    loader_batch : bricks per store read. loader_max_ready : bricks the loader may hold ready.
    atlas : brick atlas layout, 'auto' (texture on CUDA, gradient on LLVM), 'array', 'gradient'
        or 'texture' (:func:`.atlas.atlas_class`).
    on_missing_brick : a missing or corrupt brick is an ``'error'`` (default), or is warned about,
        counted and rendered from its ``'parent'``'s data (:class:`.loader.BrickLoader`).
    """

    cache_bytes: int = DEFAULT_BUDGET_BYTES
    upload_budget: int = DEFAULT_UPLOAD_BUDGET
    voxels_per_pixel: float = 1.0
    invisible_frames: int = 3
    loader_batch: int = 32
    loader_max_ready: int = 1024
    atlas: str = "auto"
    on_missing_brick: str = "error"

    def __post_init__(self) -> None:
        for name in ("cache_bytes", "upload_budget", "invisible_frames", "loader_batch",
                     "loader_max_ready"):
            number(getattr(self, name), f"working set: {name}", lo=1, integer=True)
        number(self.voxels_per_pixel, "working set: voxels_per_pixel", lo=0, lo_open=True)


@dataclass
class FrameStats:
    """What one frame of the working set did (counts of bricks unless noted)."""

    frame: int
    nodes: int                  # nodes of the index
    working_set_bricks: int     # bricks the cut uses (pinned)
    visible_bricks: int         # of which visible in the last frame
    requested: int              # bricks on the loader's wish list after this frame
    loaded: int                 # bricks taken from the loader this frame
    uploaded: int
    evictions: int
    resident: int               # bricks in the cache
    cache_bytes: int            # bytes of the resident bricks
    bits_per_node: int
    split: int
    coarsened: int
    holes: int
    pending: int                # loader: pending + in flight + ready
    timings_ms: dict = field(default_factory=dict)
    failed_bricks: int = 0      # bricks that could not be read so far (their parents stand in)

    @property
    def changed(self) -> bool:
        return bool(self.split or self.coarsened or self.uploaded)


class WorkingSet:
    """Cache, loader and cut of one render process.

    Parameters
    ----------
    store : the brick store. geometry : where the volume sits in the world.
    module : Dr.Jit array namespace (:func:`lfsim.backend.array_module`).
    settings : :class:`WorkingSetSettings`.
    lod_bias : the ray caster's ``RenderSettings.lod_bias``, which the cut refines for.
    """

    def __init__(self, store: BrickStore, geometry: VolumeGeometry, module,
                 settings: WorkingSetSettings = WorkingSetSettings(), *, lod_bias: float = 0.0):
        self.store, self.module, self.settings = store, module, settings
        lay = store.layout
        self.cache = BrickCache.create(lay.padded, module, budget_bytes=settings.cache_bytes,
                                       upload_budget=settings.upload_budget, atlas=settings.atlas)
        self.cut = Cut(store, geometry, voxels_per_pixel=settings.voxels_per_pixel,
                       invisible_frames=settings.invisible_frames, lod_bias=lod_bias)
        root = self.cut.table.root
        self._root = np.array([root] if self.cut.table.flags[-1] == STORED else [], np.uint32)
        if len(self._root):                               # the one synchronous read
            root_brick = store.read_bricks(lay.levels - 1, [[0, 0, 0]])
            self.cache.insert(self._root, root_brick)
            self.cut.record_bricks(self._root, root_brick)
            self.cache.pin(self._root)
        # after the root: a root that cannot be read must not leave a loader thread behind
        self.loader = BrickLoader(store, batch=settings.loader_batch,
                                  max_ready=settings.loader_max_ready,
                                  on_missing=settings.on_missing_brick,
                                  summarise=self.cut.histograms_of)
        self.arrays: IndexArrays | None = None
        self.index: SpatialIndex | None = None
        self._pull: PullUp | None = None
        self._mask_key, self._mask_value = None, 0
        self._index_mask = None                           # TF mask the current index was built for

    def __repr__(self) -> str:
        s = self.settings
        return (f"WorkingSet[{self.store!r}, cache {s.cache_bytes / 2**20:.0f} MiB "
                f"({self.cache.capacity} bricks), upload_budget={s.upload_budget}, "
                f"voxels_per_pixel={s.voxels_per_pixel:g}, invisible_frames={s.invisible_frames}]")

    def __enter__(self) -> "WorkingSet":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Stop the loader thread."""
        self.loader.close()

    @property
    def geometry(self) -> VolumeGeometry:
        """Where the volume sits; assign a new one when the model moves (same shape)."""
        return self.cut.geometry

    @geometry.setter
    def geometry(self, geometry: VolumeGeometry) -> None:
        if tuple(geometry.shape_zyx) != tuple(self.store.layout.shape):
            raise LfsimError(f"geometry shape {tuple(geometry.shape_zyx)} is not the store's "
                             f"{tuple(self.store.layout.shape)} (z, y, x)")
        self.cut.geometry = geometry

    def _mask(self, tf: TransferFunction, tf_range) -> int:
        key = (tf, None if tf_range is None else tuple(float(v) for v in tf_range))
        if key != self._mask_key:                       # the TF changes rarely: keep its mask
            self._mask_key, self._mask_value = key, tf_mask(tf, self.store.value_range, key[1])
        return self._mask_value

    # -- one frame ------------------------------------------------------------------------
    def update(self, views, tf: TransferFunction, visibility=None, *,
               tf_range=None) -> tuple[SpatialIndex, FrameStats]:
        """The spatial index for the next frame.

        Parameters
        ----------
        views : list of :class:`~.cut.View`, all views this process renders.
        tf : the transfer function; ``tf_range`` maps its ``u = 0, 1`` to source units (default
            the store's ``value_range``, as the ray caster binds it).
        visibility : the ray caster's per-node ``UInt8`` visibility of the frame rendered with the
            previous index (Dr.Jit or NumPy), or ``None`` (first frame / unknown: all visible).

        The loader thread is held meanwhile (:meth:`.loader.BrickLoader.held`): it shares the
        GIL with this thread.
        """
        with self.loader.held():
            return self._update(views, tf, visibility, tf_range)

    def _update(self, views, tf, visibility, tf_range) -> tuple[SpatialIndex, FrameStats]:
        ms, t = {}, time.perf_counter()

        def lap(name):
            nonlocal t
            now = time.perf_counter()
            ms[name], t = (now - t) * 1e3, now

        # the codes of the tree the last frame was rendered with, which is the cut's current
        # tree: a hollow node counts as visible where reached (visibility.py)
        vis = None if visibility is None or self._pull is None else \
            self._pull(visibility, reached=self.cut.hollow)
        lap("visibility")
        keys, bricks, histograms = self.loader.take_summarised(self.settings.upload_budget)
        self.cache.insert(keys, bricks)
        if len(keys):                     # what their own voxels show (cut.py), made by the loader
            self.cut.record_bricks(keys, histograms=np.stack(histograms))
        lap("upload")
        mask = self._mask(tf, tf_range)
        step = self.cut.step(views, mask, vis, self.cache.contains, capacity=self.cache.capacity)
        lap("cut")
        needs = self.cut.needs
        used = np.concatenate([self._root, self.cut.keys[needs]])
        self.cache.pin(used)
        # keep, then used: one touch of both in that order (they are disjoint: keep holds
        # children of leaves), but used is then the array pin just looked up (no second search)
        self.cache.touch(step.keep)
        self.cache.touch(used)
        lap("pin")
        self.loader.want(step.requests, step.priority)
        lap("request")
        # Same tree, same slots, same transfer function: the uploaded index is still exact.
        if self.index is None or step.changed or len(keys) or mask != self._index_mask:
            self.arrays = self._arrays()
            lay = self.store.layout
            self.index = SpatialIndex.upload(self.arrays, self.module, brick=lay.brick,
                                             apron=lay.apron, levels=lay.levels, shape_zyx=lay.shape)
            self._pull = PullUp(self.arrays)
            self._index_mask = mask
        lap("index")
        counts = self.loader.counts
        stats = FrameStats(
            frame=self.cut.frame, nodes=self.arrays.size, working_set_bricks=int(needs.sum()),
            visible_bricks=int((needs & step.visible).sum()), requested=len(step.requests),
            loaded=len(keys), uploaded=self.cache.stats.uploaded, evictions=self.cache.stats.evicted,
            resident=self.cache.stats.resident, cache_bytes=self.cache.stats.bytes,
            bits_per_node=self.index.bits_per_node, split=step.split, coarsened=step.coarsened,
            holes=step.holes, pending=sum(counts.values()), timings_ms=ms,
            failed_bricks=self.loader.stats.failed)
        return self.index, stats

    def _arrays(self) -> IndexArrays:
        """The index of the cut: :func:`.spatial_index.build_index` on the tree the cut already
        laid out (no second layout), from the classification the cut carries over by key."""
        cut = self.cut
        slot, offset, scale = cut.index_bricks(self.cache.lookup)
        slot = np.where(cut.unblended(), NONE, slot).astype(np.uint32)   # drawn from children only
        return IndexArrays(child=cut.child, parent=cut.parent, key=cut.keys,
                           neighbour=face_neighbours(cut.keys, cut.table.grids, cut.child),
                           slot=slot, offset=offset, scale=scale)


def converge(ws: WorkingSet, views, tf: TransferFunction, render, *, max_frames: int = 200,
             timeout: float = 30.0, tf_range=None) -> list[FrameStats]:
    """Step frames until the cut stops changing (converge mode, e.g. for still images).

    ``render(index) -> visibility`` renders one frame with the index and returns its per-node
    visibility (or ``None``). Between frames that changed nothing this waits for the loader, so it
    blocks (unlike :meth:`WorkingSet.update`). Returns the stats of every frame; stops when a frame
    changed nothing and the loader has nothing left, or after ``max_frames``.
    """
    history, visibility = [], None
    for _ in range(max_frames):
        index, stats = ws.update(views, tf, visibility, tf_range=tf_range)
        history.append(stats)
        visibility = render(index)
        if not stats.changed:
            if stats.pending == 0:
                break
            ws.loader.wait(timeout)
    return history
