"""``overlap = true``: the working set for the next frame is updated while the kernel runs. The
frames say how long they waited for the kernel, and a still view settles on the converged image
(the update is one frame behind, not wrong)."""

from __future__ import annotations

import json

import pytest

from lfsim.cli import main
from lfsim.sequence import load_sequence, run_sequence

STILL = """
fps = 10
duration = 3.0
psnr_every = 29
[camera]
width = 32
height = 24
[[keyframe]]
time = 0.0
camera = { position = [0.3, 0.25, 1.6] }
"""


@pytest.mark.parametrize("mode", ["desktop", "lightfield"])
def test_a_still_view_settles_on_the_converged_image(write_seq, tmp_path, mode):
    body = "overlap = true\n" + STILL
    if mode == "lightfield":
        body = ('mode = "lightfield"\noverlap = true\nfps = 10\nduration = 3.0\npsnr_every = 29\n'
                '[display]\npreset = "small"\nresolution = [24, 18]\n')
    spec = load_sequence(write_seq(body))
    assert spec.overlap
    run_sequence(spec, tmp_path / "out")
    lines = [json.loads(s) for s in (tmp_path / "out" / "frames.jsonl").read_text().splitlines()]
    assert len(lines) == 30
    assert all(s["wait_ms"] >= 0 for s in lines)          # the kernel was waited for, timed
    assert all(s["render_ms"] is None for s in lines)     # it has no time of its own
    assert "NaN" not in (tmp_path / "out" / "frames.jsonl").read_text()
    last = lines[-1]["psnr_db"]                             # None: identical to the converged
    assert last is None or last > 60, last


def test_overlap_off_by_default_and_must_be_a_bool(write_seq, tmp_path, capsys):
    spec = load_sequence(write_seq(STILL))
    assert not spec.overlap
    run_sequence(spec, tmp_path / "plain")
    first = json.loads((tmp_path / "plain" / "frames.jsonl").read_text().splitlines()[0])
    assert first["wait_ms"] is None and first["render_ms"] > 0
    bad = write_seq('overlap = "yes"\n' + STILL)
    assert main(["sequence", str(bad), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "overlap" in err[0]
    assert not (tmp_path / "o").exists()
