"""Sequence files: what they hold, and one-line errors for everything that is wrong."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.sequence.spec import load_sequence

GOOD = """
fps = 20
reconstruction = "quincunx"
[quincunx]
low = 0.02
high = 0.2
[camera]
width = 32
height = 24
[[keyframe]]
time = 0.0
model = { quaternion = [0, 0, 0, 1], scale = 0.8 }
camera = { position = [0, 0, 2] }
tf = "transparent"
[[keyframe]]
time = 0.5
model = { rotation_deg = [0, 90, 0] }
tools = [ { type = "probe", centre = [0, 0, 0], radius = 0.1 } ]
"""


def test_a_good_file(write_seq):
    spec = load_sequence(write_seq(GOOD))
    assert spec.fps == 20 and spec.duration == 0.5 and spec.n_frames == 10
    assert spec.reconstruction.low == 0.02 and spec.camera["width"] == 32
    assert [k.time for k in spec.tracks["model"]] == [0.0, 0.5]
    # rotation_deg [0, 90, 0] about y, as a quaternion: (0, sin 45°, 0, cos 45°)
    np.testing.assert_allclose(spec.tracks["model"][1].value.quaternion,
                               [0, np.sqrt(0.5), 0, np.sqrt(0.5)], atol=1e-12)
    assert spec.tracks["tf"][0].value.name == "transparent"
    np.testing.assert_allclose(spec.times(), np.arange(10) / 20)


@pytest.mark.parametrize("body, words", [
    ("fsp = 3\n", "unknown key fsp"),
    ("[scene]\ncolour = 1\n", "scene.colour"),
    ("mode = \"vr\"\n", "mode"),
    ("fps = 0\n", "fps"),
    ("[camera]\nwidth = 1\n", "camera.width"),
    ("[render]\nstep = 9\n", "step"),
    ("[quincunx]\nlow = 0.1\n", "reconstruction"),
    ("reconstruction = \"quincunx\"\n[quincunx]\nlow = 0.3\nhigh = 0.2\n", "low"),
    ("[[keyframe]]\ntime = 1.0\n[[keyframe]]\ntime = 0.5\n", "times must increase"),
    ("[[keyframe]]\nmodel = {}\n", "missing time"),
    ("[[keyframe]]\ntime = 0\nmodel = { quaternion = [0, 0, 0, 2] }\n", "unit quaternion"),
    ("[[keyframe]]\ntime = 0\nmodel = { quaternion = [0, 0, 1] }\n", "4 finite numbers"),
    ("[[keyframe]]\ntime = 0\nmodel = { scael = 1 }\n", "scael"),
    ("[[keyframe]]\ntime = 0\ncamera = { position = [0, 0, 0] }\n", "target equals"),
    ("[[keyframe]]\ntime = 0\ntools = [ { type = \"drill\" } ]\n", "unknown enhancer type"),
    ("[[keyframe]]\ntime = 0\ntools = [ { type = \"probe\", radius = -1 } ]\n", "radius"),
    ("[[keyframe]]\ntime = 0\ntf = \"no_such\"\n", "preset"),
    ("mode = \"lightfield\"\n[[keyframe]]\ntime = 0\ncamera = { fov_y_deg = 20 }\n", "desktop"),
    ("[display]\npreset = \"holovizio72\"\n", "lightfield"),
    ("[tracker]\nfile = \"nope.csv\"\nmap = { a = \"model\" }\n", "does not exist"),
    ("[tracker]\nfile = \"seq.toml\"\nmap = { a = \"wall\" }\n", "targets are"),
])
def test_bad_files_are_one_line_errors(write_seq, body, words):
    with pytest.raises(LfsimError) as e:
        load_sequence(write_seq(body))
    msg = str(e.value)
    assert words in msg and "\n" not in msg, msg


def test_store_is_required_and_checked(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text("fps = 10\n")
    with pytest.raises(LfsimError, match="no brick store"):
        load_sequence(path)
    with pytest.raises(LfsimError, match="does not exist"):
        load_sequence(path, store=tmp_path / "missing.lfs")
    path.write_text("fps = [\n")
    with pytest.raises(LfsimError, match="cannot read"):
        load_sequence(path)


def test_tracker_devices_and_tools_checked(write_seq, tmp_path):
    (tmp_path / "log.csv").write_text("time,device,x,y,z,qx,qy,qz,qw,buttons\n"
                                      "0,wand,0,0,0,0,0,0,1,0\n")
    with pytest.raises(LfsimError, match="not in the log"):
        load_sequence(write_seq('[tracker]\nfile = "log.csv"\nmap = { stylus = "model" }\n'))
    with pytest.raises(LfsimError, match="tool 0"):
        load_sequence(write_seq('[tracker]\nfile = "log.csv"\nmap = { wand = "tool:0" }\n'))
    spec = load_sequence(write_seq('[tracker]\nfile = "log.csv"\nmap = { wand = "model" }\n'))
    assert set(spec.tracker.log) == {"wand"}


@pytest.mark.parametrize("body, words", [
    ("[[keyframe]]\ntime = 0\neye = [0, 0, 1.5]\n", "lightfield"),
    (("mode = \"lightfield\"\n[display]\nviews = [0, 1]\n[[keyframe]]\ntime = 0\n"
      "eye = [0, 0, 1.5]\n"), "every projector"),
    ("mode = \"lightfield\"\n[[keyframe]]\ntime = 0\neye = [0, 0, -1]\n", "behind the screen"),
    ("mode = \"lightfield\"\n[eye]\nwidth = 8\n", "no keyframe has an eye"),
])
def test_bad_eye_paths(write_seq, body, words):
    with pytest.raises(LfsimError, match=words):
        load_sequence(write_seq(body))
