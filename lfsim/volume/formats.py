"""Readers for self-describing volume files: NRRD, NIfTI, TIFF stacks, SLC (VTK's own files are
read by VTK: :mod:`.vtk_source`).

Each reader takes shape, dtype, byte order, spacing, unit and orientation from the file's header
(``spacing=`` overrides it; conventions in :mod:`.orientation`) and reads regions without loading
the volume where the format allows:

========  ========================================================================================
NRRD      header by pynrrd (``nrrd.read_header``); raw: ``pread`` reads (attached, detached, or a
          ``data file: fmt min max step`` series); gzip/bzip2: streamed (sequential z order is
          cheap, going back restarts); ascii: loaded by ``nrrd.read`` (in-memory limit applies)
NIfTI     nibabel's array proxy (no memory map); array axes (i, j, k) read as (z, y, x) = (k, j, i)
TIFF      one 2D page per z-slice; contiguous uncompressed stacks read with ``pread``, others per
          page; a stack with fewer pages than its metadata declares, or cut off, is refused.
          Spacing: x/y from OME ``PhysicalSize*``, else the resolution tags (pixels per unit;
          inch and centimetre become millimetres, ImageJ's ``unit`` names a unitless one); z
          from OME ``PhysicalSizeZ`` or ImageJ ``spacing``, else equal to x (cubic voxels)
.slc      run-length encoded 8-bit slices, read whole, indexed at open, decoded per slice (LRU);
          no library reads SLC, so this reader is lfsim's own
========  ========================================================================================
"""

from __future__ import annotations

import bz2
import contextlib
import functools
import gzip
import re
import threading
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .orientation import check_orientation, nifti_orientation, normalise_unit, nrrd_orientation
from .raw import ArraySource, FileArray, FileSource, RawSource, check_in_memory, check_spacing, \
    default_name, file_errors, settle_dtype
from .source import check_input, check_shape

_CACHE_BYTES = 64 << 20  # decoded slices/blocks kept per source


def _setup(src: FileSource, path, fmt, shape, stored, spacing, override):
    """Fill in the common attributes once the header is parsed."""
    src.path, src.format, src.name = Path(path), fmt, default_name(path)
    src.shape = check_shape(shape, str(path))
    src.spacing = check_spacing(override or spacing, str(path))
    src.stored_dtype = np.dtype(stored)
    src.dtype = settle_dtype(src, stored, str(path))


def _retag(src: FileSource, fmt: str) -> FileSource:
    src.format = fmt
    return src


# -- NRRD ------------------------------------------------------------------------------------
#: NRRD type names (NRRD0005 spec) -> NumPy type codes ("block" is not a number)
_NRRD_TYPES = {name: code for code, names in {
    "i1": "signed char,int8,int8_t", "u1": "uchar,unsigned char,uint8,uint8_t",
    "i2": "short,short int,signed short,signed short int,int16,int16_t",
    "u2": "ushort,unsigned short,unsigned short int,uint16,uint16_t",
    "i4": "int,signed int,int32,int32_t", "u4": "uint,unsigned int,uint32,uint32_t",
    "i8": "longlong,long long,long long int,signed long long,signed long long int,int64,int64_t",
    "u8": "ulonglong,unsigned long long,unsigned long long int,uint64,uint64_t",
    "f4": "float", "f8": "double"}.items() for name in names.split(",")}


def _nrrd_dtype(path, h) -> np.dtype:
    """The stored dtype an NRRD header declares (``type`` and ``endian``)."""
    code = _NRRD_TYPES.get(str(h.get("type", "")).strip().lower())
    if code is None:
        raise LfsimError(f"{path}: NRRD type {h.get('type')!r} is not a number type lfsim reads")
    order = {"big": ">", "little": "<"}.get(str(h.get("endian", "little")).lower(), "<")
    return np.dtype((order if code[1] != "1" else "|") + code)


def open_nrrd(path, *, spacing=None) -> FileSource:
    """A ``.nrrd`` / ``.nhdr`` file (3D, scalar)."""
    src, h = _open_nrrd(path, spacing)
    direction, src.space = nrrd_orientation(h, str(path))
    src.orientation = check_orientation(direction, str(path))
    units = [normalise_unit(u) for u in h.get("space units", [])]
    src.unit = units[0] if units and all(u == units[0] for u in units) else None
    return src


def _open_nrrd(path, spacing) -> tuple[FileSource, dict]:
    """The NRRD source and its header."""
    import nrrd
    path = Path(path)
    with file_errors(path, "NRRD"), open(path, "rb") as fh:
        h = nrrd.read_header(fh)
        for _ in range(int(h.get("line skip", h.get("lineskip", 0)))):
            fh.readline()
        start = fh.tell()
        stored = _nrrd_dtype(path, h)
        sizes, enc = [int(n) for n in h["sizes"]], h["encoding"].lower()
    if len(sizes) != 3:
        raise LfsimError(f"{path}: NRRD has {len(sizes)} axes (sizes {sizes}); lfsim reads 3D "
                         "scalar volumes")
    shape, sp = sizes[::-1], _nrrd_spacing(h)
    skip = int(h.get("byte skip", h.get("byteskip", 0)))
    files = _nrrd_files(path, h.get("data file", h.get("datafile")))
    if files != [path] and int(h.get("line skip", h.get("lineskip", 0))):
        raise LfsimError(f"{path}: NRRD 'line skip' with a detached data file is not supported")
    if enc == "raw":
        if skip == -1:
            skip = files[0].stat().st_size - int(np.prod(shape)) * stored.itemsize // len(files)
        elif files == [path]:
            skip += start
        order = {">": "big", "<": "little"}.get(stored.byteorder, "little")
        src = RawSource(files, shape, stored.newbyteorder("="), byte_order=order, offset=skip,
                        spacing=override_or(spacing, sp), trailing_ok=files == [path])
        src.path, src.name = path, default_name(path)
        return _retag(src, "nrrd"), h
    if enc in ("gzip", "gz", "bzip2", "bz2") and len(files) == 1 and skip >= 0:
        return CompressedNrrdSource(path, files[0], start if files == [path] else 0, skip, enc,
                                    shape, stored, override_or(spacing, sp)), h
    check_in_memory(path, int(np.prod(shape)) * stored.itemsize, f"{enc} NRRD")
    with file_errors(path, "NRRD"):
        data, _ = nrrd.read(str(path), index_order="C")
    return _retag(ArraySource(data, spacing=override_or(spacing, sp), name=default_name(path),
                              path=path), "nrrd"), h


def override_or(override, header):
    return override if override is not None else header


def _nrrd_spacing(h) -> tuple:
    if "spacings" in h:
        sp = [float(s) for s in h["spacings"]]
    elif "space directions" in h:
        sp = [float(np.linalg.norm(v)) for v in np.asarray(h["space directions"], float)]
    else:
        sp = [1.0, 1.0, 1.0]
    return tuple(s if np.isfinite(s) and s > 0 else 1.0 for s in sp)  # 'none'/NaN axes: unknown


def _nrrd_files(path: Path, spec) -> list[Path]:
    if spec is None:
        return [path]
    parts = str(spec).split()
    if parts[0] == "LIST":
        raise LfsimError(f"{path}: NRRD 'data file: LIST' is not supported; use a format string "
                         "'data file: name.%d min max step'")
    if len(parts) >= 4 and "%" in parts[0]:
        lo, hi, step = (int(v) for v in parts[1:4])
        names = [parts[0] % i for i in range(lo, hi + (1 if step > 0 else -1), step)]
    else:
        names = [str(spec)]
    return [(path.parent / n) for n in names]


class CompressedNrrdSource(FileSource):
    """A gzip/bzip2-compressed NRRD payload, decompressed as a stream on each read."""

    def __init__(self, path, data, start, skip, enc, shape, stored, spacing):
        self._data, self._start, self._skip = check_input(data, "file"), start, skip
        self._opener = gzip.GzipFile if enc.startswith("g") else bz2.BZ2File
        self._fh, self._lock = None, threading.Lock()  # one stream, one reader at a time
        _setup(self, path, "nrrd", shape, stored, spacing, None)

    def _read(self, z, y, x):
        plane = self.shape[1] * self.shape[2] * self.stored_dtype.itemsize
        with file_errors(self.path, "NRRD"), self._lock:
            if self._fh is not None and self._fh.tell() > self._skip + z.start * plane:
                self._fh.close()  # going back: a gzip stream rewinds to the file's start
                self._fh = None
            if self._fh is None:
                raw = open(self._data, "rb")
                raw.seek(self._start)
                self._fh = self._opener(fileobj=raw)
            self._fh.seek(self._skip + z.start * plane)
            buf = self._fh.read((z.stop - z.start) * plane)
        if len(buf) != (z.stop - z.start) * plane:
            raise LfsimError(f"{self.path}: compressed data ends before slice {z.stop - 1}; the "
                             "file is truncated")
        a = np.frombuffer(buf, self.stored_dtype).reshape(-1, *self.shape[1:])
        return a[:, y, x]


# -- NIfTI -----------------------------------------------------------------------------------
class NiftiSource(FileSource):
    """A NIfTI-1/2 (or Analyze) image via nibabel; scaled values (scl_slope/inter) as float32."""

    def __init__(self, path, *, spacing=None):
        import nibabel as nib
        with file_errors(path, "NIfTI"):
            # no memory map: a file truncated while it is read is then an error, not a SIGBUS
            img = nib.load(str(path), keep_file_open=True, mmap=False)
            proxy, zooms = img.dataobj, img.header.get_zooms()
            stored = img.get_data_dtype()
            self.unit = normalise_unit(img.header.get_xyzt_units()[0])
            self.orientation = check_orientation(nifti_orientation(img.affine, zooms), str(path))
            self.space = "RAS"  # nibabel's affine maps voxels to RAS+ (scanner or template)
            if getattr(proxy, "slope", 1.0) != 1.0 or getattr(proxy, "inter", 0.0) != 0.0:
                stored = np.dtype(np.float32)
        if len(img.shape) < 3 or any(n != 1 for n in img.shape[3:]):
            raise LfsimError(f"{path}: NIfTI image has shape {img.shape}; lfsim reads one 3D "
                             "volume (x, y, z)")
        self._proxy, self._extra = proxy, (0,) * (len(img.shape) - 3)
        _setup(self, path, "nifti", img.shape[2::-1], stored, zooms[:3], spacing)

    def _read(self, z, y, x):
        with file_errors(self.path, "NIfTI"):
            return np.asarray(self._proxy[(x, y, z) + self._extra]).transpose(2, 1, 0)


# -- TIFF ------------------------------------------------------------------------------------
class TiffSource(FileSource):
    """A multi-page TIFF whose pages are the z-slices (all one size and dtype, single sample)."""

    def __init__(self, path, *, spacing=None):
        import tifffile
        with file_errors(path, "TIFF"), _tifffile_complaints() as complaints:
            self._tif = tif = tifffile.TiffFile(str(path))
            pages = [tif.pages[i] for i in range(len(tif.pages))]
            first = pages[0]
            for i, p in enumerate(pages):
                if p.shape != first.shape or p.dtype != first.dtype:
                    raise LfsimError(f"{path}: TIFF pages differ: page 0 is {first.shape} "
                                     f"{first.dtype}, page {i} is {p.shape} {p.dtype}; every slice "
                                     "of a stack must have the same size and dtype")
            _check_tiff_complete(path, tif, pages, complaints)
            if first.ndim != 2:
                raise LfsimError(f"{path}: TIFF pages have shape {first.shape}; lfsim reads "
                                 "single-channel 2D slices (one page per z)")
            stored = first.dtype.newbyteorder(tif.byteorder)
            series, self._pages = tif.series[0], pages
            self._mm, self._lock = None, threading.Lock()  # tifffile's handle seeks
            if len(tif.series) == 1 and series.dataoffset is not None and series.size == \
                    len(pages) * first.size:
                self._mm = FileArray(path, stored, (len(pages),) + first.shape, series.dataoffset)
            sp, self.unit = _tiff_spacing(tif, first)
        _setup(self, path, "tiff", (len(pages),) + first.shape, stored, sp, spacing)

    def _read(self, z, y, x):
        with file_errors(self.path, "TIFF"):
            if self._mm is not None:
                return self._mm[z, y, x]
            with self._lock:
                pages = [self._pages[k].asarray() for k in range(z.start, z.stop)]
            return np.stack([p[y, x] for p in pages])


_RESUNIT_MM = {2: 25.4, 3: 10.0}  # TIFF ResolutionUnit inch, centimetre -> millimetres


def _tiff_spacing(tif, page) -> tuple[tuple[float, float, float], str | None]:
    """``((x, y, z) spacing, unit)`` from a TIFF's metadata (module docstring)."""
    import tifffile

    if tif.ome_metadata:
        with contextlib.suppress(Exception):  # malformed OME-XML: fall back to the tags
            px = tifffile.xml2dict(tif.ome_metadata)["OME"]["Image"]
            px = (px[0] if isinstance(px, list) else px)["Pixels"]
            if "PhysicalSizeX" in px:
                sx = float(px["PhysicalSizeX"])
                sp = (sx, float(px.get("PhysicalSizeY", sx)), float(px.get("PhysicalSizeZ", sx)))
                return sp, normalise_unit(px.get("PhysicalSizeXUnit", "µm"))
    rx, ry = page.get_resolution()
    unit_mm = _RESUNIT_MM.get(int(page.resolutionunit))
    ij = tif.imagej_metadata or {}
    if unit_mm is not None:
        sx, sy, unit = unit_mm / rx, unit_mm / ry, "millimeter"
    elif (rx, ry) != (1, 1) or "spacing" in ij:
        sx, sy, unit = 1 / rx, 1 / ry, normalise_unit(ij.get("unit"))
    else:
        return (1.0, 1.0, 1.0), None
    sz = float(ij.get("spacing", sx)) * (unit_mm if unit_mm is not None and "spacing" in ij
                                         else 1.0)
    return (float(sx), float(sy), sz), unit


@contextlib.contextmanager
def _tifffile_complaints():
    """Collect what tifffile logs while a file is opened (it logs a broken page chain instead of
    raising, and would hand out the pages before the break as if they were the whole stack)."""
    import logging

    got: list[str] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: got.append(record.getMessage())
    log = logging.getLogger("tifffile")
    log.addHandler(handler)
    try:
        yield got
    finally:
        log.removeHandler(handler)


def _check_tiff_complete(path, tif, pages, complaints) -> None:
    """Refuse a TIFF whose page chain is broken, whose pages are fewer than its metadata declares
    (tifffile's ``shape`` or ImageJ's ``images``), or whose pixel data runs past the file's end."""
    broken = [c for c in complaints if "invalid page offset" in c or "corrupt" in c]
    declared = None
    if tif.shaped_metadata and all("shape" in m for m in tif.shaped_metadata):
        plane = max(1, int(np.prod(pages[0].shape)))  # one series per shaped block of pages
        declared = sum(int(np.prod(m["shape"])) // plane for m in tif.shaped_metadata)
    elif tif.imagej_metadata and "images" in tif.imagej_metadata:
        declared = int(tif.imagej_metadata["images"])
    size = tif.filehandle.size
    short = [i for i, p in enumerate(pages)
             if any(o + n > size for o, n in zip(p.dataoffsets, p.databytecounts))]
    if broken or (declared is not None and declared != len(pages)) or short:
        why = (f"its metadata declares {declared} slices but {len(pages)} are readable"
               if declared is not None and declared != len(pages) else
               f"page {short[0]}'s pixels run past the end of the file ({size} bytes)" if short
               else f"its page chain is broken ({broken[0]})")
        raise LfsimError(f"{path}: TIFF stack is truncated or corrupt: {why}; copy the file again")


# -- SLC -------------------------------------------------------------------------------------
_SLC_HEAD = re.compile(rb"\s*11111\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+(\S+)\s+(\S+)\s+(\S+)\s+"
                       rb"\d+\s+\d+\s+\d+\s+(\d+)\s+(\d+)\s+(\d+)\s*X")
_SLC_SLICE = re.compile(rb"\s*(\d+)\s*X")


class SlcSource(FileSource):
    """An ``.slc`` file (8 bit; RLE-compressed or plain slices, spacing from the header).

    A decoded slice one byte short is padded with 0: VTK's own test data (``embryo.slc``) is
    written so, and VTK's reader leaves that voxel uninitialised.
    """

    def __init__(self, path, *, spacing=None):
        with file_errors(path, "SLC"), open(path, "rb") as fh:
            self._buf = buf = fh.read()  # RLE 8-bit: small; a memory map would SIGBUS if cut
        m = _SLC_HEAD.match(buf)
        if not m:
            raise LfsimError(f"{path}: not an SLC file (no '11111' header with sizes, spacing, "
                             "compression and icon)")
        nx, ny, nz, bits = (int(v) for v in m.groups()[:4])
        check_shape((nz, ny, nx), str(path))
        if bits != 8:
            raise LfsimError(f"{path}: SLC with {bits} bits per voxel; only 8-bit SLC is defined")
        self._rle, iw, ih = (int(v) for v in m.groups()[7:])
        if self._rle not in (0, 1):
            raise LfsimError(f"{path}: unknown SLC compression type {self._rle}")
        self.path, self._plane = Path(path), nx * ny
        self._slices = self._index(m.end() + 3 * iw * ih, nz)
        self._slice = functools.lru_cache(max(1, _CACHE_BYTES // self._plane))(self._decode)
        sp = check_spacing(m.groups()[4:7], str(path))
        _setup(self, path, "slc", (nz, ny, nx), np.uint8, sp, spacing)

    def _index(self, pos: int, nz: int) -> list[tuple[int, int]]:
        """(offset, length) of each slice's stored bytes."""
        out = []
        for k in range(nz):
            if self._rle:
                m = _SLC_SLICE.match(self._buf, pos)
                if not m:
                    raise LfsimError(f"{self.path}: SLC slice {k} of {nz} has no size marker at "
                                     f"byte {pos}; the file is truncated or corrupt")
                pos, n = m.end(), int(m.group(1))
            else:
                n = self._plane
            if pos + n > len(self._buf):
                raise LfsimError(f"{self.path}: SLC slice {k} of {nz} is cut off at byte "
                                 f"{len(self._buf)} (needs {pos + n}); the file is truncated")
            out.append((pos, n))
            pos += n
        return out

    def _decode(self, k: int) -> np.ndarray:
        off, n = self._slices[k]
        data = self._buf[off:off + n]
        if self._rle:
            data = _unrle(data)
        if len(data) == self._plane - 1:
            data += b"\0"
        if len(data) != self._plane:
            raise LfsimError(f"{self.path}: SLC slice {k} decodes to {len(data)} voxels, expected "
                             f"{self._plane}; the file is corrupt")
        return np.frombuffer(data, np.uint8).reshape(self.shape[1:])

    def _read(self, z, y, x):
        return np.stack([self._slice(k)[y, x] for k in range(z.start, z.stop)])


def _unrle(d: bytes) -> bytes:
    """SLC run-length code: a byte ``c`` with ``n = c & 0x7f`` (0 ends the slice); if ``c & 0x80``
    the next ``n`` bytes are literal, else the next byte repeats ``n`` times."""
    out, i, end = [], 0, len(d)
    while i < end:
        c = d[i]
        n = c & 0x7F
        if not n:
            break
        if c & 0x80:
            out.append(d[i + 1:i + 1 + n])
            i += 1 + n
        else:
            out.append(d[i + 1:i + 2] * n)
            i += 2
    return b"".join(out)
