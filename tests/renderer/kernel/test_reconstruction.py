"""Quincunx frame reconstruction (SPEC §5): the lattice, the Dr.Jit kernel against the per-pixel
NumPy oracle, exact convergence of a static view, the ΔQ threshold, and the ray caster on
sub-frame rays."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.octree.cut import View
from lfsim.renderer.kernel.reconstruction import (
    OFFSETS,
    Lattice,
    QuincunxReconstructor,
    ReconstructionSettings,
    reconstruct_reference,
)
from lfsim.renderer.renderer import VolumeRenderer
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.working_set import WorkingSetSettings


def to_dr(m, a):
    a = np.asarray(a, np.float32).reshape(-1, 4)
    return m.Array4f(*(m.Float(np.ascontiguousarray(a[:, c])) for c in range(4)))


def to_np(v, shape):
    return np.stack([np.asarray(v[c], np.float32) for c in range(4)], -1).reshape(*shape, 4)


def sub_frame(lattice, k, full):
    """Sub-frame k of a (count, H, W, 4) image, as (count, h_k, w_k, 4)."""
    wk, hk = lattice.shape(k)
    return full.reshape(-1, 4)[lattice.pixels_numpy(k)].reshape(lattice.count, hk, wk, 4)


@pytest.mark.parametrize("w, h, count", [(6, 4, 1), (7, 5, 2), (2, 2, 1)])
def test_lattice_partitions_the_image(w, h, count):
    la = Lattice(w, h, count)
    masks = [la.mask_numpy(k) for k in range(4)]
    assert (sum(mk.astype(int) for mk in masks) == 1).all()            # each pixel exactly once
    for k, (ox, oy) in enumerate(OFFSETS):
        _, y, x = np.nonzero(masks[k])
        assert ((x % 2 == ox) & (y % 2 == oy)).all()
        wk, hk = la.shape(k)
        px = la.pixels_numpy(k)
        assert len(px) == wk * hk * count and (np.diff(px) > 0).all()   # row-major lanes
    # sub-frames 0 and 1 form a checkerboard
    assert ((masks[0] | masks[1])[0] == ((np.add.outer(np.arange(h), np.arange(w)) % 2) == 0)).all()


def test_lattice_rejects_images_without_neighbours():
    with pytest.raises(LfsimError, match="width"):
        Lattice(1, 4)
    with pytest.raises(LfsimError, match="sub-frame"):
        Lattice(4, 4).shape(4)


@pytest.mark.parametrize("w, h, count", [(8, 6, 1), (7, 5, 2)])
def test_kernel_matches_the_oracle_through_motion(m, w, h, count):
    """Static frames, a jump, and partial change: every displayed frame equals the loops'."""
    rng = np.random.default_rng(3)
    la = Lattice(w, h, count)
    rec = QuincunxReconstructor(la, ReconstructionSettings(0.05, 0.4), module=m)
    full = rng.random((count, h, w, 4)).astype(np.float32)
    samples, rendered = np.zeros_like(full), set()
    for t in range(11):
        if t == 5:
            full = np.clip(full + 0.6 * rng.random(full.shape) - 0.3, 0, 1).astype(np.float32)
        if t == 8:                         # small changes in the threshold's ramp
            full = (full + 0.1 * rng.random(full.shape)).astype(np.float32)
        k = t % 4
        fresh = sub_frame(la, k, full)
        got = to_np(rec.step(k, to_dr(m, fresh)), (count, h, w))
        ref, samples = reconstruct_reference(k, fresh, samples, rendered, rec.settings)
        rendered.add(k)
        np.testing.assert_allclose(got, ref, atol=2e-6, err_msg=f"frame {t}")
        np.testing.assert_array_equal(to_np(rec.samples, (count, h, w)), samples)


def test_static_view_converges_exactly_in_four_frames(m):
    rng = np.random.default_rng(0)
    la = Lattice(10, 6)
    full = rng.random((1, 6, 10, 4)).astype(np.float32)
    rec = QuincunxReconstructor(la, module=m)
    errors = []
    for t in range(8):
        got = to_np(rec.step(t % 4, to_dr(m, sub_frame(la, t % 4, full))), (1, 6, 10))
        errors.append(float(np.abs(got - full).max()))
    assert min(errors[:3]) > 0.1                      # before every sub-frame was seen
    assert errors[3:] == [0.0] * 5                    # bit-identical from frame 3 on


def test_static_area_keeps_temporal_data_changed_area_goes_spatial(m):
    """After convergence, change the left half of the image by more than Δh: its missing pixels
    take the spatial average of fresh neighbours; the right half keeps every buffered sample."""
    rng = np.random.default_rng(1)
    la = Lattice(16, 8)
    settings = ReconstructionSettings(0.02, 0.1)
    full = rng.random((1, 8, 16, 4)).astype(np.float32)
    rec = QuincunxReconstructor(la, settings, module=m)
    for t in range(4):
        rec.step(t % 4, to_dr(m, sub_frame(la, t % 4, full)))
    moved = full.copy()
    moved[..., :8, :] = 1.0 - moved[..., :8, :]           # every channel changes by |1 − 2v|
    got = to_np(rec.step(0, to_dr(m, sub_frame(la, 0, moved))), (1, 8, 16))[0]
    np.testing.assert_array_equal(got[:, 10:], full[0, :, 10:])    # away from the change
    # a diagonal pixel well inside the changed half: the average of an opposite diagonal pair
    y, x = 3, 3
    a, c = moved[0, y - 1, x - 1], moved[0, y + 1, x + 1]
    b, d = moved[0, y - 1, x + 1], moved[0, y + 1, x - 1]
    change = max(np.abs(moved[0, yy, xx] - full[0, yy, xx]).max()
                 for yy, xx in ((y - 1, x - 1), (y + 1, x + 1), (y - 1, x + 1), (y + 1, x - 1)))
    assert change >= settings.high
    pair = (a + c) / 2 if np.abs(a - c).max() <= np.abs(b - d).max() else (b + d) / 2
    np.testing.assert_allclose(got[y, x], pair, atol=1e-6)


def test_ray_caster_on_sub_frame_rays_reconstructs_the_full_render(m, neghip_store):
    """The ray caster takes a sub-frame's lanes (a w_k-wide image: tiled walk) and gives the same
    pixels as the full render; four sub-frames reconstruct the full render exactly."""
    cam = PinholeCamera(position=(0.3, 0.25, 1.6), fov_y_deg=35, width=48, height=32)
    tf = TransferFunction.preset("moderately_opaque")
    la = Lattice(cam.width, cam.height)
    with VolumeRenderer(neghip_store, tf, working_set=WorkingSetSettings(voxels_per_pixel=4.0),
                        module=m) as r:
        rays, views = cam.rays(m), [View.of_camera(cam)]
        full = r.converge(rays, views)[-1].output.image(cam.width, cam.height)[None]
        rec = QuincunxReconstructor(la, module=m)
        for k in range(4):
            out = r.frame(la.rays(rays, k), views).output
            np.testing.assert_allclose(to_np(out.rgba, la.shape(k)[::-1])[None],
                                       sub_frame(la, k, full), atol=1e-6)
            image = rec.step(k, out.rgba)
    np.testing.assert_allclose(to_np(image, (1, cam.height, cam.width)), full, atol=1e-6)
