"""``lfsim observe --video``: the eyes in order as H.264, predicted beside ideal."""

from __future__ import annotations

from lfsim.cli import main
from lfsim.sequence.video import read_video


def test_eye_path_video(neghip_store, tmp_path):
    eyes = [f"{x:g},0.05,1.5" for x in (-0.2, 0.0, 0.2)]
    video = tmp_path / "walk.mp4"
    assert main(["observe", "--store", str(neghip_store.path), "--display", "small",
                 "--tf", "moderately_opaque", *[f"--eye={e}" for e in eyes],
                 "--size", "40x24", "--projector-size", "32x18", "--no-flip",
                 "-o", str(tmp_path / "out"), "--video", str(video)]) == 0
    frames = read_video(video)
    assert len(frames) == 3 and frames[0].shape == (24, 80, 3)   # predicted | ideal
    assert not any(p.name.endswith(".mp4") for p in (tmp_path / "out").iterdir())


def test_bad_video_name_exits_2_before_work(neghip_store, tmp_path, capsys):
    assert main(["observe", "--store", str(neghip_store.path), "--display", "small",
                 "--eye", "0,0,1.5", "-o", str(tmp_path / "out"),
                 "--video", str(tmp_path / "walk.gif")]) == 2
    assert ".mp4" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
