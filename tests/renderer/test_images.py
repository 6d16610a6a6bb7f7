"""Images left on the device (what light-field and sequence frames return): one view read back
equals that view of the whole stack, and the observer's device colour equals the uploaded
read-back."""

from __future__ import annotations

import numpy as np

from lfsim.observer import ProjectorImages, prepare_images
from lfsim.renderer import DeviceImages


def _images(m, count=3, h=5, w=7):
    rng = np.random.default_rng(4)
    want = rng.random((count, h, w, 4), dtype=np.float32)
    channels = tuple(m.Float(want[..., c].ravel()) for c in range(4))
    return DeviceImages(channels, count, h, w), want


def test_one_view_is_that_view_of_the_stack(m):
    images, want = _images(m)
    for k in range(3):
        assert np.array_equal(images.view(k), want[k])
    assert images._numpy is None                         # the stack was never read back
    assert np.array_equal(images.numpy(), want)
    assert np.array_equal(images.view(1), want[1])


def test_projector_images_equal_the_uploaded_read_back(m):
    class Display:
        projector_count = 3
    images, want = _images(m)
    device = ProjectorImages.of(images)
    host = prepare_images(want[..., :3], Display(), m)
    assert device.shape == host.shape == (3, 5, 7, 3)
    assert np.array_equal(device.numpy(), host.numpy())
