"""The interface every volume source implements.

A source is a rectilinear scalar volume that is never loaded whole: callers read axis-aligned
regions. Arrays are ``(z, y, x)`` with ``x`` varying fastest; spacing is given as ``(x, y, z)`` in
the source's ``unit`` (1.0 when unknown). ``orientation`` and ``space`` place the array axes in the
source's world frame (convention in :mod:`lfsim.volume.orientation`: columns of a 3×3 direction
matrix, RAS+ when ``space == 'RAS'``).
"""

from __future__ import annotations

import hashlib
import os
import stat
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import LfsimError

#: dtypes a source may hand out (SPEC §5: 8 and 16 bit, float accepted too)
SUPPORTED_DTYPES = tuple(np.dtype(t) for t in ("uint8", "int8", "uint16", "int16", "float32"))


@dataclass(frozen=True)
class ValueStats:
    """Value range of a source, and where (if anywhere) it holds non-finite values."""

    vmin: float
    vmax: float
    nonfinite_count: int = 0
    first_nonfinite: tuple[int, int, int] | None = None  # (z, y, x)


class VolumeSource(ABC):
    """A scalar volume read region by region.

    Subclasses set ``shape`` (z, y, x), ``dtype`` (one of :data:`SUPPORTED_DTYPES`), ``spacing``
    (x, y, z) and ``name``, where the file says so ``unit``, ``orientation`` and ``space``
    (:mod:`lfsim.volume.orientation`), and implement :meth:`_read`.
    """

    shape: tuple[int, int, int]
    dtype: np.dtype
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = "volume"
    unit: str | None = None                       # OME-Zarr/UDUNITS length unit of the spacing
    orientation: np.ndarray = np.eye(3)           # columns: world directions of array x, y, z
    space: str | None = None                      # 'RAS' when the world is a patient frame

    @property
    def spacing_xyz(self) -> tuple[float, float, float]:
        """Voxel size along x, y, z in :attr:`unit` (the same as :attr:`spacing`)."""
        return tuple(self.spacing)

    # -- reading ---------------------------------------------------------------------------
    def read(self, z: slice, y: slice, x: slice) -> np.ndarray:
        """Voxels of the region ``[z, y, x]`` (plain slices with step 1, clipped to the volume),
        as a C-contiguous array of ``self.dtype``."""
        region = tuple(_clip(s, n) for s, n in zip((z, y, x), self.shape))
        expect = tuple(s.stop - s.start for s in region)
        if 0 in expect:  # readers need not handle empty regions
            return np.empty(expect, self.dtype)
        out = np.ascontiguousarray(self._read(*region), dtype=self.dtype)
        if out.shape != expect:
            raise LfsimError(f"{self.name}: reader returned {out.shape} for a {expect} region "
                             "(truncated or unreadable file?)")
        return out

    @abstractmethod
    def _read(self, z: slice, y: slice, x: slice) -> np.ndarray:
        """Read a region already clipped to the volume."""

    # -- statistics ------------------------------------------------------------------------
    def stats(self, slab: int = 64) -> ValueStats:
        """Value range and non-finite count, streamed in z-slabs (bounded memory).

        Sources that know their range without reading (e.g. the procedural zoom) override this.
        """
        vmin, vmax, bad, first = np.inf, -np.inf, 0, None
        nz, ny, nx = self.shape
        for z0 in range(0, nz, slab):
            block = self.read(slice(z0, z0 + slab), slice(0, ny), slice(0, nx))
            if block.dtype.kind == "f":
                finite = np.isfinite(block)
                n_bad = block.size - int(np.count_nonzero(finite))
                if n_bad:
                    if first is None:
                        idx = np.unravel_index(int(np.argmin(finite)), block.shape)
                        first = (int(idx[0]) + z0, int(idx[1]), int(idx[2]))
                    bad += n_bad
                    block = block[finite]
                    if block.size == 0:
                        continue
            vmin = min(vmin, float(block.min()))
            vmax = max(vmax, float(block.max()))
        if not np.isfinite(vmin):  # every voxel non-finite
            vmin = vmax = 0.0
        return ValueStats(vmin, vmax, bad, first)

    # -- identity --------------------------------------------------------------------------
    def inputs(self) -> list[Path]:
        """The files or folders this source reads (an output must lie apart from them)."""
        return []

    def identity(self, full_bytes: int = 64 << 20, samples: int = 16) -> dict:
        """What tells this source's data from other data of the same shape (for ``--resume``).

        ``files``: size and mtime of each input file. ``digest``: SHA-256 of the voxels, all of
        them if the volume holds at most ``full_bytes``, else of ``samples`` z-slices spread evenly
        (first and last included); ``full`` says which. Two identities describe the same data if
        the digests agree and, for a sampled digest, the files' sizes and mtimes too
        (:func:`same_identity`).
        """
        nz, ny, nx = self.shape
        full = self.nbytes <= full_bytes
        step = 64 if full else 1
        zs = range(0, nz, 64) if full else \
            sorted({round(i * (nz - 1) / (samples - 1)) for i in range(samples)})
        h = hashlib.sha256()
        for z0 in zs:
            h.update(self.read(slice(z0, z0 + step), slice(0, ny), slice(0, nx)))
        return {"digest": h.hexdigest(), "full": full, "files": file_stats(self.inputs())}

    # -- description -----------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Size of the volume if it were stored raw."""
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize

    def describe(self) -> dict:
        """A JSON-able description (recorded in the store's build parameters)."""
        return {"name": self.name, "type": type(self).__name__, "shape_zyx": list(self.shape),
                "dtype": self.dtype.name, "spacing_xyz": list(self.spacing), "unit": self.unit,
                "orientation": (np.asarray(self.orientation, float).round(12) + 0.0).tolist(),
                "space": self.space}

    def __repr__(self) -> str:
        z, y, x = self.shape
        return (f"{type(self).__name__}[name={self.name!r}, size(x,y,z)={x}x{y}x{z}, "
                f"dtype={self.dtype.name}, spacing={self.spacing}]")


def check_dtype(dtype, what: str) -> np.dtype:
    """Return ``dtype`` as a NumPy dtype if lfsim supports it, else raise a one-line error."""
    dt = np.dtype(dtype)
    if dt.newbyteorder("=") not in [d.newbyteorder("=") for d in SUPPORTED_DTYPES]:
        names = ", ".join(d.name for d in SUPPORTED_DTYPES)
        raise LfsimError(f"{what}: unsupported dtype {dt.name}; lfsim reads {names} "
                         "(convert the volume, e.g. with numpy's astype)")
    return dt


def check_shape(shape, what: str) -> tuple[int, int, int]:
    """Validate a (z, y, x) shape of positive integers."""
    if len(shape) != 3 or any(int(n) != n or n < 1 for n in shape):
        raise LfsimError(f"{what}: shape {tuple(shape)} is not a 3D shape of positive sizes "
                         "(expected (z, y, x))")
    return tuple(int(n) for n in shape)


def same_identity(a: dict, b: dict) -> str | None:
    """``None`` if two :meth:`VolumeSource.identity` records describe the same data, else what
    differs (a full digest proves equality by itself: a file merely touched still matches)."""
    if a.get("digest") != b.get("digest"):
        return "its voxels differ"
    if not (a.get("full") and b.get("full")) and a.get("files") != b.get("files"):
        return "its files' sizes or modification times differ"
    return None


def file_stats(paths) -> list[dict]:
    """Size and mtime (ns) of every regular file in ``paths`` (folders walked, sorted)."""
    out = []
    for p in paths:
        p = Path(p)
        files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
        for f in files:
            st = f.stat()
            out.append({"path": str(f), "size": st.st_size, "mtime_ns": st.st_mtime_ns})
    return out


def check_input(path, kind: str = "file") -> Path:
    """Refuse an input that is missing or not a regular file (``kind='file'``), a folder
    (``'dir'``) or either (``'any'``): a named pipe, device or socket would hang or never end."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise LfsimError(f"{path}: file not found; check the path") from None
    except OSError as e:
        raise LfsimError(f"{path}: cannot access ({e.strerror})") from None
    ok = {"file": stat.S_ISREG(mode), "dir": stat.S_ISDIR(mode),
          "any": stat.S_ISREG(mode) or stat.S_ISDIR(mode)}[kind]
    if not ok:
        what = ("a folder" if stat.S_ISDIR(mode) else "a named pipe" if stat.S_ISFIFO(mode)
                else "a device" if stat.S_ISBLK(mode) or stat.S_ISCHR(mode)
                else "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        want = {"file": "a regular file", "dir": "a folder", "any": "a regular file or a folder"}
        raise LfsimError(f"{path} is {what}; lfsim reads {want[kind]} here (copy a stream to a "
                         "file first)")
    return path


def _clip(s: slice, n: int) -> slice:
    if s.step not in (None, 1):
        raise ValueError("regions are read with step 1")
    start, stop, _ = s.indices(n)
    return slice(start, max(start, stop))
