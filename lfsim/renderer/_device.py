"""Uploading NumPy data to Dr.Jit arrays without triggering recompiles."""

from __future__ import annotations

import numpy as np


def aligned(a: np.ndarray, dtype) -> np.ndarray:
    """Flat private copy of ``a`` on a 64-byte boundary.

    Dr.Jit's LLVM backend maps a NumPy array of matching dtype without copying and writes the
    pointer's alignment (64 or 1) into the kernel, so data at arbitrary NumPy addresses would make
    each upload a different kernel (measured: a recompile).
    """
    a = np.ravel(a).astype(dtype)
    buf = np.empty(a.size * a.itemsize + 64, np.uint8)
    start = -buf.ctypes.data % 64
    out = buf[start:start + a.size * a.itemsize].view(dtype)
    out[:] = a
    return out


_DTYPES = {"UInt32": np.uint32, "UInt": np.uint32, "Int32": np.int32, "Int": np.int32,
           "Float": np.float32, "Float32": np.float32,
           "Float64": np.float64, "UInt8": np.uint8, "UInt64": np.uint64}


def to_device(array_type, a: np.ndarray):
    """``array_type(a)`` from an aligned private copy (flat)."""
    return array_type(aligned(a, _DTYPES[array_type.__name__]))
