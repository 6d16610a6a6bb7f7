"""The shared-read central-difference gradient (sampling.BrickSampler.gradient_shared) against a
NumPy central difference of the trilinear filter, and in a rendered frame against the six-lookup
reference."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from lfsim.renderer.octree.atlas import BrickAtlas
from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.octree.cut import View
from lfsim.renderer.renderer import VolumeRenderer
from lfsim.renderer.kernel.sampling import Brick, BrickSampler
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.working_set import WorkingSetSettings

from ..._images import assert_images_close
from ..octree.test_atlas import trilinear_reference


def test_shared_gradient_is_the_central_difference_of_the_trilinear_filter(m, real_volume):
    P = 12                                               # 8³ interior + 2-voxel apron
    vol = np.asarray(real_volume("neghip"))
    bricks = np.stack([vol[10:10 + P, 20:20 + P, 30:30 + P], vol[30:30 + P, 30:30 + P, 30:30 + P]])
    atlas = BrickAtlas(9, P, m)
    atlas.upload([7, 3], bricks)
    sampler = BrickSampler(SimpleNamespace(key=m.UInt32(0)), atlas)
    rng = np.random.default_rng(5)
    p = rng.uniform(2.0, P - 2.0, (300, 3))             # where leaves and parents are sampled
    slot = np.repeat([7, 3], 150)
    scale, level = 0.37, 1                              # dequantisation, brick level (h = 2)
    brick = Brick(where=atlas.locate(m.UInt32(slot)), valid=m.Bool(True),
                  inv_size=m.Float(0.5 ** level), origin=m.Array3f(0.0), offset=m.Float(0.0),
                  scale=m.Float(scale))
    p0 = p * 2 ** level                                  # the same points in level-0 voxels
    got = sampler.gradient_shared(brick, m.Array3f(*p0.T))
    got = np.stack([np.asarray(c) for c in got], 1)
    want = np.zeros_like(p)
    for k, b in ((0, 0), (1, 1)):
        sel = slot == (7, 3)[k]
        for axis in range(3):
            e = np.eye(3)[axis]
            diff = trilinear_reference(bricks[b], p[sel] + e) - \
                trilinear_reference(bricks[b], p[sel] - e)
            want[sel, axis] = diff * 0.5 * scale * 0.5 ** level
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-3 * scale)
    ref = sampler.gradient_reference(brick, m.Array3f(*p0.T))
    np.testing.assert_allclose(got, np.stack([np.asarray(c) for c in ref], 1),
                               rtol=1e-5, atol=1e-4 * scale)


@pytest.mark.slow                       # two renderers, two kernels compiled (~15 s on LLVM)
def test_frame_with_shared_gradient_matches_the_six_lookup_gradient(m, neghip_store, monkeypatch):
    camera = PinholeCamera(position=(0.35, 0.3, 1.5), fov_y_deg=35, width=96, height=64)
    rays, views = camera.rays(m), [View.of_camera(camera)]
    with VolumeRenderer(neghip_store, TransferFunction.preset("moderately_opaque"), module=m,
                        working_set=WorkingSetSettings(voxels_per_pixel=4.0,
                                                       atlas="array")) as r:
        r.converge(rays, views)
        shared = r.frame(rays, views).output.image(camera.width, camera.height)
        # a renderer of its own: the kernel above is recorded with the shared gradient
        monkeypatch.setattr(BrickSampler, "gradient", BrickSampler.gradient_reference)
        with VolumeRenderer(neghip_store, TransferFunction.preset("moderately_opaque"), module=m,
                            working_set=WorkingSetSettings(voxels_per_pixel=4.0,
                                                           atlas="array")) as ref:
            ref.converge(rays, views)
            six = ref.frame(rays, views).output.image(camera.width, camera.height)
    assert_images_close(shared, six, psnr_min=50)


@pytest.mark.slow                       # two renderers, two kernels compiled
def test_frame_with_stored_differences_matches_the_shared_gradient(m, neghip_store):
    """The gradient atlas (LLVM default) filters stored differences: the same shaded frame as the
    32-read gradient of the plain array atlas, up to float rounding."""
    camera = PinholeCamera(position=(0.35, 0.3, 1.5), fov_y_deg=35, width=96, height=64)
    rays, views = camera.rays(m), [View.of_camera(camera)]
    images = {}
    for kind in ("array", "gradient"):
        with VolumeRenderer(neghip_store, TransferFunction.preset("moderately_opaque"), module=m,
                            working_set=WorkingSetSettings(voxels_per_pixel=4.0,
                                                           atlas=kind)) as r:
            r.converge(rays, views)
            assert type(r.ws.cache.atlas).__name__ == {"array": "BrickAtlas",
                                                       "gradient": "GradientAtlas"}[kind]
            images[kind] = r.frame(rays, views).output.image(camera.width, camera.height)
    assert images["array"][..., 3].max() > 0.5                  # something is drawn and shaded
    assert_images_close(images["gradient"], images["array"], psnr_min=60)
