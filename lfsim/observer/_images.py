"""Projector images as the observer takes them: one linear-RGB float image per projector."""

from __future__ import annotations

import numpy as np

from ..errors import LfsimError


def as_image_stack(images, projector_count: int) -> np.ndarray:
    """``images`` as float32 ``(N, n_y, n_x, 3)``: one image per projector, rows top first.

    Accepts ``(N, n_y, n_x)`` (grey, repeated into RGB), ``(N, n_y, n_x, 1)`` or
    ``(N, n_y, n_x, 3)``; values are linear irradiance on the screen (>= 0, finite). Any
    ``(n_x, n_y)`` is accepted: an image always covers the whole screen.
    """
    a = np.asarray(images, dtype=np.float32)
    if a.ndim == 3:
        a = a[..., None]
    if a.ndim != 4 or a.shape[-1] not in (1, 3):
        raise LfsimError(f"projector images must have shape (N, rows, columns[, 1 or 3]) "
                         f"(got {np.shape(images)})")
    if a.shape[0] != projector_count:
        raise LfsimError(f"got {a.shape[0]} projector images for a display with "
                         f"{projector_count} projectors; give one per projector")
    if not np.all(np.isfinite(a)) or a.min() < 0:
        raise LfsimError("projector images must be finite and >= 0 (linear irradiance)")
    if a.shape[-1] == 1:
        a = np.repeat(a, 3, axis=-1)
    return np.ascontiguousarray(a)
