"""Headerless raw files and ``.npy`` arrays, plus what every file reader shares.

A raw file is the voxels of a ``(z, y, x)`` volume, ``x`` fastest, with no header (or a header of
``offset`` bytes that is skipped). It says nothing about itself, so shape, dtype and, for
multi-byte dtypes, byte order must be given. Both kinds are read with ``os.pread``
(:class:`FileArray`): a region read touches only the rows it needs, and a file cut short while it
is read is an error, not the SIGBUS of a memory map.

dtype policy (:func:`settle_dtype`, used by every reader)
    * uint8, int8, uint16, int16, float32 are handed out as they are (native byte order);
    * float64 is handed out as float32 (later stages compute in float32 anyway); values beyond the
      float32 range become ±inf and are caught by the non-finite policy of
      :func:`lfsim.volume.open.open_volume`;
    * int32, uint32, int64, uint64 cost one streamed pass over the values when the file is opened:
      they are handed out in the narrowest of uint8, int8, uint16, int16 that holds every value,
      else float32 if every value is exactly representable (``|v| <= 2**24``), else rejected;
    * anything else (bool, complex, strings, ...) is rejected.
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .source import SUPPORTED_DTYPES, VolumeSource, check_dtype, check_input, check_shape

_WIDE_INTS = tuple(np.dtype(t) for t in ("int32", "uint32", "int64", "uint64"))
_NARROW_INTS = tuple(np.dtype(t) for t in ("uint8", "int8", "uint16", "int16"))
_BYTE_ORDERS = {"little": "<", "big": ">"}
_DEFAULT_LIMIT_GIB = 4.0  # whole loads above this are refused (LFSIM_IN_MEMORY_GIB)


# -- shared by every file reader -------------------------------------------------------------
def _construct(cls, args, kwargs):
    return cls(*args, **kwargs)


class FileSource(VolumeSource):
    """A source read from a file; records its path, format and stored dtype."""

    path: Path
    format: str = "file"
    stored_dtype: np.dtype

    def __reduce_ex__(self, protocol):
        # A file source pickles as its constructor call (``_init = (args, kwargs)``, set by the
        # reader or by open_volume): a worker process reopens the file instead of receiving a
        # copy of the voxels or an unpicklable memory map.
        if "_init" in self.__dict__:
            return (_construct, (type(self), *self._init))
        return super().__reduce_ex__(protocol)

    def inputs(self) -> list[Path]:
        """The header/data files this source reads (existing ones; an array has none)."""
        paths = [self.path, *getattr(self, "files", ()), getattr(self, "_data", None)]
        out = []
        for p in paths:
            if p is not None and Path(p) not in out and Path(p).exists():
                out.append(Path(p))
        return out

    def describe(self) -> dict:
        return {**super().describe(), "path": str(self.path), "format": self.format,
                "stored_dtype": self.stored_dtype.str}

    def __repr__(self) -> str:
        return f"{super().__repr__()[:-1]}, format={self.format}, path='{self.path}']"


@contextmanager
def file_errors(path, fmt: str):
    """Turn any failure of a third-party reader into a one-line :class:`LfsimError`."""
    try:
        yield
    except LfsimError:
        raise
    except FileNotFoundError as e:
        raise LfsimError(f"{path}: file not found ({e.filename}); check the path") from None
    except MemoryError:
        raise
    except Exception as e:  # noqa: BLE001 -- libraries raise anything; the user needs one line
        why = (str(e).strip().splitlines() or [""])[0][:200]
        raise LfsimError(f"{path}: cannot read this {fmt} file ({type(e).__name__}: {why}); "
                         "check that the file is complete and really is " + fmt) from e


def in_memory_limit() -> int:
    """Bytes a reader may load whole (``LFSIM_IN_MEMORY_GIB``, default 4 GiB)."""
    text = os.environ.get("LFSIM_IN_MEMORY_GIB", "")
    try:
        gib = float(text) if text else _DEFAULT_LIMIT_GIB
    except ValueError:
        raise LfsimError(f"LFSIM_IN_MEMORY_GIB={text!r} is not a number of GiB") from None
    return int(gib * 2**30)


def check_in_memory(path, nbytes: int, fmt: str) -> None:
    """Refuse to load ``nbytes`` whole above :func:`in_memory_limit`."""
    limit = in_memory_limit()
    if nbytes > limit:
        raise LfsimError(f"{path}: a {fmt} file is loaded whole and this one holds "
                         f"{nbytes / 2**30:.1f} GiB, above the {limit / 2**30:.1f} GiB in-memory "
                         "limit; convert it to Zarr, raw NRRD or uncompressed .mhd (read in slabs),"
                         " build a --zoom of a smaller volume, or raise LFSIM_IN_MEMORY_GIB")


def default_name(path) -> str:
    """File name without its suffixes (``chris_t1.nii.gz`` -> ``chris_t1``)."""
    name = Path(path).name
    return name.split(".")[0] or name


def check_spacing(spacing, what: str) -> tuple[float, float, float]:
    """Validate an ``(x, y, z)`` spacing of positive finite numbers."""
    try:
        sp = tuple(float(s) for s in spacing)
    except (TypeError, ValueError):
        sp = ()
    if len(sp) != 3 or not all(np.isfinite(s) and s > 0 for s in sp):
        raise LfsimError(f"{what}: spacing {spacing!r} is not three positive numbers (x, y, z); "
                         "pass spacing=(sx, sy, sz) to override the file's")
    return sp


def settle_dtype(source: VolumeSource, stored, what: str) -> np.dtype:
    """The supported dtype ``source`` hands out for values stored as ``stored`` (module docstring).

    ``source`` must already read values (its ``shape`` and ``_read`` work); for wide integers its
    value range is streamed once.
    """
    stored = np.dtype(stored).newbyteorder("=")
    if stored in SUPPORTED_DTYPES:
        return stored
    if stored == np.float64:
        return np.dtype(np.float32)
    if stored not in _WIDE_INTS:
        return check_dtype(stored, what)  # raises
    source.dtype = stored
    st = source.stats()
    for dt in _NARROW_INTS:
        if np.iinfo(dt).min <= st.vmin and st.vmax <= np.iinfo(dt).max:
            return dt
    if max(abs(st.vmin), abs(st.vmax)) <= 2 ** 24:
        return np.dtype(np.float32)
    raise LfsimError(f"{what}: {stored.name} values span [{st.vmin:.0f}, {st.vmax:.0f}], which no "
                     "supported dtype holds exactly; rescale the volume to 16 bit or float32")


class FileArray:
    """A C-order ``(z, y, x)`` array stored at ``offset`` in a file, read with ``os.pread``.

    Not a memory map on purpose: a file truncated while it is read makes a memory map die of
    SIGBUS (no message, no cleanup); a short ``pread`` is an :class:`LfsimError` instead. Each z
    plane costs one read of the rows ``y`` covers (all of them at once when a region spans whole
    planes), which is what a memory map pages in anyway.
    """

    def __init__(self, path, dtype, shape, offset: int = 0):
        self.path, self.dtype = Path(path), np.dtype(dtype)
        self.shape, self.offset = tuple(int(n) for n in shape), int(offset)
        self.ndim = len(self.shape)
        self._fd = os.open(self.path, os.O_RDONLY)

    def __getitem__(self, key) -> np.ndarray:
        z, y, x = (slice(*s.indices(n)[:2]) for s, n in zip(key, self.shape))
        nz, ny, nx = self.shape
        isz = self.dtype.itemsize
        if y.start == 0 and y.stop == ny:  # whole planes: one read
            runs = [(z.start, z.stop - z.start, ny)]
        else:
            runs = [(k, 1, y.stop - y.start) for k in range(z.start, z.stop)]
        parts = []
        for k, planes, rows in runs:
            off = self.offset + ((k * ny + y.start) * nx) * isz
            n = planes * rows * nx * isz
            buf = os.pread(self._fd, n, off) if n else b""
            if len(buf) != n:
                raise LfsimError(f"{self.path}: file ends at byte {off + len(buf)} but the volume "
                                 f"needs {self.offset + nz * ny * nx * isz}; it was truncated "
                                 "(while being read?)")
            parts.append(np.frombuffer(buf, self.dtype).reshape(planes, rows, nx))
        a = parts[0] if len(parts) == 1 else np.concatenate(parts)
        return a[:, :, x]

    def __del__(self):
        fd = getattr(self, "_fd", None)
        if fd is not None:
            os.close(fd)


# -- in-memory and .npy ----------------------------------------------------------------------
class ArraySource(FileSource):
    """A source over an array-like ``(z, y, x)`` (an ndarray, a memmap); reads slice it.

    Parameters
    ----------
    array : array-like, shape (z, y, x)
    spacing : (x, y, z) voxel size, default 1.
    """

    format = "array"

    def __init__(self, array, *, spacing=None, name: str = "volume", path="<memory>"):
        self.path, self.name, self._a = path, name, array
        self.shape = check_shape(array.shape, f"{path}")
        self.spacing = check_spacing(spacing or (1.0, 1.0, 1.0), f"{path}")
        self.stored_dtype = np.dtype(array.dtype)
        self.dtype = settle_dtype(self, self.stored_dtype, f"{path}")

    def _read(self, z, y, x):
        with file_errors(self.path, self.format):
            return np.asarray(self._a[z, y, x])


class NpySource(ArraySource):
    """A ``.npy`` file read with ``pread`` (memory-mapped if Fortran-ordered; any byte order, values
    come out native)."""

    format = "npy"

    def __init__(self, path, *, spacing=None):
        self._init = ((path,), {"spacing": spacing})
        path = Path(path)
        check_input(path, "file")
        with file_errors(path, ".npy"):
            a = np.load(path, mmap_mode="r", allow_pickle=False)
            if a.ndim == 3 and a.flags.c_contiguous:  # read with pread, not the memory map
                a = FileArray(path, a.dtype, a.shape, a.offset)
        if a.ndim != 3:
            raise LfsimError(f"{path}: .npy array has shape {a.shape}; expected a 3D (z, y, x) "
                             "volume")
        super().__init__(a, spacing=spacing, name=default_name(path), path=path)


# -- raw -------------------------------------------------------------------------------------
class RawSource(FileSource):
    """Headerless voxels in one file, or a series of files holding equal runs of z-slices.

    Parameters
    ----------
    path : path or sequence of paths
        One file holding the whole volume, or ``n`` files each holding ``shape[0] / n`` slices
        (e.g. a slice series ``quarter.1 .. quarter.93``), in z order.
    shape : (z, y, x) voxel counts.
    dtype : stored dtype (policy in the module docstring).
    byte_order : ``'little'`` or ``'big'``; required for multi-byte dtypes.
    spacing : (x, y, z) voxel size, default 1.
    offset : bytes to skip at the start of each file (a header).
    trailing_ok : accept files longer than needed (data followed by other sections).
    """

    format = "raw"

    def __init__(self, path, shape, dtype, *, byte_order=None, spacing=None, offset: int = 0,
                 trailing_ok: bool = False, name: str | None = None):
        self._init = ((path, shape, dtype), {"byte_order": byte_order, "spacing": spacing,
                                             "offset": offset, "trailing_ok": trailing_ok,
                                             "name": name})
        paths = [Path(p) for p in ([path] if isinstance(path, (str, os.PathLike)) else path)]
        self.path = paths[0] if len(paths) == 1 else paths[0].parent
        what = str(self.path)
        self.name = name or default_name(paths[0])
        if shape is None:
            raise LfsimError(f"{what}: a raw file has no header; pass shape=(z, y, x)")
        self.shape = check_shape(shape, what)
        self.spacing = check_spacing(spacing or (1.0, 1.0, 1.0), what)
        self.stored_dtype = _stored_dtype(dtype, byte_order, what)
        self.offset, self.files = int(offset), paths
        nz, ny, nx = self.shape
        if nz % len(paths):
            raise LfsimError(f"{what}: {nz} slices do not split evenly over {len(paths)} files")
        per = (nz // len(paths), ny, nx)
        self._maps = [self._map(p, per, trailing_ok) for p in paths]
        self._per = per[0]
        self.dtype = settle_dtype(self, self.stored_dtype, what)

    def _map(self, path: Path, shape, trailing_ok: bool) -> FileArray:
        check_input(path, "file")
        size = path.stat().st_size
        need = int(np.prod(shape, dtype=np.int64)) * self.stored_dtype.itemsize
        have = size - self.offset
        if have < need or (have > need and not trailing_ok):
            hdr = f" after a {self.offset}-byte header" if self.offset else ""
            z, y, x = shape
            raise LfsimError(f"{path}: file holds {have} bytes{hdr} but (z, y, x)=({z}, {y}, {x}) "
                             f"of {self.stored_dtype.name} needs {need} bytes; check shape, dtype "
                             "and offset (a short file is truncated)")
        with file_errors(path, "raw"):
            return FileArray(path, self.stored_dtype, shape, self.offset)

    def _read(self, z, y, x):
        parts = []
        for k in range(z.start // self._per, (z.stop - 1) // self._per + 1):
            z0 = max(z.start - k * self._per, 0)
            z1 = min(z.stop - k * self._per, self._per)
            parts.append(self._maps[k][z0:z1, y, x])
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    def describe(self) -> dict:
        return {**super().describe(), "offset": self.offset, "files": len(self.files)}


def _stored_dtype(dtype, byte_order, what: str) -> np.dtype:
    if dtype is None:
        raise LfsimError(f"{what}: a raw file has no header; pass dtype= (e.g. 'uint8', 'int16')")
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise LfsimError(f"{what}: {dtype!r} is not a NumPy dtype") from None
    if dt.newbyteorder("=") not in SUPPORTED_DTYPES + _WIDE_INTS + (np.dtype(np.float64),):
        check_dtype(dt, what)  # raises
    if dt.itemsize == 1:
        return dt
    if byte_order not in _BYTE_ORDERS:
        raise LfsimError(f"{what}: byte_order is required for {dt.name} raw data: pass "
                         f"byte_order='little' or 'big' (got {byte_order!r})")
    return dt.newbyteorder(_BYTE_ORDERS[byte_order])
