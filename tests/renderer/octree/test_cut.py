"""The cut: transfer-function emptiness, level of detail, tree layout, refinement and coarsening
rules, requests, multi-view union — on real stores with synthetic visibility."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.octree.cut import (Cut, NodeTable, View, children_of, coarseness, find_keys, layout_tree,
                                parent_of)
from lfsim.renderer.rays import Footprint, VolumeGeometry
from lfsim.renderer.octree.spatial_index import IndexArrays, build_tree, pack_keys, unpack_keys
from lfsim.renderer.tf.tf_emptiness import tf_empty, tf_mask
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.visibility import PullUp
from lfsim.store.bricking import EMPTY, OCCUPANCY_BINS, STORED



def band_tf(lo: float, hi: float, tau: float = 50.0) -> TransferFunction:
    """Extinction ``tau`` on ``u`` in ``[lo, hi]`` (steep ramps just outside), 0 elsewhere."""
    pts = [(0.0, 0.0), (max(lo - 1e-4, 1e-5), 0.0), (lo, tau), (hi, tau), (min(hi + 1e-4, 1 - 1e-5), 0.0),
           (1.0, 0.0)]
    return TransferFunction(extinction=tuple(pts), color=((0.0, 1.0, 1.0, 1.0),))


# -- transfer-function emptiness ------------------------------------------------------------------
def mask_reference(tf, store_range, tf_range, margin, samples=20001):
    """Dense sampling of τ over every widened bin (control points included)."""
    g0, g1 = store_range
    w = (g1 - g0) / OCCUPANCY_BINS
    bits = 0
    for b in range(OCCUPANCY_BINS):
        a = g0 + (b - margin) * w if b else g0 - 10 * (g1 - g0)
        c = g0 + (b + 1 + margin) * w if b < OCCUPANCY_BINS - 1 else g1 + 10 * (g1 - g0)
        s = np.linspace(a, c, samples)
        u = (s - tf_range[0]) / (tf_range[1] - tf_range[0])
        u = np.concatenate([u, [p[0] for p in tf.extinction if a <= tf_range[0] + p[0] * (tf_range[1] - tf_range[0]) <= c]])
        if (tf.evaluate("extinction", u) > 0).any():
            bits |= 1 << b
    return bits


@pytest.mark.parametrize("name", TransferFunction.presets())
def test_tf_mask_matches_dense_sampling(name):
    tf = TransferFunction.preset(name)
    for tf_range, margin in [((0.0, 255.0), 0.0), ((0.0, 255.0), 0.25), ((40.0, 180.0), 0.25)]:
        assert tf_mask(tf, (0.0, 255.0), tf_range, margin=margin) == \
            mask_reference(tf, (0.0, 255.0), tf_range, margin), (name, tf_range, margin)


def test_tf_mask_partial_bins():
    # u in [10.3, 10.6] / 64: inside bin 10 only; its neighbours only through the margin
    tf = band_tf(10.3 / 64, 10.6 / 64)
    assert tf_mask(tf, (0.0, 1.0), margin=0.0) == 1 << 10
    assert tf_mask(band_tf(10.9 / 64, 10.95 / 64), (0.0, 1.0), margin=0.25) == (1 << 10) | (1 << 11)
    # τ = 0 up to u = 0.05 = 3.2 bins: bins 0, 1 empty, bin 2 only through the margin
    transparent = TransferFunction.preset("transparent")
    assert tf_mask(transparent, (0.0, 1.0)) == 2 ** 64 - 1 - 0b11
    assert tf_mask(transparent, (0.0, 1.0), margin=0.0) == 2 ** 64 - 1 - 0b111
    with pytest.raises(LfsimError, match="margin"):
        tf_mask(tf, (0.0, 1.0), margin=1.5)


@pytest.mark.parametrize("tf_name", ["ct_bone", "mri_brain"])
def test_tf_empty_vs_brick_voxels(neghip_store, ironprot_store, tf_name):
    """Brute force on every brick's decoded voxels (neghip and ironprot are lossless 8-bit): a
    brick with a voxel where τ > 0 is never TF-empty, and TF-empty is exactly "no voxel in a bin
    where the TF is non-zero" on level 0 (a superset on coarser levels)."""
    tf = TransferFunction.preset(tf_name)
    for store in (neghip_store, ironprot_store):
        lo, hi = store.value_range
        mask = tf_mask(tf, store.value_range, margin=0.0)
        for level in range(store.layout.levels):
            lv = store.index[level]
            idx = np.argwhere(lv.flags != EMPTY)
            values = store.decode(level, idx, store.read_bricks(level, idx)).reshape(len(idx), -1)
            hit = (tf.evaluate("extinction", (values - lo) / (hi - lo)) > 0).any(axis=1)
            bins = np.clip(((values - lo) * (OCCUPANCY_BINS / (hi - lo))).astype(int), 0, 63)
            in_mask = np.array([any(mask >> int(b) & 1 for b in np.unique(row)) for row in bins])
            empty = tf_empty(lv.occupancy[tuple(idx.T)], lv.flags[tuple(idx.T)], mask)
            assert not (hit & empty).any(), "a brick with visible voxels was called TF-empty"
            if level == 0:  # coarser masks also hold their children's bins (FORMAT.md, format 4)
                np.testing.assert_array_equal(empty, ~in_mask)
            assert not (empty & in_mask).any()
            assert tf_empty(lv.occupancy, lv.flags, mask)[lv.flags == EMPTY].all()


# -- level of detail -------------------------------------------------------------------------------
def coarseness_reference(key, shape_zyx, brick: int, geo, views, voxels_per_pixel: float):
    """How many levels too coarse one node is (``c``) and its distance (``d``), per node from the
    definitions: the footprint ``s0 + slope · depth`` at the box's point nearest the eye (``'ray'``,
    axis-aligned geometry) or nearest the screen plane (``'screen'``), the most demanding view,
    ``c = log2(2^L · voxel_size / (footprint / voxels_per_pixel))``."""
    lv, z, y, x = (int(v) for v in unpack_keys(np.uint32(key)))
    n = brick << lv
    lo = np.array([x, y, z]) * n
    hi = np.minimum(lo + n, shape_zyx[::-1])
    v2w, w2v = geo.voxel_to_world, geo.world_to_voxel
    zs = [v2w[2, 2] * v + v2w[2, 3] for v in (lo[2], hi[2])]
    zd = 0.0 if zs[0] <= 0 <= zs[1] else min(abs(zs[0]), abs(zs[1]))
    c, d = -np.inf, np.inf
    for view in views:
        fp = view.footprint
        if fp.depth == "ray":
            eye = np.asarray(view.origin, float)
            q = np.clip(w2v[:3, :3] @ eye + w2v[:3, 3], lo, hi)     # nearest point of the box
            depth = np.linalg.norm(v2w[:3, :3] @ q + v2w[:3, 3] - eye)
        else:
            depth = zd
        need = (fp.s0 + fp.slope * depth) / voxels_per_pixel
        c = max(c, np.log2(2 ** lv * geo.voxel_size / need) if need > 0 else np.inf)
        d = min(d, depth)
    return c, d


def test_coarseness_against_reference(neghip_store):
    table = NodeTable(neghip_store)
    geo = VolumeGeometry.centred(neghip_store.layout.shape, (1.0, 1.2, 0.8), 0.5)
    rng = np.random.default_rng(3)
    level = rng.integers(0, table.levels, 200)
    g = table.grid_arr[level]
    keys = pack_keys(level, *(rng.integers(0, g[:, i]) for i in range(3)))
    eye = np.array([0.1, -0.2, 0.9])
    views = [View(Footprint(0.0, 0.002), tuple(eye)), View(Footprint(0.001, 0.004, "screen"))]
    c, d = coarseness(keys, table, geo, views, voxels_per_pixel=2.0)
    for k, ck, dk in zip(keys, c, d):
        ref, dist = coarseness_reference(k, neghip_store.layout.shape, neghip_store.layout.brick,
                                         geo, views, 2.0)
        assert ck == pytest.approx(ref, rel=1e-9, abs=1e-9)
        assert dk == pytest.approx(dist, abs=1e-12)


def test_view_validation():
    with pytest.raises(LfsimError, match="eye position"):
        View(Footprint(0.0, 0.001, "ray"))
    View(Footprint(0.001, 0.001, "screen"))


# -- tree layout -----------------------------------------------------------------------------------
def random_cut(table, rng, p=0.5):
    inner, frontier = [], [table.root]
    while frontier:
        nxt = []
        for k in frontier:
            lv = int(unpack_keys(np.uint32(k))[0])
            if lv > 0 and table.flat(np.array([k], np.uint32))[1][0] and (k == table.root or rng.random() < p):
                inner.append(k)
                nxt += children_of(np.array([k], np.uint32)).ravel().tolist()
        frontier = nxt
    return np.array(inner, np.uint32)


def test_layout_tree_matches_build_tree(neghip_store):
    table = NodeTable(neghip_store)
    rng = np.random.default_rng(0)
    for p in (0.0, 0.3, 0.7, 1.0):
        inner = random_cut(table, rng, p)
        for a, b in zip(layout_tree(inner, table), build_tree(inner, table.levels, table.grids)):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(LfsimError, match="not a tree"):
        layout_tree(children_of(np.array([table.root], np.uint32))[0, :1], table)


# -- refinement ------------------------------------------------------------------------------------
def setup_cut(store, **kw):
    geo = VolumeGeometry.centred(store.layout.shape)
    return Cut(store, geo, **kw), geo


def leaf_visibility(cut, rule) -> np.ndarray:
    """Synthetic kernel output: leaves marked by ``rule(lo, hi)`` (voxel boxes), pulled up."""
    arrays = IndexArrays(child=cut.child, parent=cut.parent, neighbour=None, key=cut.keys,
                         slot=None, offset=None, scale=None)
    lo, hi = cut.table.box_voxels(cut.keys)
    marks = (cut.child == 0) & rule(lo, hi)
    return PullUp(arrays)(marks.astype(np.uint8))


def own_bins_reference(store, level: int, at) -> set[int]:
    """The occupancy bins between a brick's own vmin and vmax (FORMAT.md's bin formula)."""
    r0, r1 = store.value_range
    li = store.index[level]
    lo, hi = (min(63, max(0, int(np.floor((float(v[at]) - r0) * 64 / (r1 - r0)))))
              for v in (li.vmin, li.vmax))
    return set(range(lo, hi + 1))


def hollow_reference(store, key: int, mask: int) -> bool:
    """Not TF-empty by its (subtree) occupancy, but no bin of its own range is in ``mask``."""
    lv, z, y, x = (int(v) for v in unpack_keys(np.uint32(key)))
    li = store.index[lv]
    return li.flags[z, y, x] != EMPTY and int(li.occupancy[z, y, x]) & mask != 0 and \
        not any(mask >> b & 1 for b in own_bins_reference(store, lv, (z, y, x)))


def child_needs_data(table, key: int, mask: int, store=None) -> bool:
    """A node needs its brick iff it lies inside its level's grid, is STORED, some occupancy
    bin of it is one the transfer function needs (``mask``), from the store's own index, and
    it is not hollow (``store`` given)."""
    lv, z, y, x = (int(v) for v in unpack_keys(np.uint32(key)))
    g = table.grids[lv]
    if not (z < g[0] and y < g[1] and x < g[2]):
        return False
    flat = table.base[lv] + (z * g[1] + y) * g[2] + x
    return table.flags[flat] == STORED and int(table.occupancy[flat]) & mask != 0 and \
        (store is None or not hollow_reference(store, key, mask))


def expected_splits(cut, views, mask, visible, resident, store):
    """Per-node reference of the refinement rule on the current tree (no brick histograms:
    the lossy rule does not act; a hollow leaf is at least one level too coarse)."""
    out = set()
    inner = set(cut.inner.tolist())
    for n, k in enumerate(cut.keys.tolist()):
        lv, z, y, x = (int(v) for v in unpack_keys(np.uint32(k)))
        if k in inner or lv == 0 or not visible[n]:
            continue
        lvl = cut.table
        if not (z < lvl.grids[lv][0] and y < lvl.grids[lv][1] and x < lvl.grids[lv][2]):
            continue                                    # outside the volume: an empty leaf
        flat = lvl.base[lv] + (z * lvl.grids[lv][1] + y) * lvl.grids[lv][2] + x
        if lvl.flags[flat] == EMPTY or int(lvl.occupancy[flat]) & mask == 0:
            continue
        c, _ = coarseness_reference(k, lvl.shape_zyx, lvl.brick, cut.geometry, views,
                                    cut.voxels_per_pixel)
        if c <= 0 and not hollow_reference(store, k, mask):
            continue
        kids = children_of(np.array([k], np.uint32))[0]
        needs = np.array([child_needs_data(lvl, int(kk), mask, store) for kk in kids])
        if resident(kids)[needs].all():
            out.add(k)
    return out


def test_refines_only_visible_too_coarse_non_empty(neghip_store):
    cut, geo = setup_cut(neghip_store, voxels_per_pixel=0.5)
    tf = TransferFunction.preset("mri_brain")
    mask = tf_mask(tf, neghip_store.value_range)
    views = [View(Footprint(0.0, 2 * np.tan(np.radians(15)) / 96), (0.0, 0.0, 1.2))]
    everything = lambda keys: np.ones(len(keys), bool)               # noqa: E731
    visible_half = lambda lo, hi: lo[:, 0] < 30                       # noqa: E731
    splits = 0
    for _frame in range(6):
        vis = leaf_visibility(cut, visible_half)
        want = expected_splits(cut, views, mask, vis, everything, neghip_store)
        before = set(cut.inner.tolist())
        res = cut.step(views, mask, vis, everything, capacity=10 ** 6)
        assert set(cut.inner.tolist()) - before == want
        assert res.coarsened == 0 and len(res.requests) == 0
        splits += res.split
    assert splits > 10
    lo, _ = cut.table.box_voxels(cut.inner)
    assert (lo[:, 0] < 30).all(), "an invisible node was refined"
    c, _ = coarseness(cut.inner, cut.table, geo, views, voxels_per_pixel=0.5)
    assert (c > 0).all()


def test_waits_for_children_and_requests_only_visible(ironprot_store):
    store = ironprot_store
    cut, _ = setup_cut(store)
    mask = tf_mask(TransferFunction.preset("moderately_opaque"), store.value_range)
    views = [View(Footprint(0.0, 0.001), (0.3, 0.1, 1.0))]
    resident = {cut.table.root}
    is_res = lambda keys: np.isin(keys, np.array(sorted(resident), np.uint32))   # noqa: E731
    requested_total = 0
    for _frame in range(12):
        vis = leaf_visibility(cut, lambda lo, hi: hi[:, 1] > 16)    # y < 16 occluded
        leaves = cut.keys[cut.child == 0]
        visible_leaves = set(leaves[vis[cut.child == 0]].tolist())
        before = set(cut.inner.tolist())
        res = cut.step(views, mask, vis, is_res, capacity=10 ** 6)
        for k in set(cut.inner.tolist()) - before:                 # split only with all kids there
            kids = children_of(np.array([k], np.uint32))[0]
            assert is_res(kids[cut.needs_data(kids, mask)[0]]).all()
        if len(res.requests):
            assert set(parent_of(res.requests).tolist()) <= visible_leaves
            needs = cut.needs_data(res.requests, mask)[0]
            assert needs.all() and not is_res(res.requests).any()
            assert len(np.unique(res.requests)) == len(res.requests)
            assert (np.diff(res.priority) <= 0).all()
        requested_total += len(res.requests)
        resident.update(res.requests.tolist())                     # the loader delivers them
    assert requested_total > 20 and len(cut.inner) > 9
    _, hi = cut.table.box_voxels(cut.inner)
    assert (hi[:, 1] > 16).all(), "an occluded node was refined"


def test_request_budget_and_tiny_capacity(neghip_store):
    cut, _ = setup_cut(neghip_store)
    mask = tf_mask(TransferFunction.preset("transparent"), neghip_store.value_range)
    views = [View(Footprint(0.0, 0.0005), (0.0, 0.0, 1.0))]
    resident = {cut.table.root}
    is_res = lambda keys: np.isin(keys, np.array(sorted(resident), np.uint32))   # noqa: E731
    for _ in range(10):
        res = cut.step(views, mask, None, is_res, capacity=12)
        needed = int(cut.needs_data(cut.keys, mask)[0].sum())
        assert needed + len(res.requests) + len(res.keep) <= 12
        resident.update(res.requests.tolist())
        layout_tree(cut.inner, cut.table)                          # still a tree


def test_multi_view_cut_contains_each_single_view_cut(neghip_store):
    mask = tf_mask(TransferFunction.preset("mri_head"), neghip_store.value_range)
    a = View(Footprint(0.0, 0.03), (0.8, 0.0, 0.8))
    b = View(Footprint(0.0, 0.03), (-0.8, 0.2, 0.6))
    s = View(Footprint(0.02, 0.1, "screen"))

    def converged(views):
        cut, _ = setup_cut(neghip_store)
        for _ in range(8):
            cut.step(views, mask, None, lambda k: np.ones(len(k), bool), capacity=10 ** 6)
        return set(cut.inner.tolist())

    ca, cb, cs, cab = converged([a]), converged([b]), converged([s]), converged([a, b, s])
    assert ca | cb | cs <= cab
    assert ca != cb and len(cab) > max(len(ca), len(cb))


def test_coarsens_unneeded_nodes(neghip_store):
    cut, _ = setup_cut(neghip_store, invisible_frames=2)
    mask = tf_mask(TransferFunction.preset("transparent"), neghip_store.value_range)
    near = [View(Footprint(0.0, 0.002), (0.0, 0.0, 0.8))]
    far = [View(Footprint(0.0, 0.002), (0.0, 0.0, 60.0))]
    everything = lambda k: np.ones(len(k), bool)                   # noqa: E731
    for _ in range(6):
        cut.step(near, mask, None, everything, capacity=10 ** 6)
    n_near = len(cut.inner)
    res = cut.step(far, mask, None, everything, capacity=10 ** 6)   # too fine now
    assert res.coarsened > 0 and res.split == 0 and len(cut.inner) < n_near
    for _ in range(6):
        cut.step(far, mask, None, everything, capacity=10 ** 6)
    c, _ = coarseness(cut.inner, cut.table, cut.geometry, far)
    assert (c > 0).all()

    for _ in range(6):
        cut.step(near, mask, None, everything, capacity=10 ** 6)
    n = len(cut.inner)
    nothing = lambda lo, hi: np.zeros(len(lo), bool)               # noqa: E731
    for _ in range(4):                       # invisible, but the cache has room: kept (no thrash)
        cut.step(near, mask, leaf_visibility(cut, nothing), everything, capacity=10 ** 6)
    assert len(cut.inner) == n
    tight = int(cut.needs.sum()) + 2         # under cache pressure: coarsened after 2 frames
    sizes = []
    for _ in range(4):
        sizes.append(len(cut.inner))
        cut.step(near, mask, leaf_visibility(cut, nothing), everything, capacity=tight)
    assert sizes[-1] < n


# -- memoised steps ------------------------------------------------------------------------------
def test_children_and_parents_bitwise_match_pack_unpack():
    rng = np.random.default_rng(5)
    keys = np.concatenate([rng.integers(0, 2 ** 32, 20000, dtype=np.uint64).astype(np.uint32),
                           np.array([0, 2 ** 32 - 1], np.uint32)])
    level, z, y, x = unpack_keys(keys)
    o = np.arange(8, dtype=np.uint32)
    np.testing.assert_array_equal(children_of(keys), pack_keys(
        level[:, None] - 1, 2 * z[:, None] + (o >> 2), 2 * y[:, None] + ((o >> 1) & 1),
        2 * x[:, None] + (o & 1)))
    np.testing.assert_array_equal(parent_of(keys), pack_keys(level + 1, z >> 1, y >> 1, x >> 1))


def fresh_copy(cut: Cut, store, geometry) -> Cut:
    """A new cut in the state of ``cut`` (inner nodes, frame, last-seen frames) for ``geometry``,
    nothing derived from its tree kept."""
    new = Cut(store, geometry, voxels_per_pixel=cut.voxels_per_pixel,
              invisible_frames=cut.invisible_frames)
    new.inner, new.frame = cut.inner.copy(), cut.frame
    new._build()
    new._seen = cut._seen.copy()
    return new


def test_memoised_steps_match_a_full_recompute(neghip_store):
    """A cut that reuses its layout and per-tree data while they hold, against a fresh cut in the
    same state every frame, on the same inputs: visibility, views, geometry, TF mask, residency
    (deliveries and evictions), cache pressure."""
    fast, _ = setup_cut(neghip_store, invisible_frames=2)
    slow = fast                                     # then a fresh copy of itself every frame
    masks = [tf_mask(TransferFunction.preset(n), neghip_store.value_range)
             for n in ("transparent", "mri_brain")]
    rng = np.random.default_rng(2)
    resident, totals, unchanged = {fast.table.root}, np.zeros(3, int), 0
    for frame in range(60):
        eye = (0.1 + 0.02 * (frame // 5), 0.0, 60.0 if 22 <= frame < 26 else 0.8)   # far: coarsen
        views = [View(Footprint(0.0, 0.002), eye)]
        if frame % 10 >= 7:
            views.append(View(Footprint(0.004, 0.02, "screen")))
        mask = masks[1] if 32 <= frame < 38 else masks[0]            # TF change: holes
        if frame == 46:                                             # views as in frame 45
            fast.geometry = VolumeGeometry.centred(neghip_store.layout.shape, (1.0, 1.0, 1.5), 0.05)
        if frame % 8 < 3:
            vis = None
        else:                                    # the same marks for both, changing every 4th
            hide = 48 <= frame < 54                                  # hidden, under pressure
            marks = np.random.default_rng(frame // 4).random(len(fast.keys)) < (0 if hide else 0.7)
            vis = leaf_visibility(fast, lambda lo, hi: marks)   # noqa: B023 (called now)
        if frame in (12, 56):                                        # evictions: holes
            resident -= set(rng.choice(sorted(resident - {fast.table.root}), 10).tolist())
        capacity = int(fast.needs.sum()) + 4 if 48 <= frame < 54 else 10 ** 6
        is_res = lambda keys: np.isin(keys, np.array(sorted(resident), np.uint32))   # noqa: E731, B023
        slow = fresh_copy(slow, neghip_store, fast.geometry)         # nothing memoised
        a = fast.step(views, mask, vis, is_res, capacity=capacity)
        b = slow.step(views, mask, vis, is_res, capacity=capacity)
        for name in ("keys", "child", "parent", "inner", "needs", "empty"):
            np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name), err_msg=name)
        for name in ("split", "coarsened", "holes", "requests", "priority", "keep", "visible"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        for got, want in zip((fast.needs, fast.empty), fast.needs_data(fast.keys, mask)):
            np.testing.assert_array_equal(got, want)                 # carried over by key
        totals += [a.split, a.coarsened, a.holes]
        unchanged += not a.changed
        resident.update(a.requests[rng.random(len(a.requests)) < 0.7].tolist())
    assert (totals > 0).all() and unchanged > 5, (totals, unchanged)


def test_find_keys_is_a_lookup_by_key():
    rng = np.random.default_rng(5)
    keys = rng.choice(1 << 20, 300, replace=False).astype(np.uint32)
    wanted = np.concatenate([keys[rng.integers(0, 300, 50)],
                             rng.choice(1 << 20, 50).astype(np.uint32)])
    at, found = find_keys(keys, wanted)
    where = {int(k): i for i, k in enumerate(keys)}
    assert found.tolist() == [int(k) in where for k in wanted]
    assert at[found].tolist() == [where[int(k)] for k in wanted[found]]
    assert (at[~found] == 0).all()
    assert find_keys(keys[:0], wanted)[1].sum() == 0
