"""Synthetic projector images with known content, shared by the observer tests (helpers, not
fixtures: the fixtures are in conftest.py)."""

from __future__ import annotations

import numpy as np


def gradient_images(display, resolution=None) -> np.ndarray:
    """Per-projector known patterns: red = column ramp, green = row ramp, blue = projector id."""
    nx, ny = resolution or display.projector_resolution
    n = display.projector_count
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    out = np.empty((n, ny, nx, 3), np.float32)
    for k in range(n):
        out[k, ..., 0] = (ii + 0.5) / nx
        out[k, ..., 1] = (jj + 0.5) / ny
        out[k, ..., 2] = (k + 1) / n
    return out
