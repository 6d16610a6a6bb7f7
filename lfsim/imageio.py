"""Writing rendered images: PNG (display-referred, sRGB 8-bit) or EXR (linear float RGBA).

Both go through :func:`lfsim._atomic.atomic_write`: the file appears whole or not at all, and a
full disk is one error naming the path and the space needed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._atomic import atomic_write
from .errors import LfsimError


def save_image(path, rgba: np.ndarray) -> Path:
    """Write a ``(H, W, 4)`` linear premultiplied RGBA image to ``path`` (.png or .exr), atomically."""
    path = Path(path)
    rgba = np.asarray(rgba, np.float32)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise LfsimError(f"expected an (H, W, 4) RGBA image, got {rgba.shape}")
    suffix = path.suffix.lower()
    if suffix == ".png":
        from .display_model.contact_sheet import save_png, to_srgb8

        rgb8 = to_srgb8(rgba[..., :3])
        return atomic_write(path, lambda tmp: save_png(tmp, rgb8), need_bytes=rgb8.nbytes + 1024)
    if suffix == ".exr":
        import OpenEXR

        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        return atomic_write(path, lambda tmp: OpenEXR.File(header, {
            "RGBA": np.ascontiguousarray(rgba)}).write(str(tmp)), need_bytes=rgba.nbytes + 4096)
    raise LfsimError(f"{path}: unknown image type {suffix!r}; use .png or .exr")
