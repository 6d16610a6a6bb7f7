"""H.264 video written through PyAV and read back."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.sequence.video import read_video, write_video


def psnr8(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return np.inf if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


def frames(n=12, w=64, h=48):
    """Smooth moving gradients (codec-friendly, unlike noise)."""
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    for t in range(n):
        rgb = np.stack([0.5 + 0.4 * np.sin(4 * x + t / 4), 0.2 + 0.6 * y,
                        0.5 + 0.4 * np.cos(3 * (x + y) - t / 5)], -1)
        yield np.round(rgb * 255).astype(np.uint8)


def test_video_round_trip(tmp_path):
    path = tmp_path / "v.mp4"
    written = list(frames())
    assert write_video(iter(written), path, fps=24) == 12
    back = read_video(path)
    assert len(back) == 12 and back[0].shape == (48, 64, 3)
    import av
    with av.open(str(path)) as f:
        assert f.streams.video[0].codec_context.name == "h264"
    assert min(psnr8(a, b) for a, b in zip(written, back)) > 30
    assert list(tmp_path.iterdir()) == [path]                 # no temporary left


def test_odd_size_float_frames_are_padded(tmp_path):
    path = tmp_path / "odd.mp4"
    rgba = np.full((7, 9, 4), 0.5, np.float32)
    write_video([rgba] * 3, path, fps=10)
    back = read_video(path)
    assert back[0].shape == (8, 10, 3)


def test_bad_video_path_or_sizes_write_nothing(tmp_path):
    with pytest.raises(LfsimError, match="folder"):
        write_video(frames(2), tmp_path / "no" / "v.mp4", fps=10)
    with pytest.raises(LfsimError, match=".mp4"):
        write_video(frames(2), tmp_path / "v.gif", fps=10)
    mixed = [np.zeros((8, 8, 3), np.uint8), np.zeros((10, 8, 3), np.uint8)]
    with pytest.raises(LfsimError, match="first was"):
        write_video(mixed, tmp_path / "v.mp4", fps=10)
    assert list(tmp_path.iterdir()) == []
