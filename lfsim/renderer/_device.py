"""Uploading NumPy data to Dr.Jit arrays without triggering recompiles (any backend: the array
type says which, and its element type says the NumPy dtype)."""

from __future__ import annotations

import drjit as dr
import numpy as np


def aligned(a: np.ndarray, dtype) -> np.ndarray:
    """Flat private copy of ``a`` on a 64-byte boundary.

    Dr.Jit's LLVM backend maps a NumPy array of matching dtype without copying and writes the
    pointer's alignment (64 or 1) into the kernel, so data at arbitrary NumPy addresses would make
    each upload a different kernel (measured: a recompile).
    """
    a = np.ravel(a).astype(dtype, copy=False)      # the one copy is the aligned one below
    buf = np.empty(a.size * a.itemsize + 64, np.uint8)
    start = -buf.ctypes.data % 64
    out = buf[start:start + a.size * a.itemsize].view(dtype)
    out[:] = a
    return out


_DTYPES = {dr.VarType.UInt8: np.uint8, dr.VarType.Int32: np.int32, dr.VarType.UInt32: np.uint32,
           dr.VarType.UInt64: np.uint64, dr.VarType.Float32: np.float32,
           dr.VarType.Float64: np.float64}


def to_device(array_type, a: np.ndarray):
    """``array_type(a)`` (a flat Dr.Jit array type of any backend, e.g. ``m.UInt32``) from an
    aligned private copy of ``a`` in the matching dtype (flat)."""
    return array_type(aligned(a, _DTYPES[dr.type_v(array_type)]))
