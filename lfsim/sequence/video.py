"""H.264 video through PyAV (its wheel ships FFmpeg with libx264; no system ffmpeg needed).

Frames are ``(H, W, 3)`` uint8 sRGB (:func:`lfsim.display_model.contact_sheet.to_srgb8`) or
``(H, W, 4)`` float linear premultiplied RGBA (converted the same way). H.264 in yuv420p needs
even sizes: odd widths/heights are padded by one edge column/row. The file is written under a
temporary name and renamed when complete, so a failed encode leaves nothing behind.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .._atomic import temp_sibling
from ..errors import LfsimError

CODEC = "libx264"
SUFFIXES = (".mp4", ".mkv", ".mov")


def check_video_path(path) -> Path:
    """Refuse a video path that cannot be written (before any rendering)."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise LfsimError(f"--video {path}: use a {', '.join(SUFFIXES)} file name")
    if not path.parent.is_dir():
        raise LfsimError(f"--video {path}: folder {path.parent} does not exist")
    if path.is_dir():
        raise LfsimError(f"--video {path} is a folder; give a file name")
    return path


def to_rgb8(frame: np.ndarray) -> np.ndarray:
    from ..display_model.contact_sheet import to_srgb8

    a = np.asarray(frame)
    if a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3:
        return a
    if a.ndim == 3 and a.shape[2] in (3, 4) and np.issubdtype(a.dtype, np.floating):
        return to_srgb8(a[..., :3])
    raise LfsimError(f"a video frame is (H, W, 3) uint8 or (H, W, 3|4) float, got {a.dtype} "
                     f"{a.shape}")


def write_video(frames: Iterable[np.ndarray], path, fps: float, *, crf: int = 18) -> int:
    """Encode ``frames`` (all the same size) as H.264 at ``fps``; returns the frame count."""
    import av

    path = check_video_path(path)
    if not (np.isfinite(fps) and fps > 0):
        raise LfsimError(f"video fps {fps!r} must be > 0")
    tmp = temp_sibling(path)
    n, size = 0, None
    try:
        with av.open(str(tmp), mode="w", format=_format(path)) as out:
            stream = None
            for frame in frames:
                rgb = _even(to_rgb8(frame))
                if stream is None:
                    size = rgb.shape[:2]
                    stream = out.add_stream(CODEC, rate=_rate(fps))
                    stream.width, stream.height = size[1], size[0]
                    stream.pix_fmt = "yuv420p"
                    stream.options = {"crf": str(int(crf))}
                elif rgb.shape[:2] != size:
                    raise LfsimError(f"video frame {n} is {rgb.shape[1]}x{rgb.shape[0]}, the "
                                     f"first was {size[1]}x{size[0]}")
                for packet in stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                    out.mux(packet)
                n += 1
            if stream is None:
                raise LfsimError(f"--video {path}: no frames to write")
            for packet in stream.encode():
                out.mux(packet)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return n


def read_video(path) -> list[np.ndarray]:
    """Decode every frame as ``(H, W, 3)`` uint8 RGB (tests, inspection)."""
    import av

    with av.open(str(path)) as f:
        return [fr.to_ndarray(format="rgb24") for fr in f.decode(video=0)]


def _even(rgb: np.ndarray) -> np.ndarray:
    h, w = rgb.shape[:2]
    if h % 2 or w % 2:
        rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(rgb)


def _rate(fps: float):
    from fractions import Fraction
    return Fraction(fps).limit_denominator(1001)


def _format(path: Path) -> str:
    return {".mp4": "mp4", ".mkv": "matroska", ".mov": "mov"}[path.suffix.lower()]
