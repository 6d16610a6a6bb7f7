"""Whole cuts loaded at once (tests, the CLI, benchmarks): no loader, no cache policy.

:func:`full_cut` keeps every node of levels ``≥ level`` in core, so the leaves are the level's
bricks; :func:`load_cut` takes any cut given by its inner nodes. Every node of the tree (inner
nodes too: multilevel sampling reads the parent) gets its brick uploaded: ``STORED`` bricks to a
slot of their own, ``CONSTANT`` ones to the zero slot 0 (they decode to their offset), ``EMPTY``
ones and nodes outside the volume's brick grid to NONE (skipped).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LfsimError
from ..store.bricking import EMPTY, STORED
from ..store.reader import BrickStore
from .octree.atlas import BrickAtlas
from .octree.spatial_index import NONE, IndexArrays, SpatialIndex, build_index, build_tree, pack_keys, unpack_keys


@dataclass
class InCoreCut:
    """A cut on the device: the NumPy index (to inspect or edit), its upload, and the atlas."""

    arrays: IndexArrays
    index: SpatialIndex | None
    atlas: BrickAtlas
    layout: object          # the store's OctreeLayout

    def upload_index(self, module) -> SpatialIndex:
        """Re-upload :attr:`arrays` (after editing them) and return the new device index."""
        lay = self.layout
        self.index = SpatialIndex.upload(self.arrays, module, brick=lay.brick, apron=lay.apron,
                                         levels=lay.levels, shape_zyx=lay.shape)
        return self.index


def full_cut_keys(layout, level: int) -> np.ndarray:
    """Packed keys of all nodes of levels ``level + 1 … top`` (the inner nodes of a full cut)."""
    if not 0 <= level < layout.levels:
        raise LfsimError(f"cut level {level} must be in 0..{layout.levels - 1}")
    keys = []
    for lv in range(level + 1, layout.levels):
        z, y, x = np.indices(layout.grid(lv)).reshape(3, -1)
        keys.append(pack_keys(np.full(len(z), lv), z, y, x))
    return np.concatenate(keys) if keys else np.zeros(0, np.uint32)


def load_cut(store: BrickStore, inner: np.ndarray, module) -> InCoreCut:
    """Upload the cut with inner nodes ``inner`` (packed keys) and all its bricks."""
    lay = store.layout
    grids = [lay.grid(lv) for lv in range(lay.levels)]
    keys, _, _ = build_tree(inner, lay.levels, grids)
    level, z, y, x = (v.astype(np.int64) for v in unpack_keys(keys))
    slots = {lv: np.full(grids[lv], NONE, np.uint32) for lv in range(lay.levels)}
    uploads = []
    for lv in np.unique(level):
        sel = level == lv
        inside = (z[sel] < grids[lv][0]) & (y[sel] < grids[lv][1]) & (x[sel] < grids[lv][2])
        idx = np.stack([z[sel][inside], y[sel][inside], x[sel][inside]], -1)
        flags = store.index[lv].flags[tuple(idx.T)]
        slots[lv][tuple(idx[flags != EMPTY].T)] = 0
        stored = idx[flags == STORED]
        first = 1 + sum(len(u[1]) for u in uploads)
        slots[lv][tuple(stored.T)] = np.arange(first, first + len(stored), dtype=np.uint32)
        uploads.append((int(lv), stored))

    atlas = BrickAtlas(max(2, 1 + sum(len(s) for _, s in uploads)), lay.padded, module)
    for lv, stored in uploads:
        for start in range(0, len(stored), 256):
            part = stored[start:start + 256]
            atlas.upload(slots[lv][tuple(part.T)], store.read_bricks(lv, part))

    def brick_of(lv, bz, by, bx):
        lv, bz, by, bx = (np.asarray(v, np.int64) for v in (lv, bz, by, bx))
        slot = np.full(len(lv), NONE, np.uint32)
        offset, scale = np.zeros(len(lv), np.float32), np.zeros(len(lv), np.float32)
        for l in np.unique(lv):
            sel = np.flatnonzero(lv == l)
            g = grids[l]
            ok = sel[(bz[sel] < g[0]) & (by[sel] < g[1]) & (bx[sel] < g[2])]
            at = (bz[ok], by[ok], bx[ok])
            slot[ok] = slots[l][at]
            offset[ok], scale[ok] = store.index[l].offset[at], store.index[l].scale[at]
        return slot, offset, scale

    arrays = build_index(inner, lay.levels, grids, brick_of)
    cut = InCoreCut(arrays, None, atlas, lay)
    cut.upload_index(module)
    return cut


def full_cut(store: BrickStore, level: int, module) -> tuple[SpatialIndex, BrickAtlas]:
    """Index and atlas of the cut whose leaves are all bricks of ``level`` (0: full resolution)."""
    cut = load_cut(store, full_cut_keys(store.layout, level), module)
    return cut.index, cut.atlas
