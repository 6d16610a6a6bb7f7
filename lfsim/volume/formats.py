"""Readers for self-describing volume files: NRRD, NIfTI, TIFF stacks, VTK (.vtk, .vti), SLC.

Each reader takes shape, dtype, byte order and spacing from the file's header (``spacing=``
overrides it) and reads regions without loading the volume where the format allows:

========  ========================================================================================
NRRD      raw: ``pread`` reads (attached, detached, or a ``data file: fmt min max step`` series);
          gzip/bzip2: streamed (sequential z order is cheap, going back restarts); ascii: loaded
NIfTI     nibabel's array proxy (no memory map); array axes (i, j, k) read as (z, y, x) = (k, j, i)
TIFF      one 2D page per z-slice; contiguous uncompressed stacks read with ``pread``, others per
          page; a stack with fewer pages than its metadata declares, or cut off, is refused
.vtk      legacy STRUCTURED_POINTS; BINARY (big-endian) read with ``pread``, ASCII loaded
.vti      XML ImageData, one piece, point scalars; raw or base64, inline or appended, plain or
          zlib/lzma compressed: only the compressed blocks overlapping a region are inflated;
          raw appended data read with ``pread``
.slc      run-length encoded 8-bit slices, read whole, indexed at open, decoded per slice (LRU)
========  ========================================================================================
"""

from __future__ import annotations

import base64
import bz2
import contextlib
import functools
import gzip
import lzma
import mmap
import os
import re
import threading
import zlib
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .raw import ArraySource, FileArray, FileSource, RawSource, check_spacing, default_name, \
    file_errors, settle_dtype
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
def open_nrrd(path, *, spacing=None) -> FileSource:
    """A ``.nrrd`` / ``.nhdr`` file (3D, scalar)."""
    import nrrd
    path = Path(path)
    with file_errors(path, "NRRD"), open(path, "rb") as fh:
        h = nrrd.read_header(fh)
        for _ in range(int(h.get("line skip", h.get("lineskip", 0)))):
            fh.readline()
        start = fh.tell()
        stored = nrrd.reader._determine_datatype(h)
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
        return _retag(src, "nrrd")
    if enc in ("gzip", "gz", "bzip2", "bz2") and len(files) == 1 and skip >= 0:
        return CompressedNrrdSource(path, files[0], start if files == [path] else 0, skip, enc,
                                    shape, stored, override_or(spacing, sp))
    with file_errors(path, "NRRD"):
        data, _ = nrrd.read(str(path), index_order="C")
    return _retag(ArraySource(data, spacing=override_or(spacing, sp), name=default_name(path),
                              path=path), "nrrd")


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
        _setup(self, path, "tiff", (len(pages),) + first.shape, stored, (1.0, 1.0, 1.0), spacing)

    def _read(self, z, y, x):
        with file_errors(self.path, "TIFF"):
            if self._mm is not None:
                return self._mm[z, y, x]
            with self._lock:
                pages = [self._pages[k].asarray() for k in range(z.start, z.stop)]
            return np.stack([p[y, x] for p in pages])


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


# -- legacy VTK ------------------------------------------------------------------------------
_VTK_TYPES = {"unsigned_char": "u1", "char": "i1", "signed_char": "i1", "short": "i2",
              "unsigned_short": "u2", "int": "i4", "unsigned_int": "u4", "long": "i8",
              "unsigned_long": "u8", "float": "f4", "double": "f8"}


def open_vtk(path, *, spacing=None) -> FileSource:
    """A legacy ``.vtk`` STRUCTURED_POINTS file with one point scalar (BINARY or ASCII)."""
    path, f = Path(path), {}
    with file_errors(path, "legacy VTK"), open(path, "rb") as fh:
        head = [fh.readline().decode("latin-1").strip() for _ in range(2)]  # version, title
        while "LOOKUP_TABLE" not in f:
            line = fh.readline()
            if not line:
                raise LfsimError(f"{path}: VTK header ends before LOOKUP_TABLE; the file is "
                                 "truncated or not STRUCTURED_POINTS point scalars")
            words = line.decode("latin-1").split()
            if words:  # keyword lines; the format line is a lone BINARY or ASCII
                f[words[0].upper()] = words[1:] or words[0].upper()
        start = fh.tell()
    if not head[0].startswith("# vtk DataFile") or f.get("DATASET") != ["STRUCTURED_POINTS"]:
        raise LfsimError(f"{path}: not a legacy VTK STRUCTURED_POINTS file (DATASET "
                         f"{f.get('DATASET')}); convert it to .vti or .nrrd")
    scalars = f.get("SCALARS", [])
    if "POINT_DATA" not in f or len(f.get("DIMENSIONS", ())) != 3 or len(scalars) < 2 \
            or scalars[2:] not in ([], ["1"]) or scalars[1] not in _VTK_TYPES:
        raise LfsimError(f"{path}: VTK file needs DIMENSIONS and one-component POINT_DATA SCALARS "
                         f"of a numeric type (got SCALARS {f.get('SCALARS')})")
    nx, ny, nz = _numbers(path, "DIMENSIONS", f["DIMENSIONS"], int)
    sp = check_spacing(_numbers(path, "SPACING", f.get("SPACING", f.get("ASPECT_RATIO", [1, 1, 1])),
                                float), str(path))
    check_shape((nz, ny, nx), str(path))
    stored = np.dtype(">" + _VTK_TYPES[f["SCALARS"][1]])
    if f.get("BINARY"):  # legacy binary is always big-endian
        src = RawSource(path, (nz, ny, nx), stored.newbyteorder("="), byte_order="big",
                        offset=start, spacing=override_or(spacing, sp), trailing_ok=True)
        return _retag(src, "vtk")
    with file_errors(path, "legacy VTK"), open(path, "rb") as fh:
        fh.seek(start)
        values = _ascii_values(fh.read(), stored)[:nx * ny * nz]
    if values.size != nx * ny * nz:
        raise LfsimError(f"{path}: ASCII VTK holds {values.size} values, DIMENSIONS need "
                         f"{nx * ny * nz}; the file is truncated")
    src = ArraySource(values.reshape(nz, ny, nx), spacing=override_or(spacing, sp),
                      name=default_name(path), path=path)
    return _retag(src, "vtk")


def _numbers(path, key: str, words, kind) -> tuple:
    """Three header numbers, or a one-line error naming the key."""
    try:
        values = tuple(kind(w) for w in words)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise LfsimError(f"{path}: VTK {key} {' '.join(map(str, words))!r} is not three "
                         f"{'integers' if kind is int else 'numbers'}; fix the header")
    return values


def _ascii_values(text: bytes, dtype: np.dtype) -> np.ndarray:
    """Whitespace-separated numbers as a 1D array of ``dtype`` (native order)."""
    kind = float if dtype.kind == "f" else int
    return np.array([kind(v) for v in text.split()], dtype=dtype.newbyteorder("="))


# -- VTK XML ImageData -----------------------------------------------------------------------
_VTI_TYPES = {"Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4",
              "UInt32": "u4", "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8"}
_INFLATE = {"vtkZLibDataCompressor": zlib.decompress, "vtkLZMADataCompressor": lzma.decompress}


def _attrs(tag: bytes) -> dict:
    return {k.decode(): v.decode() for k, v in re.findall(rb'(\w+)\s*=\s*"([^"]*)"', tag)}


def _tag(buf, name: bytes, start: int = 0, end: int | None = None):
    m = re.compile(rb"<" + name + rb"\b([^>]*)>").search(buf, start, end or len(buf))
    return (m, _attrs(m.group(1))) if m else (None, {})


class VtiSource(FileSource):
    """A ``.vti`` file: the point scalar (``Scalars=`` or the first one-component array)."""

    def __init__(self, path, *, spacing=None):
        # the memory map serves the parse only (closed below): later reads use pread, so a file
        # cut while it is read is an error, not a SIGBUS
        with file_errors(path, "VTK XML"), open(path, "rb") as fh:
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
            self._fd = os.open(path, os.O_RDONLY)
        app = mm.find(b"<AppendedData")
        end = app if app >= 0 else len(mm)
        _, top = _tag(mm, b"VTKFile", 0, end)
        m_img, img = _tag(mm, b"ImageData", 0, end)
        if top.get("type") != "ImageData" or m_img is None:
            raise LfsimError(f"{path}: not a VTK XML ImageData file (VTKFile type "
                             f"{top.get('type')!r})")
        if len(re.compile(rb"<Piece\b").findall(mm, 0, end)) != 1:
            raise LfsimError(f"{path}: VTI files with several pieces are not supported; merge them")
        array, text = self._find_array(path, mm, end)
        try:
            e = [int(v) for v in img.get("WholeExtent", "").split()]
        except ValueError:
            e = img.get("WholeExtent")
        if not isinstance(e, list) or len(e) != 6:
            raise LfsimError(f"{path}: VTI ImageData has no valid WholeExtent (got {e})")
        shape = (e[5] - e[4] + 1, e[3] - e[2] + 1, e[1] - e[0] + 1)
        order = ">" if top.get("byte_order") == "BigEndian" else "<"
        stored = np.dtype(order + _VTI_TYPES[array["type"]])
        self._hdr = np.dtype(order + ("u8" if top.get("header_type") == "UInt64" else "u4"))
        self._inflate = _INFLATE.get(top.get("compressor")) if "compressor" in top else None
        if "compressor" in top and self._inflate is None:
            raise LfsimError(f"{path}: VTI compressor {top['compressor']} is not supported "
                             "(zlib and lzma are); rewrite the file with zlib or no compression")
        self.path, self._need = Path(path), int(np.prod(shape)) * stored.itemsize
        with file_errors(path, "VTK XML"):
            self._setup_payload(array, text, mm, app, stored)
        mm.close()
        self._block = functools.lru_cache(max(1, _CACHE_BYTES // self._bs))(self._inflate_block)
        sp = check_spacing(img.get("Spacing", "1 1 1").split(), str(path))
        _setup(self, path, "vti", shape, stored, sp, spacing)

    def __del__(self):
        fd = self.__dict__.get("_fd")
        if fd is not None:
            os.close(fd)

    @staticmethod
    def _find_array(path, mm, end):
        m_pd, pd = _tag(mm, b"PointData", 0, end)
        stop = mm.find(b"</PointData>", m_pd.end() if m_pd else 0)
        pos = m_pd.end() if m_pd else end
        while m_pd is not None:
            m, a = _tag(mm, b"DataArray", pos, stop if stop >= 0 else end)
            if m is None:
                break
            close = m.end() if m.group(1).endswith(b"/") else mm.find(b"</DataArray>", m.end())
            if close < 0:
                raise LfsimError(f"{path}: VTI DataArray is not closed; the file is truncated")
            pos = close
            if a.get("Name") == pd.get("Scalars", a.get("Name")) and \
                    a.get("NumberOfComponents", "1") == "1" and a.get("type") in _VTI_TYPES:
                return a, (m.end(), close)
        raise LfsimError(f"{path}: no one-component numeric point scalars in the VTI file "
                         "(cell data and vectors are not read)")

    def _setup_payload(self, a, text, mm, app, stored):
        """Set ``self._fetch(off, n)`` (bytes of the decoded payload after its header) and the
        block table."""
        fmt, hs = a.get("format", "binary"), self._hdr.itemsize
        if fmt == "ascii":
            raw = _ascii_values(mm[text[0]:text[1]], stored).tobytes()
            self._fetch, self._inflate, self._blocks, self._bs = \
                (lambda off, n: raw[off:off + n]), None, None, max(len(raw), 1)
            return
        if fmt == "appended":
            m = re.compile(rb"<AppendedData\b([^>]*)>\s*_").search(mm, app)
            base = m.end() + int(a["offset"])
            if _attrs(m.group(1)).get("encoding") == "raw":
                read = lambda off, n: os.pread(self._fd, n, base + off)  # noqa: E731
            else:
                read = _b64_reader(_b64_text(mm, base), self._hdr, self._inflate is not None)
        else:
            read = _b64_reader(re.sub(rb"\s+", b"", mm[text[0]:text[1]]), self._hdr,
                               self._inflate is not None)
        if self._inflate is None:
            n = int(np.frombuffer(read(0, hs), self._hdr)[0])
            if n != self._need:
                raise LfsimError(f"{self.path}: VTI array holds {n} bytes, WholeExtent needs "
                                 f"{self._need}; the file is inconsistent or truncated")
            self._fetch, self._blocks, self._bs = (lambda off, k: read(hs + off, k)), None, n
            return
        nb = int(np.frombuffer(read(0, hs), self._hdr)[0])
        h = np.frombuffer(read(0, (3 + nb) * hs), self._hdr).astype(np.int64)
        self._bs, last, sizes = int(h[1]), int(h[2]) or int(h[1]), h[3:]
        if nb == 0 or (nb - 1) * self._bs + last != self._need:
            raise LfsimError(f"{self.path}: VTI compressed blocks hold {(nb - 1) * self._bs + last}"
                             f" bytes, WholeExtent needs {self._need}; the file is inconsistent")
        self._blocks = np.concatenate([[0], np.cumsum(sizes)]) + (3 + nb) * hs
        self._fetch = read

    def _inflate_block(self, i: int) -> bytes:
        c0, c1 = int(self._blocks[i]), int(self._blocks[i + 1])
        data = self._fetch(c0, c1 - c0)
        if len(data) != c1 - c0:
            raise LfsimError(f"{self.path}: VTI compressed block {i} is cut off; the file is "
                             "truncated")
        return self._inflate(data)

    def _bytes(self, a: int, b: int) -> bytes:
        if self._blocks is None:
            out = self._fetch(a, b - a)
        else:
            first, last = a // self._bs, (b - 1) // self._bs
            out = b"".join(self._block(i) for i in range(first, last + 1))
            out = out[a - first * self._bs:b - first * self._bs]
        if len(out) != b - a:
            raise LfsimError(f"{self.path}: VTI data ends at byte {a + len(out)} of {self._need}; "
                             "the file is truncated")
        return out

    def _read(self, z, y, x):
        plane = self.shape[1] * self.shape[2] * self.stored_dtype.itemsize
        with file_errors(self.path, "VTK XML"):
            buf = self._bytes(z.start * plane, z.stop * plane)
        return np.frombuffer(buf, self.stored_dtype).reshape(-1, *self.shape[1:])[:, y, x]


def _b64_text(mm, base: int) -> bytes:
    """Base64 text of an appended array: up to the next character outside the alphabet."""
    m = re.compile(rb"[A-Za-z0-9+/=]*").match(mm, base)
    return m.group(0)


def _b64_reader(text: bytes, hdr: np.dtype, compressed: bool):
    """``read(off, n)`` over base64 ``text`` holding a header then data, encoded either as two
    base64 runs (what VTK writes) or as one."""
    hs = hdr.itemsize
    nb = int(np.frombuffer(base64.b64decode(text[:12])[:hs], hdr)[0]) if compressed else 0
    hbytes = (3 + nb) * hs if compressed else hs
    hchars = 4 * -(-hbytes // 3)
    if hbytes % 3 and text[hchars - 1:hchars] == b"=":  # header padded => encoded on its own
        head, body = base64.b64decode(text[:hchars]), text[hchars:]
        return lambda off, n: (head[off:off + n] if off + n <= hbytes
                               else _b64_range(body, off - hbytes, n))
    return lambda off, n: _b64_range(text, off, n)


def _b64_range(text: bytes, off: int, n: int) -> bytes:
    """Bytes ``[off, off+n)`` of the base64 ``text`` decoded, decoding only what covers them."""
    c0 = 4 * (off // 3)
    dec = base64.b64decode(text[c0:4 * -(-(off + n) // 3)])
    return dec[off - 3 * (off // 3):off - 3 * (off // 3) + n]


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
