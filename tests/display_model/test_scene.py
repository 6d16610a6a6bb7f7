"""Scene files (:mod:`lfsim.display_model.scene`): validation, round trip, flag precedence, and the
scene reaching the image (render vs the Python API, light-field EXR -> observe)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.display_model.scene import Scene
from lfsim.errors import LfsimError

SCENES = sorted((Path(__file__).resolve().parents[2] / "experiments" / "scenes").glob("*.toml"))
CLIP = {"type": "clip_plane", "normal": [0.0, 0.0, 1.0], "point": [0.0, 0.0, 0.05],
        "thickness": 0.02}


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _clip_scene(tmp_path: Path) -> Path:
    """A scene file whose only key is the :data:`CLIP` enhancer."""
    return _write(tmp_path / "clip.toml", "[[enhancer]]\n" + "".join(
        f"{k} = {json.dumps(v)}\n" for k, v in CLIP.items()))


# -- files ---------------------------------------------------------------------------------------
def test_scenes_are_shipped():
    names = {p.stem for p in SCENES}
    assert {"dvr", "clip_context", "probe", "mimda_bandpicker", "layers", "refraction"} <= names


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_shipped_scene_round_trips_and_builds(path):
    scene = Scene.load(path)
    assert Scene.from_dict(scene.to_dict(), "again") == scene
    assert len(scene.chain()) == len(scene.enhancers)
    assert (scene.compositor_object() is None) == (scene.compositor == "dvr")
    scene.transfer_function()


def test_keys_reach_the_objects(tmp_path):
    scene = Scene.load(_write(tmp_path / "s.toml", """
tf = "ct_bone"
compositor = "mimda"
gamma = 0.7
refraction = true
multilevel = false
[shading]
ambient = 0.5
light = [0, 0, 1]
[[enhancer]]
type = "clip_plane"
normal = [0, 0, 1]
[[enhancer]]
type = "probe"
radius = 0.1
[cursor]
position = [0, 0, 0.05]
"""))
    from lfsim.renderer.enhancers import ClipPlane, Probe

    s = scene.render_settings()
    assert (s.refraction, s.multilevel, s.ambient, s.light) == (True, False, 0.5, (0, 0, 1))
    assert scene.compositor_object().gamma == 0.7
    assert [type(e) for e in scene.chain()] == [ClipPlane, Probe]   # in file order
    assert scene.chain()[1].radius == 0.1
    assert scene.transfer_function().name == "ct_bone"
    assert len(scene.overlay().glyphs) > 0 and scene.overlay_depth is False


# -- errors --------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, words", [
    ("colour = 1", ["unknown key colour"]),
    ("gamma = 0.5", ["gamma", "mimda"]),
    ('compositor = "mimda"\ngamma = 1.0', ["gamma=1.0", "[0, 1)"]),
    ("refraction = 1", ["refraction=1", "true or false"]),
    ("[shading]\nambient = true", ["shading.ambient=True", "number"]),
    ("[shading]\nglow = 1.0", ["shading.glow"]),
    ("[cursor]\nposition = [0, 0]", ["cursor.position"]),
    ('[[enhancer]]\ntype = "clip_plane"\nthickness = true', ["enhancer[0]", "thickness=True"]),
    ('[[enhancer]]\ntype = "clip_plane"\nf_low = 0.95', ["enhancer[0]", "f_low"]),
    ('[[enhancer]]\ntype = "clip_plane"\nnormall = [0, 0, 1]', ["enhancer[0]", "normall"]),
    ('[[enhancer]]\ntype = "lens"', ["enhancer[0].type", "clip_plane"]),
    ('tf = "no_such_tf"', ["s.toml: tf"]),
    ('[[mesh]]\nsource = "missing.stl"', ["mesh[0].source", "no such mesh"]),
])
def test_bad_scene_is_one_line_naming_the_key(tmp_path, text, words):
    path = _write(tmp_path / "s.toml", text)
    with pytest.raises(LfsimError) as e:
        Scene.load(path)
    message = str(e.value)
    assert "\n" not in message and str(path) in message
    for w in words:
        assert w in message


def test_bad_scene_exits_2_from_the_cli_writing_nothing(neghip_store, tmp_path, capsys):
    scene = _write(tmp_path / "s.toml", "[shading]\nambient = true\n")
    out = tmp_path / "x.png"
    assert main(["render", str(neghip_store.path), "-o", str(out), "--scene", str(scene),
                 "--size", "8x8"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfsim: error:") and "shading.ambient" in err and "\n" not in err
    assert not out.exists()


# -- precedence ----------------------------------------------------------------------------------
def test_flags_override_scene_keys_and_are_recorded(tmp_path):
    scene = Scene.from_dict({"tf": "ct_bone", "cursor": {"position": [0, 0, 0]}})
    args = argparse.Namespace(tf="mri_head", cursor=(0.1, 0.0, 0.0), cursor_size=0.02,
                              overlay_depth=True, mesh=[])
    got = scene.apply_flags(args)
    assert got.tf == "mri_head" and got.transfer_function().name == "mri_head"
    assert got.cursor == {"position": (0.1, 0.0, 0.0), "size": 0.02, "depth_clips_volume": True}
    assert got.overridden == ("tf (--tf)", "cursor (--cursor)")
    assert got.record(got.transfer_function())["overridden"] == list(got.overridden)
    untouched = scene.apply_flags(argparse.Namespace(tf=None, cursor=None, mesh=[]))
    assert untouched == scene and untouched.overridden == ()


def _render(store, out: Path, *extra) -> np.ndarray:
    import OpenEXR

    assert main(["render", str(store.path), "-o", str(out), "--size", "24x16", "-q",
                 *extra]) == 0
    with OpenEXR.File(str(out)) as f:
        return np.array(f.channels()["RGBA"].pixels)


def test_tf_flag_beats_the_scene_tf(neghip_store, tmp_path):
    scene = _write(tmp_path / "s.toml", 'tf = "ct_bone"\n')
    stats = tmp_path / "stats.json"
    flag = _render(neghip_store, tmp_path / "a.exr", "--scene", str(scene), "--tf", "mri_head",
                   "--stats", str(stats))
    plain = _render(neghip_store, tmp_path / "b.exr", "--tf", "mri_head")
    by_scene = _render(neghip_store, tmp_path / "c.exr", "--scene", str(scene))
    assert np.array_equal(flag, plain) and not np.array_equal(by_scene, plain)
    recorded = json.loads(stats.read_text())["scene"]             # the override is recorded
    assert recorded["overridden"] == ["tf (--tf)"] and recorded["tf"]["name"] == "mri_head"


def test_clip_plane_scene_equals_the_python_api(neghip_store, tmp_path):
    """``lfsim render --scene`` with a clip plane is bit-identical to VolumeRenderer with the
    same ClipPlane (and differs from the render without it)."""
    from lfsim import backend
    from lfsim.renderer import VolumeRenderer
    from lfsim.renderer.camera import PinholeCamera, oriented, view_rotation
    from lfsim.renderer.octree.cut import View
    from lfsim.renderer.enhancers import ClipPlane
    from lfsim.renderer.kernel.raycaster import RenderSettings
    from lfsim.renderer.rays import VolumeGeometry
    from lfsim.renderer.tf.transfer_function import TransferFunction

    scene = _clip_scene(tmp_path)
    cli = _render(neghip_store, tmp_path / "clip.exr", "--scene", str(scene))
    plain = _render(neghip_store, tmp_path / "plain.exr")

    src = neghip_store.manifest["source"]
    geometry = oriented(VolumeGeometry.centred(neghip_store.layout.shape, src["spacing_xyz"], 1.0),
                        view_rotation(src.get("orientation"), src.get("space")))
    cam = PinholeCamera(position=(0, 0, 2.2), target=(0, 0, 0), up=(0, 1, 0), fov_y_deg=30,
                        width=24, height=16)
    m = backend.array_module()
    clip = ClipPlane(normal=(0, 0, 1), point=(0, 0, 0.05), thickness=0.02)
    with VolumeRenderer(neghip_store, TransferFunction.load("moderately_opaque"), geometry,
                        settings=RenderSettings(), enhancers=(clip,), module=m) as r:
        rays, views = cam.rays(m), [View.of_camera(cam)]
        api = r.converge(rays, views)[-1].output.image(24, 16)
    assert np.array_equal(cli, np.asarray(api, np.float32))
    assert not np.array_equal(cli, plain)


# -- the scene in the light-field record, and observe ----------------------------------------------
def test_lightfield_scene_is_recorded_and_observe_uses_it(neghip_store, tmp_path):
    scene = _clip_scene(tmp_path)
    common = ["--projector-size", "32x18", "-q"]
    observe = ["--eye", "0,0.05,1.5", "--eye-size", "40x24", "--no-flip", *common[-1:]]
    lf = tmp_path / "lf.exr"
    assert main(["lightfield", str(neghip_store.path), "--display", "small", "--scene",
                 str(scene), "-o", str(lf), *common]) == 0

    from lfsim.display_model.exr import read_lightfield, read_render_record

    record = read_render_record(lf, read_lightfield(lf)[3])
    assert record.scene().chain()[0].thickness == 0.02

    assert main(["observe", str(lf), "--store", str(neghip_store.path), "-o",
                 str(tmp_path / "a"), *observe]) == 0
    assert main(["observe", "--store", str(neghip_store.path), "--display", "small", "--scene",
                 str(scene), "-o", str(tmp_path / "b"), *observe, *common[:2]]) == 0
    a, b = (json.loads((tmp_path / d / "metrics.json").read_text()) for d in "ab")
    for metric in ("psnr", "ssim"):
        assert a["eyes"][0][metric] == b["eyes"][0][metric]
    for m in (a, b):                   # the ideal view was rendered with the clip plane
        assert m["renderer"]["scene"]["enhancer"][0]["thickness"] == 0.02

    # a scene that contradicts the EXR's is an error before any work
    dvr = _write(tmp_path / "dvr.toml", 'compositor = "dvr"\n')
    assert main(["observe", str(lf), "--store", str(neghip_store.path), "--scene", str(dvr),
                 "-o", str(tmp_path / "c"), *observe]) == 2
    assert not (tmp_path / "c").exists()


def test_render_help_names_the_tools(capsys):
    with pytest.raises(SystemExit):
        main(["render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for word in ("--scene", "clip_plane", "probe", "band_picker", "view_layer", "mimda",
                 "experiments/scenes/"):
        assert word in text


# -- sequence and study specs ----------------------------------------------------------------------
def _sequence(tmp_path, store, body: str) -> Path:
    return _write(tmp_path / "seq.toml", f'store = "{store.path}"\nfps = 4\nduration = 0.5\n'
                  'psnr_every = 0\n[camera]\nwidth = 16\nheight = 12\n[working_set]\n'
                  'voxels_per_pixel = 4.0\n' + body)


def test_sequence_takes_a_scene_table_and_its_own_keys_win(neghip_store, tmp_path):
    from lfsim.sequence.spec import load_sequence

    spec = load_sequence(_sequence(tmp_path, neghip_store, """
[render]
ambient = 0.4
[scene]
tf = "ct_bone"
multilevel = false
[scene.shading]
ambient = 0.1
diffuse = 0.5
[[scene.enhancer]]
type = "clip_plane"
normal = [0, 0, 1]
"""))
    assert spec.tf.name == "ct_bone"
    assert (spec.render.multilevel, spec.render.ambient, spec.render.diffuse) == (False, 0.4, 0.5)
    (key,) = spec.tracks["tools"]
    assert key.time == 0.0 and key.value[0]["type"] == "clip_plane"

    bad = _sequence(tmp_path, neghip_store, '[scene]\ncompositor = "mimda"\n')
    with pytest.raises(LfsimError, match="mimda"):
        load_sequence(bad)
    bad = _sequence(tmp_path, neghip_store, "[scene]\n[scene.shading]\nambient = true\n")
    with pytest.raises(LfsimError, match=r"scene\.shading\.ambient"):
        load_sequence(bad)


def test_sequence_command_with_a_scene_file(neghip_store, tmp_path):
    scene = _clip_scene(tmp_path)
    seq = _sequence(tmp_path, neghip_store, "")
    assert main(["sequence", str(seq), "--scene", str(scene), "-o", str(tmp_path / "out"),
                 "--no-progress", "-q"]) == 0
    assert json.loads((tmp_path / "out" / "stats.json").read_text())["frames"] == 2


STUDY = """
[volume]
store = "{store}"
[display]
preset = "small"
[display.set]
"projectors.resolution" = [16, 12]
[observers]
kind = "list"
positions = [[0, 0.1, 2.0]]
resolution = [16, 9]
"""


def test_study_takes_a_scene_and_its_tasks_render_with_it(neghip_store, tmp_path):
    import tomllib

    from lfsim.renderer.enhancers import ClipPlane
    from lfsim.renderer.kernel.mimda import MImDA
    from lfsim.study import tasks
    from lfsim.study.spec import parse_study

    _write(tmp_path / "s.toml", 'tf = "ct_bone"\ncompositor = "mimda"\ngamma = 0.3\n'
                   '[[enhancer]]\ntype = "clip_plane"\n')
    study = _write(tmp_path / "study.toml",
                   'scene = "s.toml"\n' + STUDY.format(store=neghip_store.path))
    spec = parse_study(tomllib.loads(study.read_text()), study)
    assert spec.tf == "ct_bone" and spec.document["scene"]["gamma"] == 0.3
    tasks.close_renderers()
    try:
        config = spec.configurations()[0]
        lf = tasks._renderer(spec, config, spec.display_for(config), spec.tf_for(config))
        assert [type(e) for e in lf.renderer.caster.chain.enhancers] == [ClipPlane]
        assert isinstance(lf.renderer.caster.compositor, MImDA)
    finally:
        tasks.close_renderers()
    inline = tomllib.loads(STUDY.format(store=neghip_store.path))
    inline["scene"] = {"gamma": 0.3}
    with pytest.raises(LfsimError, match=r"scene\.gamma"):
        parse_study(inline, study)


def test_dash_d_sets_scene_keys_over_the_file(tmp_path):
    from lfsim.commands._args import scene_from_args

    path = _write(tmp_path / "s.toml", 'compositor = "mimda"\ngamma = 0.8\n')
    args = argparse.Namespace(scene=str(path), overrides=["scene.gamma=0.3", "tf.name=x"],
                              override_targets=("tf", "scene"), tf=None, cursor=None, mesh=[])
    scene = scene_from_args(args)
    assert scene.gamma == 0.3 and scene.overridden == ("gamma (-D)",)
    args.overrides = ["scene.gamma=true"]
    with pytest.raises(LfsimError, match=r"gamma=True"):
        scene_from_args(args)
    args.scene, args.overrides = None, ["scene.refraction=true"]    # no file: on the defaults
    assert scene_from_args(args).render_settings().refraction is True
