"""The light-field frame record: images read back lazily equal the kernel's lanes, the per-view
stats summed on the device equal the NumPy oracle, the device-side projector images equal the
uploaded read-back, and converging keeps only the last frame's per-lane output."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.display_model.lightfield import (LightFieldRenderer, per_view_stats,
                                            per_view_stats_reference)
from lfsim.errors import LfsimError
from lfsim.observer import perceived_views, prepare_images
from lfsim.observer.eye import EyeCamera
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource

RES = (40, 30)


@pytest.fixture(scope="module")
def lf(volumes_dir, tmp_path_factory, backend_name):
    out = tmp_path_factory.mktemp("lff") / "neghip.lfs"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out, BuildParams(brick=16))
    with LightFieldRenderer(BrickStore(out), Display.preset("small"),
                            TransferFunction.preset("moderately_opaque"),
                            resolution=RES) as r:
        yield r, r.converge(max_frames=20)


def test_lazy_images_are_the_kernels_lanes_view_by_view(lf):
    r, frame = lf
    assert frame._images is None                               # nothing read back yet
    out = frame.frames[-1].output
    nx, ny = RES
    want = out.image(nx, ny * len(frame.views)).reshape(len(frame.views), ny, nx, 4)
    assert frame.images.dtype == np.float32 and frame.images.flags.c_contiguous
    assert np.array_equal(frame.images, want) and frame.images[..., 3].max() > 0.5


def test_per_view_stats_on_the_device_equal_the_numpy_oracle(lf):
    r, frame = lf
    last = frame.frames[-1]
    fast = per_view_stats(last, frame.views, r.n_pixels)
    slow = per_view_stats_reference(last, frame.views, r.n_pixels)
    assert fast == slow
    assert sum(v["samples"] for v in fast) > 0 and any(v["rays_hitting_volume"] for v in fast)
    assert sum(last.totals()) == sum(v["samples"] + v["leaves"] for v in fast)


def test_converging_releases_all_but_the_last_output_and_keeps_totals(lf):
    r, frame = lf
    assert len(frame.frames) > 1
    assert all(f.output is None for f in frame.frames[:-1])
    assert frame.frames[-1].output is not None
    assert all(sum(f.totals()) > 0 for f in frame.frames)


def test_device_projector_images_predict_what_the_read_back_does(lf):
    r, frame = lf
    display = r.display
    device = frame.projector_images(display)
    host = prepare_images(frame.images[..., :3], display)
    assert device.shape == host.shape
    assert np.array_equal(device.numpy(), host.numpy())
    cams = [EyeCamera((0.05, 0.0, display.observer_distance), resolution=(24, 16),
                      fov_x_deg=30.0)]
    a = perceived_views(display, device, cams)
    b = perceived_views(display, frame.images, cams)
    assert np.array_equal(a, b) and a.max() > 0


def test_projector_images_need_every_projector(lf, backend_name):
    r, frame = lf
    bigger = Display.preset("holovizio72")
    with pytest.raises(LfsimError, match="render all"):
        frame.projector_images(bigger)


def test_a_kept_frame_keeps_its_images_after_later_frames(lf):
    """The device colour a frame holds is its own: later frames (the model moved, the recorded
    kernel replayed) do not write into it."""
    import dataclasses
    r, _ = lf
    home = r.placement
    first = r.frame()
    want = first.images.copy()
    lazy = r.frame()                                   # not read back yet
    r.set_placement(dataclasses.replace(r.placement, rotation_deg=(0.0, 40.0, 0.0)))
    moved = r.frame()
    r.frame()
    r.set_placement(home)                              # the module's renderer, as it was
    assert not np.array_equal(moved.images, want)      # the model did move
    assert np.array_equal(lazy.images, want)           # same pose as the first: same image
    assert np.array_equal(first.images, want)
