"""Multi-view light-field rendering in one process: h = 0 is a pinhole view from V, s(z) drives the
cut, the multi-view cut contains every single-view cut, one cache without duplicates, overlays,
and ``lfsim lightfield`` (EXR round trip, one-line errors, a model outside every view)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.display_model import Display, Placement, pixel_to_screen, spatial_resolution
from lfsim.display_model.display import PRESETS_DIR
from lfsim.display_model.exr import part_name, read_lightfield
from lfsim.display_model.lightfield import (LightFieldRenderer, display_footprint, parse_views,
                                            render_lightfield)
from lfsim.display_model.overlays import Overlay, composite_overlay, cursor
from lfsim.errors import LfsimError
from lfsim.renderer._device import to_device
from lfsim.renderer.octree.cut import View
from lfsim.renderer.rays import Rays
from lfsim.renderer.renderer import VolumeRenderer
from lfsim.renderer.octree.spatial_index import NONE, unpack_keys
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource

from .._images import assert_images_close

# small and in front of the screen, so s(z) asks for levels 0 and 1: voxels of 3.9 mm,
# s(z) = 6.6-10.5 mm over |z| = 0.37-0.64 m (level-1 voxels, 7.9 mm, suffice beyond 0.46 m)
NEAR = Placement(position=(0.0, 0.0, 0.5), rotation_deg=(0.0, 25.0, 0.0), scale=0.26)


@pytest.fixture(scope="module")
def store(volumes_dir, tmp_path_factory, backend_name) -> BrickStore:
    """neghip 66³ uint8, 16³ bricks (4 levels)."""
    out = tmp_path_factory.mktemp("lf") / "neghip.lfs"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out, BuildParams(brick=16))
    return BrickStore(out)


@pytest.fixture(scope="module")
def small() -> Display:
    return Display.preset("small")


@pytest.fixture(scope="module")
def tf() -> TransferFunction:
    return TransferFunction.preset("moderately_opaque")


# -- h = 0: one perspective from V -------------------------------------------------------------
def test_h0_every_projector_draws_the_pinhole_view_from_the_observer(store, small, tf):
    display = dataclasses.replace(small, h=0.0)
    lf = render_lightfield(store, display, tf, resolution=(40, 30))
    assert lf.images.shape == (8, 30, 40, 4) and lf.images[..., 3].mean() > 0.05
    for k in range(1, 8):
        np.testing.assert_array_equal(lf.images[k], lf.images[0])

    # the same screen points seen through a pinhole at V, rays built here in NumPy
    jj, ii = np.meshgrid(np.arange(30), np.arange(40), indexing="ij")
    p = pixel_to_screen(ii.ravel(), jj.ravel(), (40, 30), display.screen_size)
    d = p - display.observer
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    from lfsim import backend
    m = backend.array_module()
    o = np.broadcast_to(display.observer, d.shape)
    rays = Rays(m.Array3f(*(to_device(m.Float, o[:, c]) for c in range(3))),
                m.Array3f(*(to_device(m.Float, d[:, c]) for c in range(3))),
                display_footprint(display))
    with LightFieldRenderer(store, display, tf, resolution=(40, 30)) as lfr:
        geometry = lfr.renderer.geometry
    with VolumeRenderer(store, tf, geometry) as r:
        pinhole = r.converge(rays, [View(display_footprint(display))])[-1].output.image(40, 30)
    assert_images_close(lf.images[0], pinhole, atol=2e-4)


# -- the cut: s(z), several views --------------------------------------------------------------
def _node_z_min(keys, store, placement):
    """Smallest |z| (m) of each node's box, from its corners placed in the display."""
    level, z, y, x = (v.astype(np.int64) for v in unpack_keys(keys))
    size = store.layout.brick << level
    shape_xyz = np.array(store.layout.shape[::-1])
    lo = np.stack([x, y, z], 1) * size[:, None]
    hi = np.minimum(lo + size[:, None], shape_xyz)
    m = placement.index_to_display(store.layout.shape,
                                   tuple(store.manifest["source"]["spacing_xyz"]))
    corners = np.stack([np.where(np.array([(c >> a) & 1 for a in range(3)], bool), hi, lo)
                        for c in range(8)], 1)                             # (n, 8, 3)
    zc = corners @ m[2, :3] + m[2, 3]
    return np.where((zc.min(1) < 0) & (zc.max(1) > 0), 0.0, np.abs(zc).min(1))


def test_s_of_z_is_the_accuracy_criterion(store, small, tf):
    """Without culling every non-empty node is refined exactly until its voxels are no larger
    than s(z) at its nearest point to the screen plane."""
    small = dataclasses.replace(small, angular_accuracy_deg=0.8)   # sharp: the cut mixes levels
    with LightFieldRenderer(store, small, tf, placement=NEAR, resolution=(32, 24),
                            culling=False) as lfr:
        lf = lfr.converge()
        cut = lfr.renderer.ws.cut
        keys, inner, empty = cut.keys, cut.inner, cut.empty
    vs = NEAR.voxel_size(store.layout.shape, tuple(store.manifest["source"]["spacing_xyz"]))
    s = spatial_resolution(_node_z_min(keys, store, NEAR), small.pixel_size,
                           small.angular_accuracy_deg)
    level = unpack_keys(keys)[0]
    node = vs * np.exp2(level)
    is_inner = np.isin(keys, inner)
    leaf = ~is_inner & ~empty
    assert lf.frames[-1].stats.pending == 0
    assert (node[is_inner] > s[is_inner] * (1 - 1e-9)).all()
    assert (node[leaf & (level > 0)] <= s[leaf & (level > 0)] * (1 + 1e-9)).all()
    assert {0, 1} <= set(level[leaf].tolist())                  # the placement mixes levels


def test_multi_view_cut_contains_each_single_view_cut(store, small, tf):
    views = [0, 7]
    with LightFieldRenderer(store, small, tf, placement=NEAR, views=views,
                            resolution=(32, 24)) as lfr:
        multi = lfr.converge()
        inner = set(lfr.renderer.ws.cut.inner.tolist())
    singles = []
    for v in views:
        with LightFieldRenderer(store, small, tf, placement=NEAR, views=[v],
                                resolution=(32, 24)) as one:
            single = one.converge()
            assert set(one.renderer.ws.cut.inner.tolist()) <= inner
            singles.append(single.frames[-1].stats.working_set_bricks)
            k = views.index(v)
            assert_images_close(single.images[0], multi.images[k], atol=2e-3)
    shared = multi.frames[-1].stats.working_set_bricks
    assert max(singles) <= shared <= sum(singles)
    assert [p["view"] for p in multi.per_view] == views
    assert abs(sum(p["time_share"] for p in multi.per_view) - 1) < 1e-3


def test_the_shared_cache_never_holds_a_brick_twice(store, small, tf):
    with LightFieldRenderer(store, small, tf, placement=NEAR, resolution=(32, 24)) as lfr:
        lfr.converge()
        cache, ws = lfr.renderer.ws.cache, lfr.renderer.ws
        resident = cache.slot_key[cache.slot_key != NONE]
        slots = ws.arrays.slot[ws.cut.needs]
    assert len(resident) == len(np.unique(resident)) == cache.resident_count > 0
    assert (slots != NONE).all() and (slots != 0).all()
    assert len(slots) == len(np.unique(slots))                 # one slot per needed brick


# -- overlays ---------------------------------------------------------------------------------
def test_cursor_shines_through_or_clips_the_volume(store, small, tf):
    kw = dict(views=[2, 5], resolution=(32, 24))
    plain = render_lightfield(store, small, tf, **kw).images
    over = Overlay(cursor((0.0, 0.05, 0.0), size=0.4, thickness=0.1))   # 2 px thick
    lit = render_lightfield(store, small, tf, overlay=over, **kw).images
    clipped = render_lightfield(store, small, tf, overlay=over, overlay_depth=True, **kw).images
    with LightFieldRenderer(store, small, tf, **kw) as lfr:
        o = over.trace(lfr.batch).to_images(2, (32, 24))
    hit = o[..., 3] > 0.999
    assert hit.sum() > 20
    assert_images_close(lit, composite_overlay(plain, o), atol=1e-6)
    np.testing.assert_allclose(lit[hit], o[hit], atol=1e-6)    # no depth test: on top
    miss = o[..., 3] == 0
    np.testing.assert_allclose(clipped[miss], plain[miss], atol=2e-3)
    # with depth the volume in front of the cursor covers part of it
    assert np.abs(clipped[hit] - o[hit]).max() > 0.05
    assert (clipped[hit][:, 3] > 0.999).all()


# -- view lists ---------------------------------------------------------------------------------
def test_parse_views():
    assert parse_views("0-3,7", 8) == [0, 1, 2, 3, 7]
    assert parse_views(" 5 ", 8) == [5]
    for bad in ("", "a", "3-1", "0-8", "1,1", "-1"):
        with pytest.raises(LfsimError):
            parse_views(bad, 8)


# -- the command line ---------------------------------------------------------------------------
def test_lightfield_cli_exr_round_trip(store, small, tf, tmp_path, capsys):
    exr, png, js = tmp_path / "v.exr", tmp_path / "s.png", tmp_path / "s.json"
    assert main(["lightfield", str(store.path), "--display", "small", "-o", str(exr),
                 "--views", "0-2,5", "--size", "32x24", "--h", "0.5", "--sheet", str(png),
                 "--stats", str(js)]) == 0
    assert "4 views of 32x24" in capsys.readouterr().out
    images, display, views, headers = read_lightfield(exr)
    assert views == [0, 1, 2, 5] and images.shape == (4, 24, 32, 4)
    assert display.h == 0.5 and display.projector_count == small.projector_count
    for h, v in zip(headers, views):
        assert h["view"] == part_name(v, 8)
        np.testing.assert_array_equal(h["lfsim.projector.position"], small.projectors[v].position)
        np.testing.assert_array_equal(h["lfsim.projector.resolution"], [32, 24])
        assert abs(h["lfsim.display.h"] - 0.5) < 1e-7
    ref = render_lightfield(store, dataclasses.replace(small, h=0.5), tf, views=[0, 1, 2, 5],
                            resolution=(32, 24))
    assert_images_close(images, ref.images, atol=2e-3)
    stats = json.loads(js.read_text())
    assert [p["view"] for p in stats["per_view"]] == views
    assert stats["total"]["working_set_bricks"] > 0 and stats["total"]["bits_per_node"] > 0
    from PIL import Image
    assert Image.open(png).size[0] > 2 * 32


def test_model_outside_every_view_warns_and_renders_empty(store, tmp_path, capsys):
    exr = tmp_path / "v.exr"
    assert main(["lightfield", str(store.path), "--display", "small", "-o", str(exr),
                 "--size", "16x12", "--position", "0,3,0", "--scale", "0.2"]) == 0
    assert "outside every projector" in capsys.readouterr().err
    images = read_lightfield(exr)[0]
    assert images.shape == (8, 12, 16, 4) and not images.any()


@pytest.mark.parametrize("args, message", [
    (["--size", "0x10"], "--size"),
    (["--frames", "-1"], "--frames"),
    (["--views", "8"], "outside"),
    (["--views", "3-1"], "backwards"),
    (["--h", "1.5"], "--h"),
    (["--h", "-0.1"], "--h"),
    (["--phi", "0"], "--phi"),
    (["--phi", "90"], "--phi"),
    (["--fov", "180"], "--fov"),
    (["--scale", "0"], "--scale"),
    (["--cache-mb", "-5"], "--cache-mb"),
    (["--overlay-depth"], "--cursor"),
    (["--display", "nosuch"], "preset"),
])
def test_bad_input_is_one_line_and_exit_2(store, tmp_path, capsys, args, message):
    base = ["lightfield", str(store.path), "--display", "small", "-o", str(tmp_path / "v.exr")]
    assert main(base + args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfsim: error:") and "\n" not in err and message in err
    assert not (tmp_path / "v.exr").exists()


def test_bad_display_file_is_one_line(store, tmp_path, capsys):
    toml = tmp_path / "d.toml"
    toml.write_text((PRESETS_DIR / "small.toml").read_text().replace("count = 8", "count = 0"))
    assert main(["lightfield", str(store.path), "--display", str(toml), "-o",
                 str(tmp_path / "v.exr")]) == 2
    err = capsys.readouterr().err.strip()
    assert "projectors.count" in err and "\n" not in err
