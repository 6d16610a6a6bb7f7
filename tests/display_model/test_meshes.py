"""Surface meshes through trimesh: analytic hit distances, depth-correct compositing with the volume
(an occluder in front hides it, one behind an opaque volume is hidden, shine-through blends by
opacity), every file format round trip, one-line errors, and Eq. 1 placement in the light field."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from lfsim.display_model import Display, Placement
from lfsim.display_model.lightfield import LightFieldRenderer
from lfsim.display_model.meshes import (
    MeshOverlay,
    MeshSet,
    compose,
    load_mesh,
    parse_mesh_spec,
    render_view,
)
from lfsim.errors import LfsimError
from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.octree.cut import View
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.renderer import VolumeRenderer
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource

CAMERA = PinholeCamera(position=(0.0, 0.0, 2.0), fov_y_deg=30.0, width=48, height=32)
GREEN = (0.1, 0.9, 0.2)
AMBIENT = 0.3                                                 # MeshSet's default shading floor


def _box(center, extents):
    b = trimesh.creation.box(extents=extents)
    b.apply_translation(center)
    return b


def _quad(z, half):
    """An open square (two triangles) at depth ``z``, facing +z: met once by each ray."""
    v = [(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)]
    return trimesh.Trimesh(vertices=v, faces=[(0, 1, 2), (0, 2, 3)], process=False)


def _trace(meshes, camera=CAMERA, m=None):
    return MeshSet(meshes).trace(camera.rays(m))


# -- hit distances -------------------------------------------------------------------------------
def test_box_hits_at_the_analytic_plane_distance(m):
    z1, half = 0.5 + 0.025, 0.15                               # front face z, half width (m)
    hits = _trace([MeshOverlay(_box((0.05, 0.0, 0.5), (0.3, 0.3, 0.05)), color=GREEN)], m=m)
    t = np.asarray(hits.t).reshape(32, 48)
    d = CAMERA.directions_numpy()
    t_plane = (z1 - 2.0) / d[..., 2]                           # o_z + t d_z = z1
    p = np.array([0, 0, 2.0]) + t_plane[..., None] * d
    inside = (np.abs(p[..., 0] - 0.05) < half - 1e-3) & (np.abs(p[..., 1]) < half - 1e-3)
    outside = (np.abs(p[..., 0] - 0.05) > half + 1e-3) | (np.abs(p[..., 1]) > half + 1e-3)
    assert inside.sum() > 50 and outside.sum() > 50
    np.testing.assert_allclose(t[inside], t_plane[inside], rtol=1e-5)
    assert np.isinf(t[outside]).all()
    # shaded colour: flat colour x headlight, the face normal is +z
    rgba = np.stack([np.asarray(c) for c in hits.occluder], -1).reshape(32, 48, 4)
    shade = AMBIENT + (1 - AMBIENT) * np.abs(d[..., 2])
    np.testing.assert_allclose(rgba[inside][:, :3], np.outer(shade[inside], GREEN), rtol=1e-5)
    np.testing.assert_allclose(rgba[inside][:, 3], 1.0)
    assert (rgba[outside] == 0).all()


def test_sphere_hits_within_the_facet_sagitta(m):
    c, r = np.array([-0.1, 0.05, 0.3]), 0.25
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=r)
    sphere.apply_translation(c)
    hits = _trace([MeshOverlay(sphere)], m=m)
    t = np.asarray(hits.t).reshape(32, 48)
    o, d = np.array([0, 0, 2.0]), CAMERA.directions_numpy()
    b = (c - o) @ np.moveaxis(d, -1, 0).reshape(3, -1)
    b = b.reshape(32, 48)
    disc = b**2 - ((o - c) @ (o - c) - r**2)
    hit = disc > 0
    t_sphere = b - np.sqrt(np.where(hit, disc, 0))
    cos_in = np.sqrt(np.where(hit, disc, 0)) / r               # |d . n| at the sphere's hit
    steep = hit & (cos_in > 0.5)
    # inscribed facets: the mesh lies inside the sphere, at most r - (nearest facet plane) deep
    planes = np.abs(np.einsum("ij,ij->i", sphere.face_normals, sphere.triangles[:, 0] - c))
    depth = r - planes.min()
    assert steep.sum() > 100 and 0 < depth < 1e-3
    assert (t[steep] >= t_sphere[steep] - 1e-5).all()
    assert (t[steep] - t_sphere[steep] <= depth / 0.5 + 1e-5).all()
    assert np.isinf(t[disc < -1e-3]).all()


def test_layers_of_meshes_are_depth_tested_against_each_other(m):
    near = MeshOverlay(_quad(0.6, 0.1), color=(1, 0, 0), opacity=0.5, occludes=False)
    solid = MeshOverlay(_box((0, 0, 0.3), (0.6, 0.6, 0.02)), color=GREEN)
    hidden = MeshOverlay(_box((0, 0, 0.0), (0.6, 0.6, 0.02)), color=(0, 0, 1), occludes=False)
    hits = _trace([near, solid, hidden], m=m)
    t = np.asarray(hits.t).reshape(32, 48)
    front = np.stack([np.asarray(c) for c in hits.front], -1).reshape(32, 48, 4)
    centre, edge = (16, 24), (16, 14)                           # through all three; beside `near`
    assert t[centre] == pytest.approx(2.0 - 0.31, rel=1e-4)   # the solid box ends the ray
    assert front[centre][3] == pytest.approx(0.5) and front[centre][2] == 0    # blue is hidden
    assert front[edge][3] == 0 and math.isfinite(t[edge])


# -- with the volume ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def slab_store(tmp_path_factory, backend_name):
    """32³ uint8, an opaque slab 255 at index z 12..19 (world z -0.125..0.125 at size 1 m)."""
    vol = np.zeros((32, 32, 32), np.uint8)
    vol[12:20] = 255
    folder = tmp_path_factory.mktemp("meshes")
    np.save(folder / "slab.npy", vol)
    preprocess(NpySource(folder / "slab.npy"), folder / "slab.lfs", BuildParams(brick=16))
    return BrickStore(folder / "slab.lfs")


OPAQUE_RED = TransferFunction(extinction=((0.0, 0.0), (0.4, 0.0), (0.6, 4000.0), (1.0, 4000.0)),
                              color=((0.0, 1.0, 0.0, 0.0),), name="opaque_red")


def _render(store, meshes, m, camera=CAMERA):
    geometry = VolumeGeometry.centred(store.layout.shape, (1, 1, 1), 1.0)
    with VolumeRenderer(store, OPAQUE_RED, geometry, module=m) as r:
        image, _ = render_view(r, camera.rays(m), [View.of_camera(camera)], MeshSet(meshes))
    return image


def test_occluding_mesh_in_front_hides_the_volume(slab_store, m):
    plain = _render(slab_store, [], m)
    assert (plain[8:24, 12:36, 3] > 0.99).all()                # opaque in the middle
    mesh = MeshOverlay(_box((0, 0, 0.5), (0.3, 0.3, 0.05)), color=GREEN)
    got = _render(slab_store, [mesh], m)
    occ = np.stack([np.asarray(c) for c in _trace([mesh], m=m).occluder], -1).reshape(32, 48, 4)
    hit = occ[..., 3] > 0
    assert hit.sum() > 50
    np.testing.assert_allclose(got[hit], occ[hit], atol=1e-6)             # image = mesh colour
    np.testing.assert_allclose(got[~hit], plain[~hit], atol=1e-6)


def test_occluding_mesh_behind_an_opaque_volume_is_hidden(slab_store, m):
    plain = _render(slab_store, [], m)
    mesh = MeshOverlay(_box((0, 0, -0.4), (0.3, 0.3, 0.05)), color=GREEN)
    got = _render(slab_store, [mesh], m)
    occ = np.stack([np.asarray(c) for c in _trace([mesh], m=m).occluder], -1).reshape(32, 48, 4)
    hit = occ[..., 3] > 0
    # the volume stops at opacity >= 0.99 (early termination): the mesh adds (1 - A) of itself
    assert hit.sum() > 50 and (plain[hit][:, 3] > 0.99).all()
    np.testing.assert_allclose(got, plain + (1 - plain[..., 3:]) * occ, atol=1e-5)
    assert np.abs(got - plain).max() < 0.011


def test_mesh_inside_the_volume_cuts_it_at_its_depth(slab_store, m):
    """Two occluding sheets inside the slab's constant part (|z| < 0.109 m): the mesh shows
    through the volume in front of it only, so (Beer-Lambert, unshaded emission-absorption with
    a red volume and a green mesh) the green ratio of the two is exp(-tau (z1 - z2) / |d_z|)."""
    from lfsim.renderer.kernel.raycaster import RenderSettings

    tau = 10.0                                                 # 1/m (model unit = 1 m here)
    tf = TransferFunction(extinction=((0.0, 0.0), (0.4, 0.0), (0.6, tau), (1.0, tau)),
                          color=((0.0, 1.0, 0.0, 0.0),), name="red_fog")
    flat = RenderSettings(ambient=1.0, diffuse=0.0, specular=0.0, early_termination=1.0)
    geometry = VolumeGeometry.centred(slab_store.layout.shape, (1, 1, 1), 1.0)
    green = []
    for z in (0.05, -0.05):
        sheet = MeshOverlay(_quad(z, 0.15), color=(0.0, 1.0, 0.0))
        with VolumeRenderer(slab_store, tf, geometry, settings=flat, module=m) as r:
            image, _ = render_view(r, CAMERA.rays(m), [View.of_camera(CAMERA)], MeshSet([sheet]))
        occ = np.stack([np.asarray(c) for c in _trace([sheet], m=m).occluder], -1)
        green.append(image[..., 1].ravel() / np.where(occ[:, 3] > 0, occ[:, 1], np.nan))
    hit = np.isfinite(green[0]) & np.isfinite(green[1])
    d_z = np.abs(CAMERA.directions_numpy()[..., 2]).ravel()
    assert hit.sum() > 20 and (green[0][hit] < 1).all()        # some fog in front of each
    np.testing.assert_allclose(green[1][hit] / green[0][hit], np.exp(-tau * 0.1 / d_z[hit]),
                               rtol=2e-3)


def test_shine_through_blends_by_opacity(slab_store, m):
    plain = _render(slab_store, [], m)
    a = 0.4
    mesh = MeshOverlay(_quad(-0.4, 0.15), color=GREEN, opacity=a, occludes=False)
    got = _render(slab_store, [mesh], m)
    d = CAMERA.directions_numpy()
    t_plane = (-0.4 - 2.0) / d[..., 2]
    p = np.array([0, 0, 2.0]) + t_plane[..., None] * d
    inside = (np.abs(p[..., 0]) < 0.149) & (np.abs(p[..., 1]) < 0.149)
    shade = AMBIENT + (1 - AMBIENT) * np.abs(d[..., 2])
    mesh_rgba = np.concatenate([np.outer(shade[inside], GREEN) * a,
                                np.full((inside.sum(), 1), a)], axis=1)
    np.testing.assert_allclose(got[inside], mesh_rgba + (1 - a) * plain[inside], atol=1e-5)
    np.testing.assert_allclose(got[~inside & (np.abs(p[..., 0]) > 0.151)],
                               plain[~inside & (np.abs(p[..., 0]) > 0.151)], atol=1e-6)


def test_compose_is_front_over_volume_over_occluder():
    v = np.array([[0.2, 0.0, 0.0, 0.5]], np.float32)
    f = np.array([[0.0, 0.1, 0.0, 0.25]], np.float32)
    o = np.array([[0.0, 0.0, 0.8, 1.0]], np.float32)
    under = v + 0.5 * o
    np.testing.assert_allclose(compose(v, f, o), f + 0.75 * under)
    with pytest.raises(LfsimError, match="same shape"):
        compose(v, f[..., :3], o)


# -- files -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb", ".gltf"])
def test_every_format_round_trips(tmp_path, suffix):
    src = _box((0.1, -0.2, 0.3), (0.2, 0.1, 0.05))
    path = tmp_path / f"box{suffix}"
    src.export(path)
    got = MeshOverlay(path, opacity=0.5)
    assert len(got.mesh.faces) == 12
    np.testing.assert_allclose(got.mesh.bounds, src.bounds, atol=1e-6)
    assert got.to_dict()["triangles"] == 12 and "box" in repr(got)


def test_model_frame_follows_the_placement(m):
    box = _box((0.0, 0.0, 0.0), (0.2, 0.2, 0.2))
    placement = Placement(position=(0.1, 0.0, 0.2), rotation_deg=(0, 90, 0), scale=0.5)
    mesh = MeshOverlay(box, frame="model", transform=np.diag([1, 1, 1, 1.0]))
    v = mesh.vertices(placement)
    np.testing.assert_allclose(v.mean(0), (0.1, 0.0, 0.2), atol=1e-12)
    np.testing.assert_allclose(np.ptp(v, axis=0), (0.1, 0.1, 0.1), atol=1e-12)
    with pytest.raises(LfsimError, match="model frame"):
        mesh.vertices()


@pytest.mark.parametrize("content, name, match", [
    (None, "none.stl", "not found"),
    (b"solid x\nendsolid x\n", "empty.stl", "empty|not a readable"),
    (b"\x00\x01garbage" * 10, "junk.glb", "not a readable GLB"),
    (b"hello", "mesh.xyz", "unknown format '.xyz'"),
    (b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "nan.obj", "NaN or infinite"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "nofaces.obj", "empty"),
])
def test_bad_files_are_one_line_errors(tmp_path, content, name, match):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(LfsimError, match=match) as e:
        load_mesh(path)
    assert "\n" not in str(e.value)


def test_bad_parameters_are_errors():
    box = _box((0, 0, 0), (0.1, 0.1, 0.1))
    for kw, match in (({"frame": "world"}, "frame"), ({"opacity": 0.0}, "alpha"),
                      ({"color": (2, 0, 0)}, "colour"), ({"transform": np.eye(3)}, "4x4"),
                      ({"occludes": "yes"}, "True or False")):
        with pytest.raises(LfsimError, match=match):
            MeshOverlay(box, **kw)
    with pytest.raises(LfsimError, match="trimesh"):
        MeshOverlay(trimesh.Scene())


def test_parse_mesh_spec(tmp_path):
    path = tmp_path / "b.stl"
    _box((0, 0, 0), (100, 100, 100)).export(path)               # millimetres
    got = parse_mesh_spec(f"{path}:frame=model:color=1,0.5,0:opacity=0.5:occludes=no:"
                          "scale=0.001:translate=0,0.1,0")
    assert (got.frame, got.color, got.opacity, got.occludes) == ("model", (1, 0.5, 0), 0.5, False)
    np.testing.assert_allclose(got.vertices(Placement(scale=1.0)).max(0), (0.05, 0.15, 0.05))
    for bad, match in (("colour=1,0,0", "key=value"), ("opacity=x", "bad value"),
                       ("occludes=maybe", "bad value"), ("scale=-1", "bad value")):
        with pytest.raises(LfsimError, match=match):
            parse_mesh_spec(f"{path}:{bad}")


# -- the light field: Eq. 1 ------------------------------------------------------------------------
def test_light_field_puts_a_sphere_where_eq1_says(slab_store):
    """A small sphere centred at Q (z > 0): in projector k's image it appears around the pixel
    whose Eq. 1 ray passes through Q. Independently of the ray generator, at h = 1 (SPEC §2):
    O_x = E_x + (Q_x - E_x) (V_z - E_z) / (Q_z - E_z), O = (O_x, V_y, V_z); the ray O -> Q meets
    the screen at P = O + s (Q - O), s = -O_z / (Q_z - O_z), and P is lit by the pixel of the
    uniform map x = u0 + (i + 1/2) (u1 - u0) / n_x, y = H/2 - (j + 1/2) H / n_y."""
    display = Display.preset("small")
    assert display.h == 1.0 and not display.split
    q = np.array([0.08, 0.04, 0.15])
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.012)
    sphere.apply_translation(q)
    views, (nx, ny) = [1, 6], (120, 90)
    far = Placement(position=(0.0, 0.0, -5.0), scale=0.01)      # the volume out of the way
    with LightFieldRenderer(slab_store, display, OPAQUE_RED, placement=far, views=views,
                            resolution=(nx, ny), meshes=[MeshOverlay(sphere, color=GREEN)]) as r:
        lf = r.frame()
    centres = []
    for k, v in enumerate(views):
        proj = display.projectors[v]
        e = np.array(proj.position)
        _, vy, vz = display.observer
        o = np.array([e[0] + (q[0] - e[0]) * (vz - e[2]) / (q[2] - e[2]), vy, vz])
        p = o + (-o[2] / (q[2] - o[2])) * (q - o)
        u0, u1 = proj.image_range
        i_exp = (p[0] - u0) * nx / (u1 - u0) - 0.5
        j_exp = (display.screen_height / 2 - p[1]) * ny / display.screen_height - 0.5
        alpha = lf.images[k][..., 3]
        assert alpha.max() > 0.99
        jj, ii = np.nonzero(alpha > 0.5)
        w = alpha[jj, ii]
        ci, cj = (ii * w).sum() / w.sum(), (jj * w).sum() / w.sum()
        assert abs(ci - i_exp) < 0.5 and abs(cj - j_exp) < 0.5, (v, ci, cj, i_exp, j_exp)
        centres.append(ci)
    assert abs(centres[0] - centres[1]) > 2                     # parallax: the views differ


# -- the observer's ideal view ---------------------------------------------------------------------
def test_ideal_view_draws_the_mesh_along_the_eye_rays(slab_store, m):
    """An occluding box in front of the slab, seen by an eye: the ideal view is the mesh colour
    where the eye's ray (its own pinhole, independent of the display) meets the box, inside the
    screen; elsewhere it equals the ideal view without the mesh."""
    from lfsim.observer.eye import EyeCamera
    from lfsim.observer.ideal import ideal_views, screen_mask

    display = Display.preset("small")
    eye = EyeCamera(position=(0.2, 0.05, 1.5), resolution=(96, 54))
    box = MeshOverlay(_box((0.02, 0.0, 0.2), (0.12, 0.08, 0.02)), color=GREEN)
    geometry = VolumeGeometry.centred(slab_store.layout.shape, (1, 1, 1), 0.5)
    with VolumeRenderer(slab_store, OPAQUE_RED, geometry, module=m) as r:
        plain = ideal_views(r, [eye], display.screen_size)[0]
        got = ideal_views(r, [eye], display.screen_size, meshes=MeshSet([box]))[0]
    d = eye.ray_directions(display.screen_size)
    o = np.array(eye.position)
    t_face = (0.21 - o[2]) / d[..., 2]                          # front face z = 0.21
    p = o + t_face[..., None] * d
    inside = (np.abs(p[..., 0] - 0.02) < 0.059) & (np.abs(p[..., 1]) < 0.039)
    inside &= screen_mask(eye, display.screen_size)
    shade = AMBIENT + (1 - AMBIENT) * np.abs(d[..., 2])
    assert inside.sum() > 10
    np.testing.assert_allclose(got[inside], np.outer(shade[inside], GREEN), rtol=1e-4)
    far = (np.abs(p[..., 0] - 0.02) > 0.07) | (np.abs(p[..., 1]) > 0.05)
    assert far.sum() > 10 and plain[far].max() > 0.5            # the slab shows beside it
    np.testing.assert_allclose(got[far], plain[far], atol=1e-6)


# -- the command line ------------------------------------------------------------------------------
def _plate(tmp_path):
    mesh = tmp_path / "plate.stl"
    _box((0, 0, 0), (300, 300, 50)).export(mesh)              # millimetres
    return mesh, f"{mesh}:scale=0.001:translate=0,0,0.5:color=0,1,0"


def test_render_command_draws_meshes(slab_store, tmp_path, capsys):
    import OpenEXR

    from lfsim.cli import main

    mesh, spec = _plate(tmp_path)
    out = tmp_path / "r.exr"
    assert main(["render", str(slab_store.path), "-o", str(out), "--size", "48x32",
                 "--eye", "0,0,2", "--fov", "30", "--tf", "moderately_opaque",
                 "--mesh", spec]) == 0
    rgba = OpenEXR.File(str(out)).channels()["RGBA"].pixels
    d = CAMERA.directions_numpy()
    shade = AMBIENT + (1 - AMBIENT) * np.abs(d[16, 24, 2])
    np.testing.assert_allclose(rgba[16, 24], (0, shade, 0, 1), atol=1e-5)   # the plate, in front
    # in the model frame the plate scales and moves with the volume (--model-size 2: its half
    # width 0.15 -> 0.3 m, front face z 0.275 -> 0.55 m; column 32 looks at x = 0.21 m there)
    assert main(["render", str(slab_store.path), "-o", str(out), "--size", "48x32",
                 "--eye", "0,0,2", "--fov", "30", "--model-size", "2", "--mesh",
                 f"{mesh}:frame=model:scale=0.001:translate=0,0,0.25:color=0,1,0"]) == 0
    rgba = OpenEXR.File(str(out)).channels()["RGBA"].pixels
    assert rgba[16, 32, 1] > 0.5 and rgba[16, 32, 0] == 0 and rgba[16, 40, 0] > 0.5
    capsys.readouterr()
    assert main(["render", str(slab_store.path), "-o", str(out), "--mesh",
                 f"{mesh}:colour=1,0,0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lfsim: error: --mesh") and err.count("\n") == 1
    assert main(["render", str(slab_store.path), "-o", str(out), "--mesh",
                 str(tmp_path / "missing.obj")]) == 2
    assert "not found" in capsys.readouterr().err


@pytest.mark.slow
def test_lightfield_and_observe_commands_draw_meshes(slab_store, tmp_path):
    """About 40 s on 2 cores with a cold kernel cache (the observer compiles its kernels)."""
    import json

    import OpenEXR

    from lfsim.cli import main
    from lfsim.display_model.exr import read_lightfield

    mesh, spec = _plate(tmp_path)
    lf = tmp_path / "lf.exr"
    assert main(["lightfield", str(slab_store.path), "--display", "small", "-o", str(lf),
                 "--size", "16x12", "--frames", "1", "--mesh", spec]) == 0
    images, _, _, headers = read_lightfield(lf)
    assert images[3][..., 1].max() > 0.5                       # green in a view
    record = json.loads(headers[0]["lfsim.render"])["renderer"]["overlay"]
    assert record["cursor"] is None and record["meshes"][0]["source"] == str(mesh)
    assert record["meshes"][0]["transform"][2][3] == 0.5 and record["meshes"][0]["occludes"]
    # observe redraws the recorded mesh in the ideal view (the prediction sees it in the images)
    assert main(["observe", str(lf), "--store", str(slab_store.path), "--eye", "0,0,1.5",
                 "-o", str(tmp_path / "eyes"), "--size", "32x18", "--no-flip"]) == 0
    ideal = OpenEXR.File(str(tmp_path / "eyes" / "eye_00_ideal.exr")).channels()["RGBA"].pixels
    assert ideal[9, 16, 1] > 0.5 and ideal[9, 16, 0] < 0.05     # the green plate, centre
