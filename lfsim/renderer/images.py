"""Rendered images left on the device: what a frame returns until someone needs them on the host.

A light field of 72 × 800×600 is 553 MB of float32 RGBA; copying it back costs more than rendering
it (369 vs 78 ms on an H100). So frames hold their colour as Dr.Jit arrays, and each consumer takes
only what it needs: the whole stack (:meth:`DeviceImages.numpy`, once, cached), one view
(:meth:`DeviceImages.view`, only its lanes copied), or the colour itself (the observer's
:meth:`lfsim.observer.ProjectorImages.of`, no copy at all).
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from ..backend import module_of


class DeviceImages:
    """``count`` images of ``height`` x ``width`` premultiplied RGBA on the device: ``rgba`` four
    Dr.Jit Floats (or an ``Array4f``), lanes image by image, rows top first."""

    def __init__(self, rgba, count: int, height: int, width: int):
        self.rgba = tuple(rgba)
        self.count, self.height, self.width = int(count), int(height), int(width)
        self._numpy = None

    def __repr__(self) -> str:
        return f"DeviceImages({self.count} x {self.width}x{self.height} RGBA)"

    def numpy(self) -> np.ndarray:
        """``(count, height, width, 4)`` float32 (read back once, then kept)."""
        if self._numpy is None:
            self._numpy = _stack(self.rgba).reshape(self.count, self.height, self.width, 4)
        return self._numpy

    def view(self, k: int) -> np.ndarray:
        """Image ``k``, ``(height, width, 4)`` float32; only its lanes are read back."""
        if self._numpy is not None or self.count == 1:
            return self.numpy()[k]
        m = module_of(self.rgba[0])
        n = self.height * self.width
        at = dr.arange(m.UInt32, n) + dr.opaque(m.UInt32, k * n)
        part = [dr.gather(m.Float, c, at) for c in self.rgba]
        dr.eval(part)
        return _stack(part).reshape(self.height, self.width, 4)


def _stack(channels) -> np.ndarray:
    """``(lanes, 4)`` float32 from four Dr.Jit Floats."""
    return np.stack([np.asarray(c, np.float32) for c in channels], -1)
