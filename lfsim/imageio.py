"""Writing rendered images: PNG (display-referred, sRGB 8-bit) or EXR (linear float RGBA)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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

        return save_png(path, to_srgb8(rgba[..., :3]))
    if suffix == ".exr":
        import OpenEXR

        from .display_model.exr import atomic_write

        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        atomic_write(path, lambda tmp: OpenEXR.File(header, {"RGBA": np.ascontiguousarray(rgba)})
                      .write(str(tmp)))
        return path
    raise LfsimError(f"{path}: unknown image type {suffix!r}; use .png or .exr")
