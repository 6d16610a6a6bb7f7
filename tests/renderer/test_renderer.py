"""The whole frame loop (working set + ray caster) on real stores, and ``lfsim render``."""

from __future__ import annotations

import subprocess
import sys

import drjit as dr
import numpy as np
import pytest

from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.octree.cut import View
from lfsim.renderer.reference import render_reference
from lfsim.renderer.renderer import VolumeRenderer
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.working_set import WorkingSetSettings
from lfsim.store.build import BuildParams, preprocess
from lfsim.volume.raw import NpySource

from .._images import assert_images_close

CAMERA = PinholeCamera(position=(0.35, 0.3, 1.5), fov_y_deg=35, width=96, height=64)


@pytest.fixture(scope="module")
def neghip_store(volumes_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("r") / "neghip.lfs"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out, BuildParams(brick=8))
    return out


def psnr(a, b):
    mse = float(np.mean((np.asarray(a, float) - np.asarray(b, float)) ** 2))
    return np.inf if mse == 0 else 10 * np.log10(1.0 / mse)


def converged(store, tf, *, culling=True, ws=WorkingSetSettings(voxels_per_pixel=4.0),
              camera=CAMERA, overlap=False):
    from lfsim import backend

    m = backend.array_module()
    with VolumeRenderer(store, tf, culling=culling, working_set=ws, module=m,
                        overlap=overlap) as r:
        frames = r.converge(camera.rays(m), [View.of_camera(camera)])
        return frames, frames[-1].output.image(camera.width, camera.height), r


def test_culling_converges_to_the_same_image_with_fewer_bricks(backend_name, neghip_store):
    tf = TransferFunction.preset("moderately_opaque")
    with_c, img_c, _ = converged(neghip_store, tf, culling=True)
    without, img_n, _ = converged(neghip_store, tf, culling=False)
    assert with_c[-1].stats.working_set_bricks <= without[-1].stats.working_set_bricks
    assert_images_close(img_c, img_n, psnr_min=40)


def test_overlapped_updates_converge_to_the_same_cut_and_image(backend_name, neghip_store):
    """The working set updated while the kernel runs (one frame older visibility) ends where the
    sequential frame loop does."""
    tf = TransferFunction.preset("moderately_opaque")
    seq, img_s, r_s = converged(neghip_store, tf)
    ovl, img_o, r_o = converged(neghip_store, tf, overlap=True)
    assert ovl[-1].stats.pending == 0 and ovl[-1].settled
    assert set(ovl[-1].timings_ms) == {"launch", "working_set", "wait", "total"}
    np.testing.assert_array_equal(np.sort(r_o.ws.cut.inner), np.sort(r_s.ws.cut.inner))
    # the same bricks, loaded in another order, sit in other atlas slots: hardware filtering
    # (CUDA textures) then rounds a little differently
    assert_images_close(img_o, img_s, atol=1e-3)


def test_converged_octree_matches_the_dense_reference(backend_name, neghip_store, real_volume):
    from lfsim import backend

    tf = TransferFunction.preset("transparent")
    frames, img, r = converged(neghip_store, tf, ws=WorkingSetSettings(voxels_per_pixel=64.0))
    assert frames[-1].stats.pending == 0
    m = backend.array_module()
    rgba, _ = render_reference(CAMERA.rays(m), np.asarray(real_volume("neghip")), r.ptf, r.geometry,
                               r.caster.settings)
    ref = np.stack([np.asarray(c) for c in (rgba.x, rgba.y, rgba.z, rgba.w)], -1)
    assert_images_close(img, ref.reshape(img.shape), psnr_min=40)


def test_tiny_cache_still_renders_coarser(backend_name, neghip_store):
    tf = TransferFunction.preset("moderately_opaque")
    tiny = WorkingSetSettings(voxels_per_pixel=4.0, cache_bytes=12 * 12 ** 3, atlas="array")
    frames, img, _ = converged(neghip_store, tf, ws=tiny)
    _, full, _ = converged(neghip_store, tf)
    assert frames[-1].stats.resident <= 11 and np.isfinite(img).all() and img[..., 3].max() > 0
    # coarser, but the same object: 17.8 dB measured (LLVM, 7 bricks resident); a blank image
    # scores 8.7, the mean colour 10.5, the full image mirrored 14.0 or shifted by 4 px 15.6
    assert 16.5 < psnr(img, full) < np.inf


def test_tf_change_takes_effect_without_recompiling(backend_name, neghip_store):
    from lfsim import backend

    m = backend.array_module()
    rays, views = CAMERA.rays(m), [View.of_camera(CAMERA)]
    with VolumeRenderer(neghip_store, TransferFunction.preset("moderately_opaque"), module=m,
                        working_set=WorkingSetSettings(voxels_per_pixel=4.0)) as r:
        frames = r.converge(rays, views)
        a = frames[-1].output.image(CAMERA.width, CAMERA.height)
        r.frame(rays, views)
        dr.kernel_history_clear()
        r.set_transfer_function(TransferFunction.preset("transparent"))
        b = r.frame(rays, views).output.image(CAMERA.width, CAMERA.height)
        compiled = [k for k in dr.kernel_history() if k.get("cache_hit") is False
                    and k.get("type") == dr.KernelType.JIT and k.get("operation_count", 0) > 200]
    assert not compiled, "a TF change recompiled the ray-casting kernel"
    assert psnr(a, b) < 30


@pytest.mark.parametrize("args, message", [
    (["--tf", "nonexistent_preset"], "preset"),
    (["--eye", "0,0,0", "--target", "0,0,0"], "target equals its position"),
    (["--fov", "nan"], "fov"),
    (["--size", "0x10"], "size"),
])
def test_render_bad_input_is_one_line_exit_2(neghip_store, tmp_path, args, message):
    r = subprocess.run([sys.executable, "-m", "lfsim.cli", "--backend", "llvm", "render",
                        str(neghip_store), "-o", str(tmp_path / "x.png"), *args],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and message in r.stderr, r.stderr
    assert not (tmp_path / "x.png").exists()


def test_render_tf_file_errors(neghip_store, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('extinction = [[0.0, 1.0], [0.5, 2.0], [0.4, 3.0]]\ncolor = [[0.0, 1, 1, 1]]\n')
    r = subprocess.run([sys.executable, "-m", "lfsim.cli", "--backend", "llvm", "render",
                        str(neghip_store), "-o", str(tmp_path / "x.png"), "--tf", str(bad)],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "increasing" in r.stderr, r.stderr
    r = subprocess.run([sys.executable, "-m", "lfsim.cli", "render", str(tmp_path), "-o",
                        str(tmp_path / "x.png")], capture_output=True, text=True)
    assert r.returncode == 2 and "not an lfsim store" in r.stderr


def test_render_writes_png_exr_and_stats(neghip_store, tmp_path):
    import json

    for name in ("a.png", "a.exr"):
        r = subprocess.run([sys.executable, "-m", "lfsim.cli", "--backend", "llvm", "render",
                            str(neghip_store), "-o", str(tmp_path / name), "--size", "64x48",
                            "--stats", str(tmp_path / "s.json")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert (tmp_path / name).stat().st_size > 0
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["frames"][-1]["bits_per_node"] == 384 and stats["frames"][-1]["pending"] == 0


def test_converged_frames_reuse_the_index_until_something_changes(backend_name, neghip_store):
    from lfsim import backend

    m = backend.array_module()
    rays, views = CAMERA.rays(m), [View.of_camera(CAMERA)]
    with VolumeRenderer(neghip_store, TransferFunction.preset("moderately_opaque"), module=m,
                        working_set=WorkingSetSettings(voxels_per_pixel=4.0)) as r:
        r.converge(rays, views)
        for _ in range(10):                             # let late coarsening settle
            if not r.frame(rays, views).stats.changed:
                break
        index = r.ws.index
        assert not r.frame(rays, views).stats.changed
        assert r.ws.index is index                      # nothing changed: no rebuild, no upload
        r.set_transfer_function(TransferFunction.preset("transparent"))
        r.frame(rays, views)
        assert r.ws.index is not index                  # new TF mask: slots may change
