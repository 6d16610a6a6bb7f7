"""Coarse bricks' occupancy and EMPTY flag cover their descendants (FORMAT.md "Occupancy").

A 2× box filter averages thin bright features away: a coarse brick summarised from its own
(down-sampled) voxels alone would be empty under a transfer function that shows the feature, and
the renderer would never refine into it. The checks here read the stored arrays with zarr-python
(not lfsim's reader) and compare against a brute-force OR over the octree.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import zarr

from lfsim.store.bricking import EMPTY, OCCUPANCY_BINS
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.layout import OctreeLayout
from lfsim.volume.raw import ArraySource, NpySource


def level_arrays(store: Path, level: int) -> dict[str, np.ndarray]:
    """Per-brick arrays of ``level``, read with zarr-python directly."""
    root = zarr.open_group(str(store), mode="r")
    return {n: root[f"lfsim/levels/{level}/{n}"][...] for n in ("vmin", "vmax", "flags", "occupancy")}


def own_occupancy(region: np.ndarray, g0: float, g1: float) -> int:
    """Occupancy mask of a block of voxels, from the definition in FORMAT.md."""
    b = np.clip(np.floor((region.astype(np.float64) - g0) * OCCUPANCY_BINS / (g1 - g0)), 0, 63)
    return int(sum(1 << int(v) for v in np.unique(b)))


def children_or(fine: np.ndarray, parent_grid) -> np.ndarray:
    """OR of each parent's up-to-8 children ``(2i + {0,1}, ...)``, by plain loops."""
    out = np.zeros(parent_grid, np.uint64)
    for i, j, k in np.ndindex(*parent_grid):
        kids = fine[2 * i:2 * i + 2, 2 * j:2 * j + 2, 2 * k:2 * k + 2]
        out[i, j, k] = np.bitwise_or.reduce(kids.ravel(), initial=np.uint64(0))
    return out


def test_thin_bright_line_reaches_the_root(tmp_path):
    """One bright voxel line in a dark 64³ volume (brick 8: 4 levels): every ancestor of the line's
    bricks has the line's bin, and none of them is EMPTY (empty_below 100), although the line averages to 1/4 of
    its value per level."""
    vol = np.zeros((64, 64, 64), np.float32)
    vol[37, 21, 3:60] = 1000.0
    out = tmp_path / "line.zarr"
    preprocess(ArraySource(vol, name="line"), out,
               BuildParams(brick=8, apron=1, empty_below=100.0, workers=1, parallel="threads"),
               progress=False)
    lay = OctreeLayout(vol.shape, 8, 1)
    assert lay.levels == 4
    top = 1 << (OCCUPANCY_BINS - 1)          # 1000 is the global max: bin 63
    for level in range(lay.levels):
        a = level_arrays(out, level)
        z, y = 37 >> level, 21 >> level
        for x in range(3 >> level, (59 >> level) + 1):
            i, j, k = z // 8, y // 8, x // 8
            assert int(a["occupancy"][i, j, k]) & top, (level, (i, j, k))
            assert a["flags"][i, j, k] != EMPTY, (level, (i, j, k))
        if level >= 2:   # the old masks: the own voxels are at most 1000/16 here, far from bin 63
            assert a["vmax"].max() < 1000.0 * 0.5
    root = level_arrays(out, lay.levels - 1)
    assert int(root["occupancy"][0, 0, 0]) & top and root["flags"][0, 0, 0] != EMPTY


@pytest.fixture(scope="module")
def stent_store(volumes_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("stent") / "stent.zarr"
    src = NpySource(volumes_dir / "stent_ct" / "stent_ct.npy")
    preprocess(src, out, BuildParams(workers=2, parallel="threads"), progress=False)
    return out, src


def test_coarse_occupancy_is_or_of_children_and_own(stent_store):
    """Level ≥ 1: occupancy == own voxels' mask (brick with apron, from the lossless pyramid) OR
    the children's stored masks; level 0: the own mask only."""
    out, src = stent_store
    root = zarr.open_group(str(out), mode="r")
    lay = OctreeLayout(tuple(src.shape), 32, 2)
    g0, g1 = (float(v) for v in root["lfsim"].attrs["lfsim"]["manifest"]["value_range"])
    prev = None
    for level in range(lay.levels):
        occ = level_arrays(out, level)["occupancy"]
        vox = root[str(level)][...]
        B, a = lay.brick, lay.apron
        padded = np.pad(vox, [(a, a + B)] * 3, mode="edge")
        own = np.zeros(occ.shape, np.uint64)
        for i, j, k in np.ndindex(*occ.shape):
            own[i, j, k] = own_occupancy(padded[i * B:(i + 1) * B + 2 * a, j * B:(j + 1) * B + 2 * a,
                                                k * B:(k + 1) * B + 2 * a], g0, g1)
        want = own if prev is None else own | children_or(prev, occ.shape)
        np.testing.assert_array_equal(occ, want, err_msg=f"level {level}")
        prev = occ
    assert (own != want).any(), "the children add no bin anywhere: the test shows nothing"


def test_stent_root_is_not_tf_empty_under_ct_bone(stent_store):
    """stent_ct under ct_bone (bone from u = 0.33, ~660 of 2000): every level has a brick that is
    non-empty under the transfer function, so the cut can refine from the root down to the
    stent. Format 3 called the root empty (its own values reach only ~400) and rendered nothing."""
    from lfsim.renderer.tf.tf_emptiness import tf_empty, tf_mask
    from lfsim.renderer.tf.transfer_function import TransferFunction

    out, _ = stent_store
    root = zarr.open_group(str(out), mode="r")
    value_range = root["lfsim"].attrs["lfsim"]["manifest"]["value_range"]
    mask = tf_mask(TransferFunction.preset("ct_bone"), value_range)
    levels = root["lfsim"].attrs["lfsim"]["manifest"]["layout"]["levels"]
    top = level_arrays(out, levels - 1)
    assert top["vmax"].max() < 0.33 * 2000, "the root's own voxels show bone: the test shows nothing"
    for level in range(levels):
        a = level_arrays(out, level)
        assert not tf_empty(a["occupancy"], a["flags"], mask).all(), f"level {level} all TF-empty"


def stent_reference_alpha(store_path, src, width: int, height: int) -> np.ndarray:
    """Alpha of the dense reference ray caster (no octree, no level of detail: every sample from
    the lossless level-0 voxels) for ``lfsim render``'s default camera and placement, ct_bone."""
    from lfsim import backend
    from lfsim.renderer.camera import PinholeCamera, oriented, view_rotation
    from lfsim.renderer.kernel.raycaster import RenderSettings
    from lfsim.renderer.rays import VolumeGeometry
    from lfsim.renderer.reference import render_reference
    from lfsim.renderer.tf.preintegration import PreintegratedTF
    from lfsim.renderer.tf.transfer_function import TransferFunction
    from lfsim.store.reader import BrickStore

    store = BrickStore(store_path)
    source = store.manifest["source"]
    geometry = oriented(VolumeGeometry.centred(store.layout.shape, source["spacing_xyz"], 1.0),
                        view_rotation(source.get("orientation"), source.get("space")))
    m = backend.array_module()
    camera = PinholeCamera(position=(0.0, 0.0, 2.2), fov_y_deg=30.0, width=width, height=height)
    tf = PreintegratedTF.bind(TransferFunction.preset("ct_bone"), value_range=store.value_range)
    rgba, _ = render_reference(camera.rays(m), np.load(src.path).astype(np.float32), tf, geometry,
                               RenderSettings())
    return np.asarray(rgba.w, np.float32).reshape(height, width)


def test_stent_ct_bone_is_not_blank(stent_store, tmp_path):
    """End to end: stent_ct under ct_bone shows the stent where the dense level-0 reference does.

    Format 3 rendered nothing (the root was TF-empty). With format 4 the root is TF-non-empty, but
    its own averaged voxels are transparent (hollow) and the level-2 ones keep 0.44 of the wire's
    visible mass (lossy): the cut must refine past the level of detail (octree/cut.py) and the
    kernel must report the hollow root as reached (visibility.py), or the image stays blank."""
    out, src = stent_store
    exr = tmp_path / "stent.exr"
    run = subprocess.run([str(Path(sys.executable).with_name("lfsim")), "render", str(out), "-o",
                          str(exr), "--size", "64x48", "--tf", "ct_bone", "-q"],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    import OpenEXR

    with OpenEXR.File(str(exr)) as f:
        alpha = np.asarray(f.channels()["RGBA"].pixels)[..., 3]
    ref = stent_reference_alpha(out, src, 64, 48)
    stent = ref > 0.5
    # measured LLVM: the reference has 39 such pixels, the converged cut 22 of them (the wire is
    # drawn from level-1 data: the kernel's level of detail blends level-0 leaves to their
    # parents at 64x48) and 35 at alpha > 0.05; the blank image of format 3 and of the renderer
    # before the hollow/lossy rules has none
    assert stent.sum() > 20, "the reference shows no stent: the test shows nothing"
    assert (alpha[stent] > 0.5).mean() > 0.4, "the stent's pixels are missing"
    assert (alpha[stent] > 0.05).mean() > 0.75
    assert ((alpha > 0.5) & (ref < 0.05)).sum() <= 2, "opaque pixels where the reference has none"
