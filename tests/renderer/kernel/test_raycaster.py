"""The octree ray caster: exact answers, the dense oracle, traversal and skipping equivalences,
visibility feedback, coarse cuts, kernel reuse, the enhancer seam, and its stages."""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.kernel.compositing import FrontToBack
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.reference import render_reference
from lfsim.renderer.kernel.shading import Material, blinn_phong
from lfsim.renderer.octree.spatial_index import NONE
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource

from ..._images import assert_images_close


W, H = 48, 36
RGB = slice(0, 3)                      # PSNR over colour, as psnr() below
UNSHADED = dict(ambient=1.0, diffuse=0.0, specular=0.0)




@pytest.fixture(scope="module")
def headsq_store(volumes_dir, tmp_path_factory) -> BrickStore:
    """headsq 64×64×93 int16, spacing (3.2, 3.2, 1.5): anisotropic, not a multiple of the brick."""
    out = tmp_path_factory.mktemp("rc") / "headsq.lfs"
    preprocess(NpySource(volumes_dir / "headsq" / "headsq.npy"), out, BuildParams(brick=16))
    return BrickStore(out)


def camera(position=(0.35, 0.45, 1.9), **kw):
    return PinholeCamera(position=position, width=W, height=H, fov_y_deg=35.0, **kw)


def image(rgba) -> np.ndarray:
    return np.stack([np.asarray(c, np.float32) for c in (rgba.x, rgba.y, rgba.z, rgba.w)], -1)


def psnr(a, b) -> float:
    mse = float(np.mean((a[..., :3] - b[..., :3]) ** 2))
    return np.inf if mse == 0 else 10 * np.log10(1.0 / mse)


def bind(store, preset):
    return PreintegratedTF.bind(TransferFunction.preset(preset), value_range=store.value_range)


# =============================================================================================
# Exact answers
# =============================================================================================
def test_constant_slab_follows_beer_lambert(m, tmp_path):
    """A constant volume of extinction τ: α = 1 − exp(−τ ℓ), C = c α, ℓ the path length in TF
    units (longest physical edge = 1), on an anisotropic, non-cubic volume."""
    shape, spacing = (20, 40, 30), (1.0, 1.0, 2.0)
    np.save(tmp_path / "c.npy", np.full(shape, 0.5, np.float32))
    preprocess(NpySource(tmp_path / "c.npy"), tmp_path / "c.lfs", BuildParams(brick=8))
    store = BrickStore(tmp_path / "c.lfs")
    tau, color = 7.0, (1.0, 0.5, 0.25)
    tf = PreintegratedTF.bind(TransferFunction.from_dict(
        {"name": "slab", "extinction": [[0.0, tau]], "color": [[0.0, *color]]}), value_range=(0, 1))
    geometry = VolumeGeometry.centred(shape, spacing, size=1.0)
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    cam = camera((0.3, 0.25, 1.4))
    out = RayCaster(RenderSettings(early_termination=1.0, **UNSHADED)).render(
        cam.rays(m), cut.index, cut.atlas, tf, geometry)

    d = cam.directions_numpy().reshape(-1, 3)
    half = np.array(shape[::-1]) * spacing / (2 * np.max(np.array(shape[::-1]) * spacing))
    with np.errstate(divide="ignore"):
        a, b = (-half - cam.position) / d, (half - cam.position) / d
    length = np.clip(np.min(np.maximum(a, b), 1) - np.maximum(np.max(np.minimum(a, b), 1), 0), 0, None)
    alpha = 1 - np.exp(-tau * length)          # length in metres = TF units (longest edge 1 m)
    got = image(out.rgba)
    assert (length > 0.2).sum() > 100
    assert_images_close(got[:, 3].reshape(H, W), alpha.reshape(H, W), atol=2e-5)
    assert_images_close(got[:, :3].reshape(H, W, 3),
                        (alpha[:, None] * np.array(color)).reshape(H, W, 3), atol=2e-5)


def test_settings_are_validated_and_printed():
    with pytest.raises(LfsimError, match="step"):
        RenderSettings(step=0.0)
    with pytest.raises(LfsimError, match="traversal"):
        RenderSettings(traversal="bvh")
    with pytest.raises(LfsimError, match="early_termination"):
        RenderSettings(early_termination=1.5)
    with pytest.raises(LfsimError, match="render settings: unknown key stpe"):
        RenderSettings.from_dict({"stpe": 0.5})
    s = RenderSettings.from_dict({"type": "octree", "step": 0.25, "background": [0, 0, 1]})
    assert s.step == 0.25 and s.background == (0, 0, 1)
    assert "step=0.25" in repr(RayCaster(s)) and "FrontToBack" in repr(RayCaster(s))


# =============================================================================================
# The dense oracle
# =============================================================================================
@pytest.mark.parametrize("preset", ["moderately_opaque", "transparent"])
@pytest.mark.parametrize("name", ["neghip", "headsq"])
def test_full_resolution_matches_the_dense_reference(m, request, name, preset):
    store = request.getfixturevalue(f"{name}_store")
    spacing = (3.2, 3.2, 1.5) if name == "headsq" else (1, 1, 1)
    geometry = VolumeGeometry.centred(store.layout.shape, spacing)
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    tf = bind(store, preset)
    settings = RenderSettings(multilevel=False)
    rays = camera().rays(m)
    got = image(RayCaster(settings).render(rays, cut.index, cut.atlas, tf, geometry).rgba)
    ref, _ = render_reference(rays, np.nan_to_num(store.assemble_level(0)), tf, geometry, settings)
    ref = image(ref)
    assert ref[:, 3].max() > 0.5
    assert_images_close(got.reshape(H, W, 4), ref.reshape(H, W, 4), psnr_min=40.0,
                        channels=RGB)


# =============================================================================================
# Equivalences
# =============================================================================================
def test_stackless_and_kd_restart_give_the_same_image(m, neghip_store):
    cut = load_cut(neghip_store, full_cut_keys(neghip_store.layout, 0), m)
    geometry = VolumeGeometry.centred(neghip_store.layout.shape)
    tf = bind(neghip_store, "moderately_opaque")
    outs = [RayCaster(RenderSettings(traversal=t)).render(camera().rays(m), cut.index, cut.atlas,
                                                          tf, geometry)
            for t in ("stackless", "kd_restart")]
    np.testing.assert_array_equal(image(outs[0].rgba), image(outs[1].rgba))
    np.testing.assert_array_equal(np.asarray(outs[0].visibility), np.asarray(outs[1].visibility))


def test_empty_leaves_skipped_equal_zero_extinction_data(m, ironprot_store):
    """EMPTY leaves (slot NONE) against the same leaves given constant data of zero extinction."""
    store = ironprot_store
    geometry = VolumeGeometry.centred(store.layout.shape)
    lo, hi = store.value_range
    tf = PreintegratedTF.bind(TransferFunction.from_dict(   # τ = 0 below the empty threshold 8
        {"name": "t", "extinction": [[0.0, 0.0], [0.1, 0.0], [1.0, 60.0]],
         "color": [[0.0, 0.3, 0.6, 1.0], [1.0, 1.0, 0.9, 0.8]]}), value_range=(0.0, 80.0))
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    rc, rays = RayCaster(), camera().rays(m)
    skipped = rc.render(rays, cut.index, cut.atlas, tf, geometry)
    empty = cut.arrays.is_leaf() & (cut.arrays.slot == NONE)
    assert empty.sum() > 50
    cut.arrays.slot[empty] = 0                      # the zero slot: value = offset
    cut.arrays.offset[empty] = 4.0                  # below the threshold: τ = 0
    filled = rc.render(rays, cut.upload_index(m), cut.atlas, tf, geometry)
    assert image(skipped.rgba)[:, 3].max() > 0.3
    np.testing.assert_array_equal(image(skipped.rgba), image(filled.rgba))
    np.testing.assert_array_equal(np.asarray(skipped.visibility), np.asarray(filled.visibility))
    assert np.asarray(skipped.samples).sum() < 0.9 * np.asarray(filled.samples).sum()


def test_visibility_marks_exactly_the_leaves_that_contribute(m, neghip_store):
    cut = load_cut(neghip_store, full_cut_keys(neghip_store.layout, 0), m)
    geometry = VolumeGeometry.centred(neghip_store.layout.shape)
    tf = bind(neghip_store, "moderately_opaque")
    rc, rays = RayCaster(), camera().rays(m)
    base = rc.render(rays, cut.index, cut.atlas, tf, geometry)
    vis = np.asarray(base.visibility)
    leaf = cut.arrays.is_leaf() & (cut.arrays.slot != NONE)
    assert set(np.unique(vis)) == {0, 1} and not (vis[~leaf]).any()
    rng = np.random.default_rng(0)
    slot = cut.arrays.slot.copy()
    for want, nodes in ((True, np.flatnonzero(vis == 1)), (False, np.flatnonzero(leaf & (vis == 0)))):
        assert len(nodes) > 3
        for n in rng.choice(nodes, 3, replace=False):
            cut.arrays.slot[:] = slot
            cut.arrays.slot[n] = NONE               # remove the leaf: does the image change?
            out = rc.render(rays, cut.upload_index(m), cut.atlas, tf, geometry)
            assert (not np.array_equal(image(out.rgba), image(base.rgba))) == want, f"node {n}"


@pytest.mark.parametrize("level", [2, "root"])
def test_coarser_cuts_render(m, neghip_store, level):
    store = neghip_store
    level = store.layout.levels - 1 if level == "root" else level
    geometry = VolumeGeometry.centred(store.layout.shape)
    tf = bind(store, "moderately_opaque")
    fine = load_cut(store, full_cut_keys(store.layout, 0), m)
    coarse = load_cut(store, full_cut_keys(store.layout, level), m)
    rc, rays = RayCaster(), camera().rays(m)
    a = image(rc.render(rays, fine.index, fine.atlas, tf, geometry).rgba)
    out = rc.render(rays, coarse.index, coarse.atlas, tf, geometry)
    b = image(out.rgba)
    assert np.isfinite(b).all() and b[:, 3].max() > 0.2
    # Against the level-0 image (neghip, 48×36, measured LLVM): level 2 scores 30.7 dB (level 1
    # 43.3, level 3 21.8), so > 28 fails a cut one level coarser than asked; the root (one 8³
    # brick for 66³ voxels) scores 16.6 dB, where a blank image scores 12.7, the mean colour
    # 13.7 and the level-0 image shifted by 4 px 15.3 — so > 15.5 fails each of those.
    assert_images_close(b.reshape(H, W, 4), a.reshape(H, W, 4),
                        psnr_min=(28 if level == 2 else 15.5), channels=RGB)
    assert np.asarray(out.samples).sum() < np.asarray(
        rc.render(rays, fine.index, fine.atlas, tf, geometry).samples).sum()


def test_t_max_clips_like_the_reference(m, neghip_store):
    store = neghip_store
    geometry = VolumeGeometry.centred(store.layout.shape)
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    tf = bind(store, "transparent")
    settings = RenderSettings(multilevel=False)
    rays = camera().rays(m)
    t_max = m.Float(np.linspace(1.6, 2.4, W * H).astype(np.float32))
    got = image(RayCaster(settings).render(rays, cut.index, cut.atlas, tf, geometry,
                                           t_max=t_max).rgba)
    ref = image(render_reference(rays, store.assemble_level(0), tf, geometry, settings,
                                 t_max=t_max)[0])
    full = image(RayCaster(settings).render(rays, cut.index, cut.atlas, tf, geometry).rgba)
    assert_images_close(got.reshape(H, W, 4), ref.reshape(H, W, 4), psnr_min=40, channels=RGB)
    assert psnr(got, full) < 40
    assert (got[:, 3] <= full[:, 3] + 1e-5).all()                 # float32 round-off


# =============================================================================================
# Kernel reuse
# =============================================================================================
def test_new_camera_tf_and_cut_do_not_recompile(m, neghip_store):
    store = neghip_store
    geometry = VolumeGeometry.centred(store.layout.shape)
    tf = bind(store, "moderately_opaque")
    rc = RayCaster()

    def frame(level, position):
        cut = load_cut(store, full_cut_keys(store.layout, level), m)
        dr.kernel_history_clear()
        rc.render(camera(position).rays(m), cut.index, cut.atlas, tf, geometry)
        return [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        first = frame(0, (0.3, 0.4, 1.9))
        tf.update(TransferFunction.preset("transparent"))
        second = frame(1, (-0.5, 0.2, 1.5))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(second) == len(first) and all(k["cache_hit"] for k in second)
    assert {k["hash"] for k in second} == {k["hash"] for k in first}


def test_tiled_lane_order_changes_nothing_but_the_order(m, neghip_store):
    """Lanes walked in 8×4 tiles (rays of a row-major image) give the untiled result, also where
    the tiles overhang the image."""
    import dataclasses

    cut = load_cut(neghip_store, full_cut_keys(neghip_store.layout, 0), m)
    geometry = VolumeGeometry.centred(neghip_store.layout.shape)
    tf = bind(neghip_store, "moderately_opaque")
    rays = PinholeCamera(position=(0.35, 0.45, 1.9), width=45, height=30, fov_y_deg=35.0).rays(m)
    assert rays.width == 45
    t_max = m.Float(np.linspace(1.7, 2.3, 45 * 30).astype(np.float32))
    for kw in ({}, {"t_max": t_max}):
        tiled = RayCaster().render(rays, cut.index, cut.atlas, tf, geometry, **kw)
        flat = RayCaster().render(dataclasses.replace(rays, width=0), cut.index, cut.atlas, tf,
                                  geometry, **kw)
        for name in ("samples", "leaves", "visibility"):
            np.testing.assert_array_equal(np.asarray(getattr(tiled, name)),
                                          np.asarray(getattr(flat, name)))
        np.testing.assert_array_equal(image(tiled.rgba), image(flat.rgba))
        assert image(flat.rgba)[:, 3].max() > 0.5


def test_frozen_frames_follow_every_change(m, neghip_store):
    """A replayed recording sees new array contents (camera, TF tables, atlas bricks), and any
    Python-side change (TF, compositor, enhancer parameters, sizes) records anew: frozen and
    traced frames agree throughout."""
    from lfsim.renderer.enhancers import ClipPlane
    from lfsim.renderer.kernel.mimda import MImDA

    store = neghip_store
    geometry = VolumeGeometry.centred(store.layout.shape)
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    tf = bind(store, "moderately_opaque")
    frozen, traced = RayCaster(), RayCaster(freeze=False)
    opacity = _Opacity(1.0)
    steps = [
        ("first", lambda: None),
        ("replay", lambda: None),
        ("camera", lambda: None),
        ("tf", lambda: tf.update(TransferFunction.preset("transparent"))),
        ("bricks", lambda: cut.atlas.upload([1], 255 - cut.atlas.bricks([1]))),
        ("mimda", lambda: [setattr(c, "compositor", MImDA()) for c in (frozen, traced)]),
        ("clip", lambda: [c.set_enhancers([ClipPlane(point=(0, 0, 0.05))]) for c in (frozen, traced)]),
        ("clip moved", lambda: [c.set_enhancers([ClipPlane(point=(0, 0, -0.1))])
                                for c in (frozen, traced)]),
        ("in place", lambda: ([c.set_enhancers([opacity]) for c in (frozen, traced)],
                              setattr(opacity, "factor", 0.5))),
        ("in place again", lambda: setattr(opacity, "factor", 0.25)),
        ("size", lambda: None),
    ]
    images = []
    for k, (name, change) in enumerate(steps):
        change()
        cam = PinholeCamera(position=(0.35, 0.45, 1.9) if k < 2 else (-0.4, 0.3, 1.7),
                            width=W + 8 if name == "size" else W, height=H, fov_y_deg=35.0)
        a, b = (c.render(cam.rays(m), cut.index, cut.atlas, tf, geometry) for c in (frozen, traced))
        np.testing.assert_array_equal(image(a.rgba), image(b.rgba), err_msg=name)
        np.testing.assert_array_equal(np.asarray(a.visibility), np.asarray(b.visibility))
        images.append(image(a.rgba))
    assert all(not np.array_equal(x, y) for x, y in zip(images[2:-1], images[3:]))
    assert frozen._frozen.n_recordings < len(steps)


def _kernels(caster, *args):
    """``(hashes of the ray-marching kernels launched, output)`` of ``caster.render(*args)``
    (Dr.Jit's kernel history; a hash not seen before is a kernel that had to be compiled,
    whatever the caches hold). The rays are evaluated first: their kernel is not the caster's."""
    dr.eval(args[0].origin, args[0].direction)
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory, True):
        dr.kernel_history_clear()
        out = caster.render(*args)
        dr.eval(out.rgba)
        history = dr.kernel_history([dr.KernelType.JIT])
    return {h["hash"] for h in history if h.get("operation_count", 0) > 200}, out


def _rotated(shape, degrees: float, shift=(0.0, 0.0, 0.0)) -> VolumeGeometry:
    """The centred geometry turned about y by ``degrees`` and moved by ``shift`` (metres)."""
    g = VolumeGeometry.centred(shape)
    c, s_ = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    turn = np.array([[c, 0, s_, 0], [0, 1, 0, 0], [-s_, 0, c, 0], [0, 0, 0, 1.0]])
    g.voxel_to_world[:] = turn @ g.voxel_to_world
    g.voxel_to_world[:3, 3] += shift
    return g


def test_a_moving_model_replays_one_recording_with_its_new_placement(m, neghip_store):
    """The placement is array input of the frozen frame (PlacedVolume): a model turned and moved
    every frame (a sequence, a rotation on the display) replays the first recording, compiles no
    new kernel, and draws what a freshly traced kernel draws for that placement."""
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    tf = bind(store, "moderately_opaque")
    frozen, traced = RayCaster(), RayCaster(freeze=False)
    cam = PinholeCamera(position=(0.35, 0.45, 1.9), width=W, height=H, fov_y_deg=35.0)
    poses = [(0.0, (0, 0, 0)), (0.0, (0, 0, 0)), (25.0, (0, 0, 0)), (70.0, (0.08, -0.05, 0.0)),
             (160.0, (0.0, 0.02, -0.1))]
    images, first = [], set()
    for k, (degrees, shift) in enumerate(poses):
        geometry = _rotated(store.layout.shape, degrees, shift)     # a new object every frame
        kernels, a = _kernels(frozen, cam.rays(m), cut.index, cut.atlas, tf, geometry)
        first = first or kernels                        # the first frame's kernels
        assert first and kernels <= first, f"pose {k} launched a new kernel"
        b = traced.render(cam.rays(m), cut.index, cut.atlas, tf, geometry)
        np.testing.assert_array_equal(image(a.rgba), image(b.rgba), err_msg=f"pose {k}")
        np.testing.assert_array_equal(np.asarray(a.visibility), np.asarray(b.visibility))
        images.append(image(a.rgba))
    assert frozen._frozen.n_recordings == 1
    assert np.array_equal(images[0], images[1])
    assert all(not np.array_equal(x, y) for x, y in zip(images[1:], images[2:]))
    assert VolumeGeometry.centred(store.layout.shape) == VolumeGeometry.centred(store.layout.shape)
    assert VolumeGeometry.centred(store.layout.shape) != _rotated(store.layout.shape, 25.0)


def test_a_moving_tool_replays_one_recording_with_its_new_pose(m, neghip_store):
    """A tool's numbers are bound outside the recording (``tool_params``): a probe moved and
    resized every frame, a new object each time, replays the first recording and compiles
    nothing, and draws what a traced kernel draws; a structural change (another tool) records."""
    from lfsim.renderer.enhancers import ClipPlane, Probe

    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    tf = bind(store, "moderately_opaque")
    frozen, traced = RayCaster(), RayCaster(freeze=False)
    cam = PinholeCamera(position=(0.35, 0.45, 1.9), width=W, height=H, fov_y_deg=35.0)
    poses = [((0.0, 0.0, 0.0), 0.2), ((0.1, 0.0, 0.05), 0.2), ((-0.1, 0.05, 0.1), 0.3),
             ((0.05, -0.1, 0.2), 0.15)]
    images, first = [], set()
    for k, (centre, radius) in enumerate(poses):
        for c in (frozen, traced):
            c.set_enhancers([Probe(centre=centre, radius=radius, gradient_max=50.0)])
        kernels, a = _kernels(frozen, cam.rays(m), cut.index, cut.atlas, tf,
                              VolumeGeometry.centred(store.layout.shape))
        first = first or kernels                        # the first frame's kernels
        assert first and kernels <= first, f"pose {k} launched a new kernel"
        b = traced.render(cam.rays(m), cut.index, cut.atlas, tf, VolumeGeometry.centred(
            store.layout.shape))
        np.testing.assert_array_equal(image(a.rgba), image(b.rgba), err_msg=f"pose {k}")
        images.append(image(a.rgba))
    assert frozen._frozen.n_recordings == 1
    assert all(not np.array_equal(x, y) for x, y in zip(images, images[1:]))
    frozen.set_enhancers([ClipPlane(point=(0, 0, 0.05))])
    frozen.render(cam.rays(m), cut.index, cut.atlas, tf, VolumeGeometry.centred(store.layout.shape))
    assert frozen._frozen.n_recordings == 2


def test_a_new_number_of_image_rows_records_but_compiles_nothing(m, neghip_store):
    """More rows of the same width (a cluster node given more views: their images stack) is a
    new recording (sizes are part of its key) but the same kernel: no compilation."""
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    tf = bind(store, "moderately_opaque")
    caster, geometry = RayCaster(), VolumeGeometry.centred(store.layout.shape)
    first = set()
    for rows in (H, 2 * H, 3 * H + 4):
        cam = PinholeCamera(position=(0.35, 0.45, 1.9), width=W, height=rows, fov_y_deg=35.0)
        kernels, _ = _kernels(caster, cam.rays(m), cut.index, cut.atlas, tf, geometry)
        first = first or kernels                        # the first frame's kernels
        assert first and kernels == first, f"{rows} rows launched another kernel"
    assert caster._frozen.n_recordings == 3


def test_a_geometry_moved_in_place_is_seen_by_the_replay(m, neghip_store):
    """The same geometry object moved in place (or a new one that Python gives a freed object's
    id) is read anew by the replay: nothing of the old placement is baked in."""
    store = neghip_store
    geometry = VolumeGeometry.centred(store.layout.shape)
    cut = load_cut(store, full_cut_keys(store.layout, 1), m)
    tf = bind(store, "moderately_opaque")
    frozen, traced = RayCaster(), RayCaster(freeze=False)
    cam = PinholeCamera(position=(0.35, 0.45, 1.9), width=W, height=H, fov_y_deg=35.0)
    before = image(frozen.render(cam.rays(m), cut.index, cut.atlas, tf, geometry).rgba)
    geometry.voxel_to_world[:3, 3] += (0.08, -0.05, 0.0)          # same object, moved
    a, b = (c.render(cam.rays(m), cut.index, cut.atlas, tf, geometry) for c in (frozen, traced))
    np.testing.assert_array_equal(image(a.rgba), image(b.rgba))
    assert not np.array_equal(image(a.rgba), before)
    assert frozen._frozen.n_recordings == 1


# =============================================================================================
# The enhancer seam
# =============================================================================================
class _Opacity:
    """A test enhancer: scales the opacity of every segment, counts segments per ray."""

    def __init__(self, factor):
        self.factor = factor

    def ray_start(self, m, ray):
        self._factor = dr.opaque(m.Float, self.factor)    # a parameter, not a kernel literal
        return dr.zeros(m.UInt32, dr.width(ray.t_near))

    def sample(self, record, count, active):
        record.alpha = record.alpha * self._factor
        record.c_alpha = record.c_alpha * self._factor
        return record, dr.select(active, count + 1, count)

    def ray_end(self, rgba, count):
        return type(rgba)(rgba.x, rgba.y, rgba.z, type(rgba.w)(count))


def test_enhancer_chain_sits_between_sampling_and_shading(m, neghip_store):
    cut = load_cut(neghip_store, full_cut_keys(neghip_store.layout, 0), m)
    geometry = VolumeGeometry.centred(neghip_store.layout.shape)
    tf = bind(neghip_store, "transparent")
    rays = camera().rays(m)
    plain = RayCaster().render(rays, cut.index, cut.atlas, tf, geometry)
    same = RayCaster(enhancers=[_Opacity(1.0)]).render(rays, cut.index, cut.atlas, tf, geometry)
    gone = RayCaster(enhancers=[_Opacity(0.0)]).render(rays, cut.index, cut.atlas, tf, geometry)
    np.testing.assert_array_equal(image(same.rgba)[:, :3], image(plain.rgba)[:, :3])
    assert np.abs(image(gone.rgba)[:, :3]).max() == 0 and np.asarray(gone.visibility).sum() == 0
    segments, samples = image(same.rgba)[:, 3], np.asarray(same.samples)
    hit = samples > 0                               # every leaf's entry sample has no segment
    assert hit.any() and (segments[hit] < samples[hit]).all() and (segments[~hit] == 0).all()


# =============================================================================================
# Stages against NumPy
# =============================================================================================
def test_blinn_phong_matches_numpy(m):
    rng = np.random.default_rng(1)
    c, a = rng.uniform(0, 1, (64, 3)), rng.uniform(0, 1, 64)
    g = rng.normal(size=(64, 3))
    g[:4] = 0                                       # flat samples
    lt = rng.normal(size=(64, 3))
    lt /= np.linalg.norm(lt, axis=1, keepdims=True)
    v = rng.normal(size=(64, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    ka, kd, ks, sh = 0.2, 0.7, 0.4, 16.0
    f = lambda x: m.Array3f(*x.T.astype(np.float32))  # noqa: E731
    mat = Material(m.Float(ka), m.Float(kd), m.Float(ks), m.Float(sh))
    got = blinn_phong(f(c), m.Float(a.astype(np.float32)), f(g), f(lt), f(v), mat, m.Float(1e-6))
    n = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-30)
    h = (lt + v) / np.linalg.norm(lt + v, axis=1, keepdims=True)
    flat = np.linalg.norm(g, axis=1) <= 1e-6
    diff = np.where(flat, 1.0, np.abs((n * lt).sum(1)))
    spec = np.where(flat, 0.0, np.abs((n * h).sum(1)) ** sh)
    want = c * (ka + kd * diff)[:, None] + (ks * spec * a)[:, None]
    np.testing.assert_allclose(np.stack([np.asarray(x) for x in (got.x, got.y, got.z)], 1), want,
                               rtol=1e-4, atol=1e-5)


def test_front_to_back_matches_numpy_and_terminates(m):
    rng = np.random.default_rng(2)
    ca, al = rng.uniform(0, 0.3, (10, 8, 3)), rng.uniform(0, 0.5, (10, 8))
    comp = FrontToBack(0.9)
    state = comp.init(m, 8)
    C, A = np.zeros((8, 3)), np.zeros(8)
    for i in range(10):
        state = comp.step(state, m.Array3f(*ca[i].T.astype(np.float32)),
                          m.Float(al[i].astype(np.float32)), m.Float(0.5), m.Bool(True))
        C, A = C + (1 - A)[:, None] * ca[i], A + (1 - A) * al[i]
    out = comp.finish(state, m.Array3f(0.1, 0.2, 0.3))
    np.testing.assert_allclose(np.asarray(out.w), A, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(out.x), C[:, 0] + (1 - A) * 0.1, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(comp.done(state)), A >= 0.9)
    with pytest.raises(LfsimError, match="early_termination"):
        FrontToBack(0.0)


# =============================================================================================
# Multilevel sampling
# =============================================================================================
def test_lod_selects_the_leaf_or_the_parent_level(m, neghip_store):
    """λ far below the leaf level samples the leaf alone (= multilevel off, exactly); far above,
    the parent alone: a level-0 cut then renders like the level-1 cut on the same sample grid."""
    store = neghip_store
    geometry = VolumeGeometry.centred(store.layout.shape)
    tf = bind(store, "moderately_opaque")
    fine = load_cut(store, full_cut_keys(store.layout, 0), m)
    coarse = load_cut(store, full_cut_keys(store.layout, 1), m)
    rays = camera().rays(m)

    def render(cut, **kw):
        return image(RayCaster(RenderSettings(**kw)).render(rays, cut.index, cut.atlas, tf,
                                                           geometry).rgba)

    np.testing.assert_array_equal(render(fine, lod_bias=-20.0), render(fine, multilevel=False))
    parent = render(fine, lod_bias=20.0, step=1.0)
    level1 = render(coarse, multilevel=False, step=0.5)
    assert_images_close(parent.reshape(H, W, 4), level1.reshape(H, W, 4), psnr_min=45,
                        channels=RGB)
    assert psnr(parent, render(fine, multilevel=False, step=1.0)) < 40


def test_placement_and_tool_numbers_are_uploaded_again_only_when_they_change(m, neghip_store):
    """A steady frame reuses the last frame's placement and tool inputs (on CUDA every opaque
    scalar is an upload); a move, in place or to a new object, makes them anew."""
    from lfsim.renderer.enhancers import Probe

    caster = RayCaster(enhancers=[Probe(radius=0.2)])
    g = VolumeGeometry.centred(neghip_store.layout.shape)
    first, params = caster._placed(g, m), caster._tool_params(m)
    assert caster._placed(VolumeGeometry.centred(neghip_store.layout.shape), m) is first
    assert caster._tool_params(m) is params
    g.voxel_to_world[:3, 3] += (0.1, 0.0, 0.0)                      # moved in place
    assert caster._placed(g, m) is not first
    caster.set_enhancers([Probe(radius=0.3)])
    moved = caster._tool_params(m)
    assert moved is not params
    caster.set_enhancers([Probe(radius=0.3)])                         # a new, equal tool: reused
    assert caster._tool_params(m) is moved
