"""The cut's hollow and lossy rules (:mod:`lfsim.renderer.octree.cut`) on synthetic volumes whose
answer is known: thin bright features that the 2× box filter averages below the transfer
function's threshold must be refined into, whatever the level of detail says, and the kernel must
report a hollow leaf it reaches (visibility feedback)."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.renderer.octree.cut import Cut, View, coarseness
from lfsim.renderer.octree.keys import pack_keys, unpack_keys
from lfsim.renderer.octree.spatial_index import NONE
from lfsim.renderer.rays import Footprint, VolumeGeometry
from lfsim.renderer.tf.tf_emptiness import tf_mask
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import ArraySource


# extinction 50 on values 500..1000 of the range [0, 1000], 0 below
TF = TransferFunction(extinction=((0.0, 0.0), (0.4999, 0.0), (0.5, 50.0), (1.0, 50.0)),
                      color=((0.0, 1.0, 1.0, 1.0),), name="above_half")
FAR = [View(Footprint(0.0, 0.002), (0.0, 0.0, 200.0))]     # every level fine enough
NEAR = [View(Footprint(0.0, 0.0005), (0.0, 0.0, 0.9))]     # every level too coarse


def build(tmp_path, vol: np.ndarray, name: str) -> BrickStore:
    """A store of ``vol`` (zeros and 1000s: the value range is [0, 1000])."""
    out = tmp_path / f"{name}.lfs"
    preprocess(ArraySource(vol, name=name), out,
               BuildParams(brick=8, apron=1, empty_below=100.0, workers=1, parallel="threads"),
               progress=False)
    return BrickStore(out)


@pytest.fixture(scope="module")
def line_store(tmp_path_factory):
    """A bright line (1000) of 2×2 voxels on odd coordinates in a 32³ volume of zeros, brick 8
    (levels 0, 1, 2): a level-1 voxel holding it averages 2 of 8 voxels (250), a level-2 one 16 of
    64 (250). (A one-voxel line would be missed at level 0 too: trilinear samples a voxel apart
    along a ray peak near 1000 · (1 − |dy|) · (1 − |dz|), below the threshold for most rays.)"""
    vol = np.zeros((32, 32, 32), np.float32)
    vol[13:15, 9:11, 2:30] = 1000.0
    return build(tmp_path_factory.mktemp("line"), vol, "line")


@pytest.fixture(scope="module")
def lossy_store(tmp_path_factory):
    """Level-1 brick (0, 0, 0) holds three one-voxel lines (16 voxels each, 250 after averaging)
    and a 2³ cube on even coordinates (kept whole: 1000 at level 1); brick (1, 1, 1) is a solid
    block, which averaging keeps."""
    vol = np.zeros((32, 32, 32), np.float32)
    for z, y in ((1, 1), (9, 3), (11, 13)):
        vol[z, y, 0:16] = 1000.0
    vol[4:6, 4:6, 4:6] = 1000.0
    vol[16:, 16:, 16:] = 1000.0
    return build(tmp_path_factory.mktemp("lossy"), vol, "lossy")


def run(cut, store, views, mask, frames: int, visible=None, *, read=True):
    """Step the cut ``frames`` times; the "loader" delivers every request at once (recording what
    the bricks hold when ``read``), and they stay resident. ``visible(cut)`` gives the frame's
    visibility (None: all)."""
    if not hasattr(cut, "resident"):
        cut.resident = {cut.table.root}
        if read:
            cut.record_bricks([cut.table.root],
                              store.read_bricks(store.layout.levels - 1, [[0, 0, 0]]))
    resident = cut.resident
    for _ in range(frames):
        res = cut.step(views, mask, None if visible is None else visible(cut),
                       lambda k: np.isin(k, np.array(sorted(resident), np.uint32)),
                       capacity=10 ** 6)
        for k in res.requests.tolist():
            lv, z, y, x = (int(v) for v in unpack_keys(np.uint32(k)))
            if read:
                cut.record_bricks([k], store.read_bricks(lv, [[z, y, x]]))
            resident.add(k)
    return cut


def key(level, z, y, x) -> int:
    return int(pack_keys(level, z, y, x))


def test_hollow_coarse_brick_is_refined_to_its_thin_feature(line_store):
    """Known answer: the root and the two level-1 bricks the line runs through are hollow (own
    maxima below 500, subtree occupancy reaching bin 63); seen from 200 m every level is fine
    enough, yet the cut must split the root and both bricks, down to the 4 level-0 bricks of the
    line, and no other brick (the rest is empty). Nothing reached: nothing split (culling)."""
    store = line_store
    mask = tf_mask(TF, store.value_range)
    # the premises, from the store's own arrays
    assert store.index[2].vmax[0, 0, 0] < 500 and store.index[1].vmax.max() < 500
    assert store.index[0].vmax[1, 1, :].min() == 1000.0
    geo = VolumeGeometry.centred(store.layout.shape)
    cut = Cut(store, geo)
    assert (coarseness(cut.keys, cut.table, geo, FAR)[0] < 0).all()

    hidden = run(Cut(store, geo), store, FAR, mask, 6, lambda c: np.zeros(len(c.keys), bool))
    assert len(hidden.inner) == 0, "a hollow root no ray reached was split"

    run(cut, store, FAR, mask, 6)
    assert set(cut.inner.tolist()) == {key(2, 0, 0, 0), key(1, 0, 0, 0), key(1, 0, 0, 1)}
    leaves = cut.keys[(cut.child == 0) & cut.needs]
    assert set(leaves.tolist()) == {key(0, 1, 1, x) for x in range(4)}
    assert cut.hollow[np.isin(cut.keys, cut.inner)].all()
    # the index: hollow nodes are skipped like empty ones and need no brick
    slot, _, _ = cut.brick_of(lambda k: np.ones(len(k), np.uint32), mask)(*unpack_keys(cut.keys))
    assert (slot[cut.hollow] == NONE).all() and (slot[cut.needs] == 1).all()
    assert not cut.needs[cut.hollow].any()


def test_lossy_node_stays_split_far_away(lossy_store):
    """Known answer: level-1 brick (0, 0, 0)'s own visible mass is 8 of its children's 56
    level-0 voxels (lossy); the solid brick (1, 1, 1) keeps all (ratio 1). Refined near, then
    seen from far: the solid block coarsens, the lossy brick stays split — and without the
    bricks' histograms it coarsens too."""
    store = lossy_store
    mask = tf_mask(TF, store.value_range)
    # the premises, by hand from the store's lossless levels: level-1 brick (0, 0, 0)'s own
    # visible voxels (weight 8 each) against its children's
    import zarr

    levels = zarr.open_group(str(store.path), mode="r")
    own = (levels["1"][:8, :8, :8] >= 500).sum() * 8
    kids = (levels["0"][:16, :16, :16] >= 500).sum()
    assert (own, kids) == (8, 56)
    geo = VolumeGeometry.centred(store.layout.shape)
    lossy_node, solid = key(1, 0, 0, 0), key(1, 1, 1, 1)

    cut = run(Cut(store, geo), store, NEAR, mask, 6)
    assert {lossy_node, solid} <= set(cut.inner.tolist())
    assert cut.lossy(np.array([lossy_node, solid], np.uint32), mask).tolist() == [True, False]
    run(cut, store, FAR, mask, 4)
    assert lossy_node in cut.inner and solid not in cut.inner
    assert cut.unblended()[cut.keys == lossy_node].all()  # its children drawn unblended

    blind = run(Cut(store, geo), store, NEAR, mask, 6, read=False)
    run(blind, store, FAR, mask, 4, read=False)
    assert len(blind.inner) == 0, "without histograms the level of detail decides alone"


def test_kernel_reports_the_reached_hollow_root_and_the_line_appears(m, line_store):
    """End to end with the ray caster: the first frame (visibility unknown) splits the hollow
    root into hollow and empty level-1 leaves, all drawn as nothing and all entered by rays, so
    all marked REACHED; the converged image shows the line, the same with culling as without,
    and the same as a cut refined everywhere (voxels_per_pixel 1/64)."""
    from lfsim.renderer.camera import PinholeCamera
    from lfsim.renderer.octree.visibility import REACHED
    from lfsim.renderer.octree.working_set import WorkingSetSettings
    from lfsim.renderer.renderer import VolumeRenderer

    camera = PinholeCamera(position=(0.0, 0.0, 3.0), fov_y_deg=20.0, width=48, height=32)
    rays, views = camera.rays(m), [View.of_camera(camera)]

    def converged(culling, vpp=1.0):
        ws = WorkingSetSettings(cache_bytes=8 * 2 ** 20, voxels_per_pixel=vpp)
        with VolumeRenderer(line_store, TF, working_set=ws, culling=culling, module=m) as r:
            first = r.frame(rays, views)
            r.converge(rays, views)
            last = r.frame(rays, views)
            return first, last.output.image(camera.width, camera.height)

    first, img = converged(True)
    codes = np.asarray(first.output.visibility)
    assert first.stats.nodes == 9 and codes.tolist() == [0] + [REACHED] * 8
    assert first.output.image(camera.width, camera.height)[..., 3].max() == 0
    assert img[..., 3].max() > 0.5 and (img[..., 3] > 0.5).sum() >= 10
    np.testing.assert_array_equal(converged(False)[1], img)
    fine = converged(False, 1 / 64)[1]
    np.testing.assert_allclose(img, fine, atol=1e-6)


@pytest.mark.parametrize("which", ["line", "lossy"])
def test_working_set_index_of_hollow_and_lossy_nodes(m, line_store, lossy_store, which):
    """Through the working set (bricks from the loader, their histograms taken there): the index
    against the store node by node (test_working_set.check_index: hollow nodes and lossy inner
    nodes have slot NONE, by references computed from the store's arrays and decoded bricks)."""
    from lfsim.renderer.octree.working_set import WorkingSet, WorkingSetSettings, converge

    from .test_working_set import check_index, kernel_stand_in

    store = line_store if which == "line" else lossy_store
    geo = VolumeGeometry.centred(store.layout.shape)
    with WorkingSet(store, geo, m, WorkingSetSettings(cache_bytes=8 * 2 ** 20)) as ws:
        converge(ws, NEAR, TF, kernel_stand_in(ws, m))
        check_index(ws, store, TF)
        kinds = ws.cut.hollow.sum(), ws.cut.unblended().sum()
    assert kinds[0] > 0 if which == "line" else kinds[1] > 0
