"""All projector images of a light field tiled on one 8-bit sheet, for a glance at the output.

Tile ``k`` (view ``k`` of the stack) sits at row ``k // columns``, column ``k % columns``; its top
left pixel is at ``(y, x) = (pad + row (H' + pad), pad + col (W' + pad))`` where ``H' x W'`` is the
image size after ``downsample``. Tone mapping: premultiplied RGBA is shown over black (its RGB
as is), clamped to [0, 1] and sRGB-encoded (or left linear with ``srgb=False``).
"""

from __future__ import annotations

import math
import os
import secrets
from pathlib import Path
from typing import Sequence

import numpy as np

from ..errors import LfsimError

#: background grey of the gaps between tiles (uint8)
BACKGROUND = 48


def tile_origin(k: int, columns: int, tile_shape: tuple[int, int], pad: int) -> tuple[int, int]:
    """``(y, x)`` of tile ``k``'s top left pixel on the sheet; ``tile_shape`` is ``(H, W)``."""
    (h, w), (row, col) = tile_shape, divmod(k, columns)
    return pad + row * (h + pad), pad + col * (w + pad)


def label_box(tile_shape: tuple[int, int]) -> tuple[int, int]:
    """``(height, width)`` of the corner of each tile that a label may touch."""
    h, w = tile_shape
    return max(1, min(h, 12 + h // 20)), max(1, min(w, w // 2))


def to_srgb8(rgb: np.ndarray, *, srgb: bool = True) -> np.ndarray:
    """Linear RGB (..., 3) -> uint8: clamp to [0, 1], sRGB-encode (IEC 61966-2-1), round."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64), nan=0.0), 0.0, 1.0)
    if srgb:
        x = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(x * 255).astype(np.uint8)


def contact_sheet(images, *, columns: int | None = None, labels: bool | Sequence[str] = True,
                  views: Sequence[int] | None = None, pad: int = 2, downsample: int = 1,
                  srgb: bool = True) -> np.ndarray:
    """Tile projector images into one RGB sheet.

    Parameters
    ----------
    images : array_like, shape (n_views, H, W, 4) or (n_views, H, W, 3)
        Premultiplied linear RGBA (or linear RGB), rows top first.
    columns : int, optional
        Tiles per row; default ``ceil(sqrt(n_views))``.
    labels : bool or sequence of str
        Write each tile's view number (``views[k]``, default ``k``) in its top left corner, or the
        given strings; ``False`` for none.
    views : sequence of int, optional
        Projector index of each image, for the labels.
    pad : int
        Gap between tiles and around the sheet, pixels (>= 0).
    downsample : int
        Average ``downsample x downsample`` pixel blocks first (a 72 x 800x600 light field is
        7200 x 4800 pixels at full size); the image is cropped to a multiple of it.
    srgb : bool
        sRGB-encode after clamping (else linear).

    Returns
    -------
    ndarray, uint8, shape (rows (H' + pad) + pad, columns (W' + pad) + pad, 3)
    """
    a = np.asarray(images)
    if a.ndim != 4 or a.shape[-1] not in (3, 4) or min(a.shape) < 1:
        raise LfsimError(f"images must have shape (n_views, H, W, 4) or (n_views, H, W, 3) "
                         f"(got {a.shape})")
    n = a.shape[0]
    columns = math.ceil(math.sqrt(n)) if columns is None else columns
    if not (isinstance(columns, int) and columns >= 1 and pad >= 0 and downsample >= 1):
        raise LfsimError(f"columns and downsample must be integers >= 1 and pad >= 0 (got "
                         f"columns={columns!r}, pad={pad!r}, downsample={downsample!r})")
    tiles = to_srgb8(_downsample(a[..., :3], downsample), srgb=srgb)
    th, tw = tiles.shape[1:3]
    rows = math.ceil(n / columns)
    sheet = np.full((rows * (th + pad) + pad, columns * (tw + pad) + pad, 3), BACKGROUND, np.uint8)
    for k in range(n):
        y, x = tile_origin(k, columns, (th, tw), pad)
        sheet[y:y + th, x:x + tw] = tiles[k]
    if labels is not False:
        _draw_labels(sheet, _label_texts(labels, views, n), columns, (th, tw), pad)
    return sheet


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write a uint8 RGB (H, W, 3) or grey (H, W) image as PNG, atomically (temp file + rename)."""
    from PIL import Image  # Pillow comes with matplotlib

    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim not in (2, 3) or (rgb.ndim == 3 and rgb.shape[2] != 3):
        raise LfsimError(f"save_png takes uint8 (H, W, 3) or (H, W) (got {rgb.dtype} {rgb.shape}); "
                         "convert with to_srgb8")
    path = Path(path)
    if not path.parent.is_dir():
        raise LfsimError(f"folder {path.parent} does not exist; create it first")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        Image.fromarray(rgb).save(tmp, format="PNG")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


# -- helpers ---------------------------------------------------------------------------------
def _downsample(a: np.ndarray, f: int) -> np.ndarray:
    if f == 1:
        return a
    n, h, w, c = a.shape
    if h < f or w < f:
        raise LfsimError(f"downsample={f} is larger than the {w}x{h} images")
    a = a[:, :h - h % f, :w - w % f].astype(np.float64)
    return a.reshape(n, h // f, f, w // f, f, c).mean(axis=(2, 4))


def _label_texts(labels, views, n: int) -> list[str]:
    if labels is True:
        views = range(n) if views is None else views
        if len(views) != n:
            raise LfsimError(f"got {len(views)} views for {n} images")
        return [str(int(v)) for v in views]
    labels = [str(s) for s in labels]
    if len(labels) != n:
        raise LfsimError(f"got {len(labels)} labels for {n} images; pass one per image")
    return labels


def _draw_labels(sheet: np.ndarray, texts: list[str], columns: int, tile_shape, pad: int) -> None:
    """White text on a dark box in each tile's top left corner, clipped to :func:`label_box`."""
    from PIL import Image, ImageDraw, ImageFont

    bh, bw = label_box(tile_shape)
    font = ImageFont.load_default(size=max(6, bh - 4))
    for k, text in enumerate(texts):
        y, x = tile_origin(k, columns, tile_shape, pad)
        box = Image.new("RGB", (bw, bh), (0, 0, 0))
        draw = ImageDraw.Draw(box)
        right = min(bw, int(draw.textlength(text, font=font)) + 4)
        box = box.crop((0, 0, right, bh))
        ImageDraw.Draw(box).text((2, 1), text, fill=(255, 255, 255), font=font)
        sheet[y:y + bh, x:x + right] = np.asarray(box)
