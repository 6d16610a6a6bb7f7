"""A sequence file names each field of view by its axis: ``[camera]`` and keyframe ``camera``
keys ``fov_y_deg`` (vertical), ``[eye]`` ``fov_x_deg`` (horizontal). The old ``fov_deg`` still
reads as before, with one warning line naming its axis; both keys at once, a bad value or a wrong
axis is a one-line error (exit 2 on the command line, nothing written)."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.errors import LfsimError
from lfsim.sequence import CameraPose, frame_states, load_sequence
from lfsim.sequence.runner import _Desktop

CAMERA = "[camera]\nwidth = 32\nheight = 24\n"
EYE = ('mode = "lightfield"\n[display]\npreset = "small"\n[[keyframe]]\ntime = 0\n'
       'eye = [0.0, 0.0, 1.5]\n[eye]\nwidth = 40\nheight = 20\n')


def _old(write_seq, body: str, words: str):
    """The spec of ``body`` (old key), asserting one one-line deprecation warning with ``words``."""
    with pytest.deprecated_call() as record:
        spec = load_sequence(write_seq(body))
    messages = [str(w.message) for w in record if issubclass(w.category, DeprecationWarning)]
    assert len(messages) == 1 and "\n" not in messages[0], messages
    assert words in messages[0], messages[0]
    return spec


def test_camera_table_new_key_is_the_old_vertical_fov(write_seq, m):
    new = load_sequence(write_seq(CAMERA + "fov_y_deg = 35\n"))
    old = _old(write_seq, CAMERA + "fov_deg = 35\n",
               "[camera] fov_deg is the vertical field of view; write fov_y_deg "
               "(fov_deg is deprecated)")
    assert new.camera == old.camera == {"width": 32, "height": 24, "fov_y_deg": 35.0}
    cam_new, cam_old = frame_states(new)[0].camera, frame_states(old)[0].camera
    assert cam_new == cam_old and cam_new.fov_y_deg == 35.0
    # the runner's rays for it: the same for both files, and vertical by the pixel-ray equation
    # (lfsim.camera): the top-left pixel centre looks along x = (1/W - 1) t_x,
    # y = (1 - 1/H) t_y, z = -1 from (0, 0, 2) to the origin, t_y = tan(35°/2), t_x = t_y W / H
    desktop = types.SimpleNamespace(size=(32, 24), m=m)
    d_new, d_old = (np.array(_Desktop.rays(desktop, frame_states(s)[0])[0].direction)
                    for s in (new, old))                       # (3, W H), row by row
    np.testing.assert_array_equal(d_new, d_old)
    t_y = math.tan(math.radians(35.0) / 2)
    top_left = d_new[:, 0]
    np.testing.assert_allclose(top_left / -top_left[2],
                               [(1 / 32 - 1) * t_y * 32 / 24, (1 - 1 / 24) * t_y, -1.0],
                               rtol=1e-5)


def test_camera_default_and_new_key_warn_nothing(write_seq):
    spec = load_sequence(write_seq(CAMERA))          # filterwarnings: a warning would fail here
    assert spec.camera["fov_y_deg"] == 30.0


def test_keyframe_camera_new_key_is_the_old_vertical_fov(write_seq):
    body = ("fps = 4\nduration = 1.0\n" + CAMERA
            + "[[keyframe]]\ntime = 0\ncamera = {{ position = [0, 0, 2], {k} = 20 }}\n"
            + "[[keyframe]]\ntime = 1\ncamera = {{ position = [0, 0, 3], {k} = 40 }}\n")
    new = load_sequence(write_seq(body.format(k="fov_y_deg")))
    with pytest.deprecated_call() as record:
        old = load_sequence(write_seq(body.format(k="fov_deg")))
    messages = [str(w.message) for w in record]
    assert len(messages) == 2 and all(
        "camera fov_deg is the vertical field of view; write fov_y_deg" in s for s in messages)
    assert [k.value for k in new.tracks["camera"]] == [k.value for k in old.tracks["camera"]]
    # linear in time between the keys: 20, 25, 30, 35 degrees at t = 0, 0.25, 0.5, 0.75 s
    assert [s.camera.fov_y_deg for s in frame_states(new)] == pytest.approx([20, 25, 30, 35])
    assert [s.camera for s in frame_states(new)] == [s.camera for s in frame_states(old)]


def test_eye_table_new_key_is_the_old_horizontal_fov(write_seq):
    new = load_sequence(write_seq(EYE + "fov_x_deg = 25\n"))
    old = _old(write_seq, EYE + "fov_deg = 25\n",
               "[eye] fov_deg is the horizontal field of view; write fov_x_deg "
               "(fov_deg is deprecated)")
    assert new.eye == old.eye == {"width": 40, "height": 20, "fov_x_deg": 25.0}
    assert load_sequence(write_seq(EYE)).eye["fov_x_deg"] is None    # automatic: fits the screen


@pytest.mark.parametrize("body, words", [
    (CAMERA + "fov_deg = 30\nfov_y_deg = 30\n", "[camera]: gives both fov_deg and fov_y_deg"),
    (CAMERA + "[[keyframe]]\ntime = 0\ncamera = { fov_deg = 20, fov_y_deg = 20 }\n",
     "keyframe 1: camera: gives both fov_deg and fov_y_deg"),
    (EYE + "fov_deg = 20\nfov_x_deg = 20\n", "[eye]: gives both fov_deg and fov_x_deg"),
])
def test_both_keys_are_one_line_errors(write_seq, body, words):
    with pytest.raises(LfsimError) as e:
        load_sequence(write_seq(body))
    msg = str(e.value)
    assert words in msg and "keep one" in msg and "\n" not in msg, msg


@pytest.mark.parametrize("body, words", [
    (CAMERA + 'fov_y_deg = "wide"\n', "camera.fov_y_deg='wide' must be a finite number"),
    (CAMERA + "fov_y_deg = true\n", "camera.fov_y_deg=True"),
    (CAMERA + "fov_y_deg = 180\n", "in (0, 180)"),
    (CAMERA + "[[keyframe]]\ntime = 0\ncamera = { fov_y_deg = 0 }\n", "camera.fov_y_deg=0"),
    (EYE + "fov_x_deg = [30]\n", "[eye].fov_x_deg=[30]"),
    # the other axis is not a key of the table (it follows from the image's aspect)
    (CAMERA + "fov_x_deg = 40\n", "unknown key fov_x_deg"),
    (CAMERA + "[[keyframe]]\ntime = 0\ncamera = { fov_x_deg = 40 }\n", "unknown key fov_x_deg"),
    (EYE + "fov_y_deg = 20\n", "unknown key fov_y_deg"),
    (CAMERA + "fov = 40\n", "unknown key fov; accepted: fov_y_deg, height, width"),  # not fov_deg
])
def test_bad_fov_values_and_keys_are_one_line_errors(write_seq, body, words):
    with pytest.raises(LfsimError) as e:
        load_sequence(write_seq(body))
    msg = str(e.value)
    assert words in msg and "\n" not in msg, msg


def test_old_key_with_a_bad_value_warns_then_errors(write_seq):
    with pytest.deprecated_call(), pytest.raises(LfsimError, match=r"camera\.fov_deg=200"):
        load_sequence(write_seq(CAMERA + "fov_deg = 200\n"))


def test_camera_pose_field_is_fov_y_deg():
    assert CameraPose(fov_y_deg=20) == CameraPose((0, 0, 2), (0, 0, 0), (0, 1, 0), 20)
    assert CameraPose().fov_y_deg == 30.0
    with pytest.deprecated_call(match="CameraPose.fov_deg=.*vertical.*fov_y_deg"):
        pose = CameraPose(fov_deg=20)
    assert pose == CameraPose(fov_y_deg=20)
    with pytest.deprecated_call(match="CameraPose.fov_deg is the vertical"):
        assert pose.fov_deg == 20
    with pytest.raises(LfsimError, match="give fov_y_deg only"):
        CameraPose(fov_y_deg=20, fov_deg=20)


# -- the command line -------------------------------------------------------------------------
def _cli(tmp_path, write_seq, body: str, capsys):
    seq = write_seq("fps = 1\nduration = 1.0\npsnr_every = 0\n" + body
                    + "[working_set]\nvoxels_per_pixel = 4.0\ncache_bytes = 8_000_000\n")
    before = sorted(p.name for p in tmp_path.iterdir())
    status = main(["sequence", str(seq), "-o", str(tmp_path / "out"), "--no-progress"])
    return status, capsys.readouterr().err.strip(), before


def test_cli_old_key_runs_and_warns_in_one_line(tmp_path, write_seq, capsys):
    status, err, _ = _cli(tmp_path, write_seq, "[camera]\nwidth = 16\nheight = 12\nfov_deg = 35\n",
                          capsys)
    assert status == 0 and (tmp_path / "out" / "stats.json").exists()
    assert err == ("lfsim: warning: " + str(tmp_path / "seq.toml") + ": [camera] fov_deg is the "
                   "vertical field of view; write fov_y_deg (fov_deg is deprecated)"), err


def test_cli_both_keys_exit_2_one_line_nothing_written(tmp_path, write_seq, capsys):
    status, err, before = _cli(tmp_path, write_seq,
                               "[camera]\nwidth = 16\nheight = 12\nfov_deg = 35\nfov_y_deg = 35\n",
                               capsys)
    assert status == 2 and err.startswith("lfsim: error: ") and "\n" not in err, err
    assert "gives both fov_deg and fov_y_deg" in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_keyframe_camera_without_a_fov_takes_the_camera_tables(write_seq):
    body = ("fps = 4\nduration = 1.0\n[camera]\nwidth = 32\nheight = 24\nfov_y_deg = 45\n"
            "[[keyframe]]\ntime = 0\ncamera = { position = [0, 0, 2] }\n"
            "[[keyframe]]\ntime = 1\ncamera = { position = [0, 0, 3], fov_y_deg = 25 }\n")
    spec = load_sequence(write_seq(body))
    assert [k.value.fov_y_deg for k in spec.tracks["camera"]] == [45.0, 25.0]
    no_table = load_sequence(write_seq(body.replace("fov_y_deg = 45\n", "")))
    assert no_table.tracks["camera"][0].value.fov_y_deg == 30.0     # the [camera] default
