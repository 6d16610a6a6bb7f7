"""Sequences rendered frame by frame: every stat written, quality recovering after a jump, the
light-field mode, tracker-driven poses, and nothing left behind on error."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.sequence import frame_states, load_sequence, read_video, run_sequence

SMALL = """
[camera]
width = 32
height = 24
fov_y_deg = 35
[working_set]
voxels_per_pixel = 4.0
cache_bytes = 16_000_000
"""

FIELDS = {"frame", "time_s", "subframe", "frame_ms", "render_ms", "working_set_ms", "bricks",
          "rss_mb", "interval_ms"}


def test_ten_frames_write_every_stat(write_seq, tmp_path):
    spec = load_sequence(write_seq("""
fps = 10
duration = 1.0
psnr_every = 3
reconstruction = "quincunx"
""" + SMALL + """
[[keyframe]]
time = 0.0
camera = { position = [0.3, 0.25, 1.6] }
tools = [ { type = "probe", centre = [0, 0, 0], radius = 0.15 } ]
[[keyframe]]
time = 1.0
camera = { position = [-0.3, 0.25, 1.4] }
tools = [ { type = "probe", centre = [0.1, 0, 0], radius = 0.15 } ]
"""))
    out, video = tmp_path / "out", tmp_path / "v.mp4"
    summary = run_sequence(spec, out, video=video, save_frames=True)
    lines = [json.loads(s) for s in (out / "frames.jsonl").read_text().splitlines()]
    assert len(lines) == 10 and [s["frame"] for s in lines] == list(range(10))
    for s in lines:
        assert FIELDS <= set(s), FIELDS - set(s)
        assert set(s["bricks"]) >= {"requested", "loaded", "missing"}
        assert s["frame_ms"] > 0 and s["rss_mb"] > 0
    assert [s["frame"] for s in lines if "psnr_db" in s] == [0, 3, 6, 9]
    assert [s["subframe"] for s in lines[:5]] == [0, 1, 2, 3, 0]
    assert json.loads((out / "stats.json").read_text()) == json.loads(json.dumps(summary))
    assert summary["frames"] == 10 and summary["rss_mb"] == {"9": lines[9]["rss_mb"]}
    assert sorted(p.name for p in (out / "frames").iterdir()) == [f"{i:05d}.png" for i in range(10)]
    back = read_video(video)
    assert len(back) == 10 and back[0].shape == (24, 32, 3)


@pytest.mark.parametrize("reconstruction", ["none", "quincunx"])
def test_quality_recovers_after_a_jump(write_seq, tmp_path, reconstruction):
    """The camera jumps at frame 8 and stays: PSNR to the converged render falls, then rises
    frame by frame as the loader catches up (and the quincunx buffer refills) without any frame
    waiting for the disk. (Frames are not paced: 22 frames after the jump leave the loader time
    however fast the kernel is.)"""
    spec = load_sequence(write_seq(f"""
fps = 20
duration = 1.5
psnr_every = 1
reconstruction = "{reconstruction}"
[camera]
width = 48
height = 36
fov_y_deg = 35
[working_set]
voxels_per_pixel = 1.0
cache_bytes = 80_000_000          # 16 MB of 1-byte voxels on the 5-byte CPU gradient atlas
[[keyframe]]
time = 0.0
camera = {{ position = [0.0, 0.0, 8.0] }}
[[keyframe]]
time = 0.35
camera = {{ position = [0.0, 0.0, 8.0] }}
[[keyframe]]
time = 0.4
camera = {{ position = [0.4, 0.3, 0.9] }}
"""))
    run_sequence(spec, tmp_path / "out")
    lines = [json.loads(s) for s in (tmp_path / "out" / "frames.jsonl").read_text().splitlines()]
    p = [np.inf if s["psnr_db"] is None else s["psnr_db"] for s in lines]
    jump = 8                                  # far (coarse bricks) to close up (fine ones)
    assert p[jump] < 30                       # just after the jump: far from converged
    assert max(p[jump:jump + 2]) < 40 < min(p[-4:])
    assert p[-1] > 60                         # converged again (quincunx: exactly, once settled)
    assert lines[jump]["bricks"]["pending"] > 0   # shown while its bricks were still loading


def test_light_field_sequence(write_seq, tmp_path):
    spec = load_sequence(write_seq("""
mode = "lightfield"
fps = 8
duration = 0.5
psnr_every = 2
reconstruction = "quincunx"
[display]
preset = "holovizio72"
resolution = [16, 12]
views = [30, 35, 40]
[working_set]
voxels_per_pixel = 4.0
cache_bytes = 16_000_000
[[keyframe]]
time = 0.0
model = { rotation_deg = [0, 0, 0] }
[[keyframe]]
time = 0.5
model = { rotation_deg = [0, 45, 0] }
"""))
    summary = run_sequence(spec, tmp_path / "out", video=tmp_path / "lf.mp4")
    assert summary["frames"] == 4 and summary["mode"] == "lightfield"
    assert read_video(tmp_path / "lf.mp4")[0].shape == (12, 16, 3)   # the middle view


def test_tracker_drives_the_model_and_a_tool(write_seq, tmp_path):
    s = np.sin(np.pi / 4)
    (tmp_path / "log.csv").write_text(
        "time,device,x,y,z,qx,qy,qz,qw,buttons\n"
        "0.0,wand,0,0,0,0,0,0,1,0\n"
        f"1.0,wand,0.2,0,0,0,{s},0,{s},0\n"
        "0.0,stylus,0,0,0.1,0,0,0,1,0\n"
        "1.0,stylus,0,0,0.3,0,0,0,1,1\n")
    spec = load_sequence(write_seq("""
fps = 2
duration = 1.0
[tracker]
file = "log.csv"
map = { wand = "model", stylus = "tool:0" }
scale = 2.0
[[keyframe]]
time = 0.0
tools = [ { type = "probe", radius = 0.1 } ]
"""))
    st = frame_states(spec)
    np.testing.assert_allclose(st[1].model.position, [0.2, 0, 0])       # 2 · 0.1 m at t = 0.5
    np.testing.assert_allclose(st[1].model.quaternion,
                               [0, np.sin(np.pi / 8), 0, np.cos(np.pi / 8)], atol=1e-12)
    np.testing.assert_allclose(st[1].tools[0]["centre"], [0, 0, 0.4])
    np.testing.assert_allclose(st[1].tools[0]["axis"], [0, 0, -1], atol=1e-12)


def test_existing_output_or_bad_video_path_writes_nothing(write_seq, tmp_path):
    spec = load_sequence(write_seq("fps = 2\nduration = 1.0\npsnr_every = 0\n" + SMALL))
    (tmp_path / "taken").mkdir()
    with pytest.raises(LfsimError, match="already exists"):
        run_sequence(spec, tmp_path / "taken")
    with pytest.raises(LfsimError, match="folder"):
        run_sequence(spec, tmp_path / "out", video=tmp_path / "no" / "v.mp4")
    assert not (tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq.toml", "taken"]


def test_observer_walking_across_the_zone(write_seq, tmp_path):
    """Light field with an eye path: the video shows the predicted view beside the ideal one,
    and every frame reports the eye's PSNR."""
    spec = load_sequence(write_seq("""
mode = "lightfield"
fps = 4
duration = 0.75
psnr_every = 0
[display]
preset = "holovizio72"
resolution = [16, 12]
[eye]
width = 24
height = 14
[working_set]
voxels_per_pixel = 4.0
cache_bytes = 16_000_000
[[keyframe]]
time = 0.0
eye = [-0.2, 0.0, 1.5]
[[keyframe]]
time = 0.5
eye = [0.2, 0.0, 1.5]
"""))
    run_sequence(spec, tmp_path / "out", video=tmp_path / "walk.mp4")
    lines = [json.loads(s) for s in (tmp_path / "out" / "frames.jsonl").read_text().splitlines()]
    assert [s["eye"]["position"][0] for s in lines] == [-0.2, 0.0, 0.2]
    assert all(s["eye"]["psnr_db"] is None or s["eye"]["psnr_db"] > 10 for s in lines)
    assert read_video(tmp_path / "walk.mp4")[0].shape == (14, 48, 3)
