"""Visibility culling on an opaque solid: what no ray reaches is not refined, and the image does
not change (SPEC §5 "Visibility feedback")."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.octree.cut import View
from lfsim.renderer.octree.keys import unpack_keys
from lfsim.renderer.renderer import VolumeRenderer
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.volume.raw import NpySource

from ..._images import assert_images_close

N, BRICK = 64, 8
# 1.5 m away, 48 rows over 35°: a pixel is 1.3 level-0 voxels (1/64 m), so the cut refines
# every non-empty, seen brick down to level 0
CAMERA = PinholeCamera(position=(0.0, 0.0, 1.5), fov_y_deg=35, width=64, height=48)
# optical depth 2000 / 64 ≈ 31 per voxel: the ball's surface stops every ray that hits it
OPAQUE = TransferFunction(extinction=((0.0, 0.0), (0.3, 0.0), (0.5, 2000.0)),
                          color=((0.0, 1.0, 1.0, 1.0),), name="opaque")


@pytest.fixture(scope="module")
def ball_store(tmp_path_factory):
    """A solid ball (value 200, radius 28 voxels) in a 64³ volume of zeros."""
    d = tmp_path_factory.mktemp("culling")
    c = np.arange(N) + 0.5 - N / 2
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    ball = np.where(x * x + y * y + z * z < 28.0 ** 2, 200, 0).astype(np.uint8)
    np.save(d / "ball.npy", ball)
    preprocess(NpySource(d / "ball.npy"), d / "ball.lfs", BuildParams(brick=BRICK, empty_below=1))
    return d / "ball.lfs", ball


def converged(store, culling: bool):
    from lfsim import backend

    m = backend.array_module()
    rays, views = CAMERA.rays(m), [View.of_camera(CAMERA)]
    with VolumeRenderer(store, OPAQUE, culling=culling, module=m) as r:
        frames = r.converge(rays, views)
        last = r.frame(rays, views)
        levels = unpack_keys(r.ws.cut.keys)[0]
        leaf0 = (r.ws.cut.child == 0) & (levels == 0) & r.ws.cut.needs
        seen = np.asarray(last.output.visibility) != 0
        return (frames[-1].stats, last.output.image(CAMERA.width, CAMERA.height),
                int(leaf0.sum()), int((leaf0 & seen).sum()))


def test_culling_keeps_the_front_of_an_opaque_ball_and_the_same_image(backend_name, ball_store):
    store, ball = ball_store
    off, img_off, leaves_off, _ = converged(store, culling=False)
    on, img_on, leaves_on, seen_on = converged(store, culling=True)
    # Independent count: level-0 bricks whose padded box (2 apron voxels a side, BuildParams'
    # default) holds ball and background both; all-background ones are empty, all-ball ones
    # constant, and neither needs brick data. Without culling the cut refines every such brick
    # (each is in view and non-empty).
    a, pad = 2, np.pad(ball > 0, 2)
    boxes = [pad[z:z + BRICK + 2 * a, y:y + BRICK + 2 * a, x:x + BRICK + 2 * a]
             for z in range(0, N, BRICK) for y in range(0, N, BRICK) for x in range(0, N, BRICK)]
    assert leaves_off == sum(b.any() and not b.all() for b in boxes)
    # Seen from one side, an opaque ball shows less than its front half: the back half and the
    # core are hidden, so culling refines about half of the ball's bricks (the front half's
    # shell plus whole octants around it: 172 of 352 on LLVM)...
    assert leaves_on < 0.6 * leaves_off
    assert on.working_set_bricks < 0.6 * off.working_set_bricks
    # ...and most level-0 leaves it keeps (with data) are seen (the others are siblings of seen ones: an
    # octree node splits into all 8 children)
    assert seen_on > 0.5 * leaves_on
    # what no ray reaches cannot change the picture
    assert_images_close(img_on, img_off, psnr_min=40)
