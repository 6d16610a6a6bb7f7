"""``lfsim sequence`` on the command line: a good run, and bad input as one line, exit 2,
nothing written."""

from __future__ import annotations

import json

import pytest

from lfsim.cli import main


@pytest.fixture
def store(neghip_store):
    return neghip_store.path


def write(tmp_path, store, body):
    p = tmp_path / "s.toml"
    p.write_text(f'store = "{store}"\n' + body + '\n[camera]\nwidth = 16\nheight = 12\n'
                 '[working_set]\nvoxels_per_pixel = 4.0\ncache_bytes = 8_000_000\n')
    return p


def test_sequence_command_writes_stats_and_video(tmp_path, store, capsys):
    seq = write(tmp_path, store, "fps = 4\nduration = 1.0\npsnr_every = 2\n"
                "reconstruction = \"quincunx\"\n")
    assert main(["sequence", str(seq), "-o", str(tmp_path / "out"), "--video",
                 str(tmp_path / "v.mp4"), "--no-progress"]) == 0
    assert "4 frames" in capsys.readouterr().out
    assert json.loads((tmp_path / "out" / "stats.json").read_text())["frames"] == 4
    assert (tmp_path / "v.mp4").stat().st_size > 0


@pytest.mark.parametrize("body, words", [
    ("fps = -1\n", "fps"),
    ("[[keyframe]]\ntime = 0\nmodel = { quaternion = [1, 1, 0, 0] }\n", "unit quaternion"),
    ("[[keyframe]]\ntime = 1\n[[keyframe]]\ntime = 1\n", "must increase"),
    ("colour = 3\n", "unknown key"),
    ("fps = [\n", "cannot read"),
])
def test_bad_sequence_is_one_line_and_writes_nothing(tmp_path, store, capsys, body, words):
    seq = write(tmp_path, store, body)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["sequence", str(seq), "-o", str(tmp_path / "out"), "--video",
                 str(tmp_path / "v.mp4"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfsim: error: ") and "\n" not in err and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_bad_video_name_is_refused_before_rendering(tmp_path, store, capsys):
    seq = write(tmp_path, store, "fps = 2\n")
    assert main(["sequence", str(seq), "-o", str(tmp_path / "out"), "--video",
                 str(tmp_path / "v.avi"), "--no-progress"]) == 2
    assert ".mp4" in capsys.readouterr().err and not (tmp_path / "out").exists()
