"""VTK's own files read by VTK: legacy ``.vtk``, XML ``.vti``/``.vtr``, MetaImage ``.mha``/``.mhd``.

Every file is parsed by VTK's readers (``vtkDataSetReader``, ``vtkXMLImageDataReader``,
``vtkXMLRectilinearGridReader``, ``vtkMetaImageReader``); lfsim writes no parser of its own. How a
region is read depends on what the format and its reader allow:

============  ==================================================================================
.vti .vtr     streamed: the XML reader reads only the requested extent (``UpdateExtent``), for
              every encoding VTK writes (raw or base64, appended or inline, none/zlib/LZ4/LZMA
              compression: only the compressed blocks overlapping the region are inflated);
              an uncompressed raw appended array is read with ``pread`` at the place VTK's XML
              parse gives (VTK reads a file cut short there as zeros, silently); an ASCII array
              is loaded whole (VTK would parse all its text for every region)
.mhd .mha     uncompressed with one data file (``ElementDataFile = name.raw`` or ``LOCAL``): the
              header from VTK, the voxels read with ``pread`` (:class:`~.raw.RawSource`), a slab
              at a time; compressed or a slice list: loaded whole by VTK
.vtk          legacy (STRUCTURED_POINTS or a uniform RECTILINEAR_GRID): loaded whole by VTK
============  ==================================================================================

A whole load holds the volume in memory; it is refused above :func:`in_memory_limit` bytes
(default 4 GiB, ``LFSIM_IN_MEMORY_GIB`` changes it) with a message naming the out-of-core routes:
convert the file to Zarr/NRRD-raw/uncompressed ``.mhd``, or build a procedural ``--zoom`` of a
smaller volume.

Geometry: spacing from the file (a rectilinear grid must be uniform); ``orientation`` is the
file's direction matrix (``Direction`` of a ``.vti``, ``TransformMatrix`` of a MetaImage, as VTK
reads them; identity otherwise), columns = world directions of the array axes x, y, z. A
MetaImage that names its ``AnatomicalOrientation`` (ITK writes one, e.g. ``RAI``) lies in ITK's
LPS patient frame: its orientation is converted to RAS and its ``space`` is ``'RAS'``; VTK's own
MetaImages (``???``) and the other VTK files name no patient frame (``space`` None). VTK files
carry no length unit (``unit`` None).
"""

from __future__ import annotations

import contextlib
import threading
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .orientation import LPS_TO_RAS, check_orientation
from .formats import _setup
from .raw import FileSource, RawSource, check_in_memory, check_spacing, default_name, \
    file_errors
from .source import check_input

@contextlib.contextmanager
def vtk_errors(path, fmt: str):
    """VTK reports errors to its output window (and its logger, on stderr) and carries on: keep
    them off stderr and turn the first into one line, preferred to any error that followed it."""
    import pyvista as pv
    from vtkmodules.vtkCommonCore import vtkLogger

    cutoff = vtkLogger.GetCurrentVerbosityCutoff()
    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_OFF)
    caught = pv.VtkErrorCatcher(send_to_logging=False)
    try:
        with file_errors(path, fmt), caught:
            yield
    except LfsimError:
        if not _vtk_errors(caught):
            raise
    finally:
        vtkLogger.SetStderrVerbosity(vtkLogger.ConvertToVerbosity(cutoff))
    errors = _vtk_errors(caught)
    if errors:
        why = (errors[0].strip().splitlines() or [""])[0][:200]
        raise LfsimError(f"{path}: VTK cannot read this {fmt} file ({why}); check that the file is "
                         "complete and really is " + fmt)


def _vtk_errors(caught) -> list[str]:
    """Errors, and warnings that report one (a legacy reader cut short warns "Error reading binary
    data!" and hands out zeros)."""
    return [e.alert for e in caught.error_events] + \
        [w.alert for w in caught.warning_events if "error" in w.alert.lower()]


def _numpy(array) -> np.ndarray:
    from vtkmodules.util.numpy_support import vtk_to_numpy

    return vtk_to_numpy(array)


def _even_spacing(path, axis: int, coordinates) -> float:
    """The step of a rectilinear grid's coordinate array, which must be even (relative 1e-4)."""
    d = np.diff(_numpy(coordinates).astype(np.float64))
    if d.size and not np.allclose(d, d.mean(), rtol=1e-4, atol=0):
        raise LfsimError(f"{path}: rectilinear grid with uneven {'xyz'[axis]} spacing "
                         f"({d.min():g} to {d.max():g}); lfsim reads regular grids: resample it "
                         "(e.g. pyvista's sample) to ImageData")
    return float(d.mean()) if d.size else 1.0


def _scalars(path, data, name: str | None = None):
    """The point array to read: ``name``, else the active scalars, else the first one-component
    numeric array."""
    pd = data.GetPointData()
    arrays = [pd.GetArray(i) for i in range(pd.GetNumberOfArrays())]
    arrays = [a for a in arrays if a is not None]
    if name is not None:
        arrays = [a for a in arrays if a.GetName() == name]
    else:
        active = pd.GetScalars()
        if active is not None:
            arrays.insert(0, active)
    for a in arrays:
        if a.GetNumberOfComponents() == 1 and _numpy(a).dtype.kind in "iuf":
            return a
    raise LfsimError(f"{path}: no one-component numeric point scalars in this VTK file (cell "
                     "data and vectors are not read); save the volume as point data")


class VtkSource(FileSource):
    """A ``.vtk`` / ``.vti`` / ``.vtr`` / ``.mha`` / ``.mhd`` volume (module docstring).

    Parameters
    ----------
    path : the file.
    spacing : (x, y, z) override of the file's spacing.
    kind : ``'vtk'``, ``'vti'``, ``'vtr'`` or ``'mha'`` (default: from the suffix).
    """

    def __init__(self, path, *, spacing=None, kind: str | None = None):
        self._init = ((path,), {"spacing": spacing, "kind": kind})  # reopened when pickled
        path = check_input(path, "file")
        self.path, self.name = Path(path), default_name(path)
        suffix = self.path.suffix.lower()
        self.format = kind or {".vti": "vti", ".vtr": "vtr", ".mha": "mha",
                               ".mhd": "mha"}.get(suffix, "vtk")
        if self.format not in ("vtk", "vti", "vtr", "mha"):
            raise LfsimError(f"{path}: VTK reader kind {kind!r} is not vtk, vti, vtr or mha")
        self._lock = threading.Lock()  # a VTK reader is one pipeline: one request at a time
        self._whole, self._reader, self._array = None, None, None
        self._load_whole = False  # loaded whole on the first read (compressed MetaImage, ASCII)
        self.space, self.unit = None, None
        what = {"vti": "VTK XML ImageData", "vtr": "VTK XML RectilinearGrid",
                "mha": "MetaImage", "vtk": "legacy VTK"}[self.format]
        self._what = what
        with vtk_errors(path, what):
            if self.format in ("vti", "vtr"):
                geometry = self._open_xml()
            elif self.format == "mha":
                geometry = self._open_meta()
            else:
                geometry = self._open_legacy()
        shape, stored, sp, direction, anatomical = geometry
        if anatomical:  # a MetaImage naming its anatomical orientation: ITK's LPS world
            direction, self.space = LPS_TO_RAS @ direction, "RAS"
        self.orientation = check_orientation(direction, str(path))
        _setup(self, path, self.format, shape, stored, sp, spacing)

    # -- opening ---------------------------------------------------------------------------
    def _open_xml(self):
        # the reader modules only: ``import vtk`` would load every VTK module (~100 MB)
        from vtkmodules.vtkCommonDataModel import vtkDataObject
        from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
        from vtkmodules.vtkIOXML import vtkXMLImageDataReader, vtkXMLRectilinearGridReader

        cls = vtkXMLImageDataReader if self.format == "vti" else vtkXMLRectilinearGridReader
        r = self._reader = cls()
        r.SetFileName(str(self.path))
        r.UpdateInformation()
        info = r.GetOutputInformation(0)
        e = info.Get(vtkStreamingDemandDrivenPipeline.WHOLE_EXTENT())
        if e is None:
            raise LfsimError(f"{self.path}: not a {self._what} file VTK can read (no extent)")
        self._origin = (e[0], e[2], e[4])
        shape = (e[5] - e[4] + 1, e[3] - e[2] + 1, e[1] - e[0] + 1)
        probe = self._update((e[0], e[0], e[2], e[2], e[4], e[4]))  # one voxel: names and types
        array = _scalars(self.path, probe)
        self._array = array.GetName()
        sel = r.GetPointDataArraySelection()  # read only that array from now on
        for i in range(sel.GetNumberOfArrays()):
            sel.SetArraySetting(sel.GetArrayName(i), int(sel.GetArrayName(i) == self._array))
        r.GetCellDataArraySelection().DisableAllArrays()
        stored = _numpy(array).dtype
        root = r.GetXMLParser().GetRootElement()
        self._raw_appended(root, stored, shape)
        if self.format == "vti":
            img = root.FindNestedElementWithName("ImageData")
            text = img.GetAttribute("Spacing") if img is not None else None
            # checked here: VTK would read a malformed Spacing as 1 1 1
            sp = check_spacing(text.split(), str(self.path)) if text else (1.0, 1.0, 1.0)
            d = info.Get(vtkDataObject.DIRECTION())
            direction = np.reshape(d, (3, 3)) if d is not None else np.eye(3)
        else:
            sp, direction = self._rectilinear_spacing(e), np.eye(3)
        return shape, stored, sp, direction, False

    def _raw_appended(self, root, stored, shape) -> None:
        """For an uncompressed array in raw appended data, read it with ``pread``
        (:class:`~.raw.RawSource`): VTK would read a file cut short as zeros, without a word.

        Where the bytes lie comes from VTK's own XML parse: the appended data's position, the
        array's ``offset`` and the header's byte count (checked against the extent)."""
        arrays, stack = [], [root]
        while stack:  # the DataArray elements of the array read
            el = stack.pop()
            if el.GetName() == "DataArray" and el.GetAttribute("Name") == self._array:
                arrays.append(el)
            stack += [el.GetNestedElement(i) for i in range(el.GetNumberOfNestedElements())]
        if any(a.GetAttribute("format") == "ascii" for a in arrays):
            self._load_whole = True  # VTK parses all the text for any extent: parse it once
            return
        app = root.FindNestedElementWithName("AppendedData")
        if root.GetAttribute("compressor") or self.format != "vti" or app is None or \
                app.GetAttribute("encoding") != "raw" or len(arrays) != 1 or \
                arrays[0].GetAttribute("format") != "appended":
            return
        order = ">" if root.GetAttribute("byte_order") == "BigEndian" else "<"
        head = np.dtype(order + ("u8" if root.GetAttribute("header_type") == "UInt64" else "u4"))
        start = self._reader.GetXMLParser().GetAppendedDataPosition() + \
            int(arrays[0].GetAttribute("offset") or 0)
        with open(self.path, "rb") as fh:
            fh.seek(start)
            count = np.frombuffer(fh.read(head.itemsize).ljust(head.itemsize, b"\0"), head)[0]
        need = int(np.prod(shape)) * stored.itemsize
        if int(count) != need:
            raise LfsimError(f"{self.path}: VTI array holds {int(count)} bytes, WholeExtent needs "
                             f"{need}; the file is inconsistent or truncated")
        self._raw = RawSource(self.path, shape, stored.newbyteorder(order),
                              byte_order="big" if order == ">" else "little",
                              offset=start + head.itemsize, trailing_ok=True)

    def _rectilinear_spacing(self, e) -> tuple:
        """Spacing of a rectilinear grid, read from its three coordinate arrays (must be even)."""
        sp = []
        for axis, get in enumerate(("GetXCoordinates", "GetYCoordinates", "GetZCoordinates")):
            ext = [e[0], e[0], e[2], e[2], e[4], e[4]]
            ext[2 * axis + 1] = e[2 * axis + 1]
            sp.append(_even_spacing(self.path, axis, getattr(self._update(tuple(ext)), get)()))
        return tuple(sp)

    def _open_meta(self):
        from vtkmodules.vtkIOImage import vtkMetaImageReader

        r = vtkMetaImageReader()
        r.SetFileName(str(self.path))
        r.UpdateInformation()
        if r.GetNumberOfScalarComponents() != 1:
            raise LfsimError(f"{self.path}: MetaImage with {r.GetNumberOfScalarComponents()} "
                             "components per voxel; lfsim reads scalar volumes")
        e = r.GetDataExtent()
        shape = (e[5] - e[4] + 1, e[3] - e[2] + 1, e[1] - e[0] + 1)
        from vtkmodules.util.numpy_support import get_numpy_array_type

        stored = np.dtype(get_numpy_array_type(r.GetDataScalarType()))
        direction = np.reshape(r.GetDataDirection(), (3, 3))
        raw = self._meta_raw_part(stored, shape)
        if raw is not None:  # a format-level slab read of the data part VTK pointed us to
            file, offset = raw
            order = "big" if r.GetDataByteOrderAsString() == "BigEndian" else "little"
            self._raw = RawSource(file, shape, stored, byte_order=order, offset=offset,
                                  trailing_ok=file == self.path)
            self.files = [file]
        else:
            self._reader, self._load_whole = r, True
        named = (r.GetAnatomicalOrientation() or "").strip() not in ("", "???")
        return shape, stored, r.GetDataSpacing(), direction, named

    def _meta_raw_part(self, stored, shape):
        """``(data file, offset)`` if the MetaImage's voxels lie uncompressed in one file.

        VTK does not report where the voxels are, so the three header keys that say it
        (``CompressedData``, ``HeaderSize``, ``ElementDataFile``, the last key of a MetaImage
        header) are looked up in the header text.
        """
        keys, pos = {}, 0
        with open(self.path, "rb") as fh:
            for line in fh:
                pos += len(line)
                k, sep, v = line.decode("latin-1").partition("=")
                if sep:
                    keys[k.strip()] = v.strip()
                if k.strip() == "ElementDataFile" or pos > 1 << 16:
                    break
        name = keys.get("ElementDataFile", "")
        if keys.get("CompressedData", "False").lower() == "true" or not name or \
                name.split()[0] == "LIST" or "%" in name or len(name.split()) > 1:
            return None
        skip = int(keys.get("HeaderSize", "0") or 0)
        if name == "LOCAL":
            return (self.path, pos) if skip == 0 else None
        file = self.path.parent / name
        if skip == -1:
            skip = file.stat().st_size - int(np.prod(shape)) * stored.itemsize
        return file, skip

    def _open_legacy(self):
        from vtkmodules.vtkIOLegacy import vtkDataSetReader

        check_in_memory(self.path, self._legacy_bytes(), "legacy VTK")  # before loading it
        r = vtkDataSetReader()
        r.SetFileName(str(self.path))
        r.ReadAllScalarsOn()
        r.ReadAllColorScalarsOn()
        r.Update()
        out = r.GetOutput()
        if out is None or not out.IsA("vtkImageData") and not out.IsA("vtkRectilinearGrid"):
            kind = out.GetClassName() if out is not None else "nothing"
            raise LfsimError(f"{self.path}: legacy VTK file holds {kind}; lfsim reads "
                             "STRUCTURED_POINTS (or a uniform RECTILINEAR_GRID) volumes")
        e = out.GetExtent()
        shape = (e[5] - e[4] + 1, e[3] - e[2] + 1, e[1] - e[0] + 1)
        array = _scalars(self.path, out)
        data = _numpy(array)
        if data.size != int(np.prod(shape)):
            raise LfsimError(f"{self.path}: VTK read {data.size} values, DIMENSIONS need "
                             f"{int(np.prod(shape))}; the file is truncated")
        self._whole = data.reshape(shape)
        if out.IsA("vtkImageData"):
            sp = out.GetSpacing()
        else:  # the whole grid is in memory already: read the coordinates from it
            sp = [_even_spacing(self.path, axis, getattr(out, get)()) for axis, get in
                  enumerate(("GetXCoordinates", "GetYCoordinates", "GetZCoordinates"))]
        return shape, data.dtype, sp, np.eye(3), False

    def _legacy_bytes(self) -> int:
        """Bytes a legacy file's point scalars take in memory, from its header (VTK's
        ``UpdateInformation``), or the file's size if the header does not tell."""
        from vtkmodules.util.numpy_support import get_numpy_array_type
        from vtkmodules.vtkCommonDataModel import vtkDataObject as D
        from vtkmodules.vtkCommonExecutionModel import vtkStreamingDemandDrivenPipeline
        from vtkmodules.vtkIOLegacy import vtkStructuredPointsReader

        r = vtkStructuredPointsReader()
        r.SetFileName(str(self.path))
        if r.IsFileStructuredPoints():
            r.UpdateInformation()
            info = r.GetOutputInformation(0)
            e = info.Get(vtkStreamingDemandDrivenPipeline.WHOLE_EXTENT())
            field = D.GetActiveFieldInformation(info, D.FIELD_ASSOCIATION_POINTS, 0)  # scalars
            if e is not None and field is not None:
                n = (e[1] - e[0] + 1) * (e[3] - e[2] + 1) * (e[5] - e[4] + 1)
                return n * np.dtype(get_numpy_array_type(field.Get(D.FIELD_ARRAY_TYPE()))).itemsize
        return self.path.stat().st_size

    # -- reading ---------------------------------------------------------------------------
    def _update(self, extent):
        r = self._reader
        r.UpdateExtent(tuple(int(v) for v in extent))
        return r.GetOutput()

    def _load(self) -> None:
        """Read the whole volume once (formats VTK cannot read by region)."""
        check_in_memory(self.path, self.nbytes, f"{'compressed ' * (self.format == 'mha')}"
                        f"{self._what}{' ASCII' * (self.format != 'mha')}")
        with vtk_errors(self.path, self._what):
            self._reader.UpdateWholeExtent()  # (vtkMetaImageReader crashes on a sub-extent)
            out = self._reader.GetOutput()
            a = out.GetPointData().GetArray(self._array) if self._array else \
                _scalars(self.path, out)
            data = _numpy(a)
        if data.size != int(np.prod(self.shape)):
            raise LfsimError(f"{self.path}: VTK read {data.size} voxels of "
                             f"{int(np.prod(self.shape))}; the file is truncated")
        self._whole, self._reader = data.reshape(self.shape), None

    def _read(self, z, y, x):
        if getattr(self, "_raw", None) is not None:
            return self._raw._read(z, y, x)
        with self._lock:
            if self._whole is None and self._load_whole:
                self._load()
            if self._whole is not None:
                return self._whole[z, y, x]
            x0, y0, z0 = self._origin
            ext = (x0 + x.start, x0 + x.stop - 1, y0 + y.start, y0 + y.stop - 1,
                   z0 + z.start, z0 + z.stop - 1)
            with vtk_errors(self.path, self._what):
                out = self._update(ext)
                got = out.GetExtent()
                a = out.GetPointData().GetArray(self._array)
                data = _numpy(a) if a is not None else np.empty(0)
        n = [got[1] - got[0] + 1, got[3] - got[2] + 1, got[5] - got[4] + 1]
        if data.size != int(np.prod(n)) or any(g > w for g, w in zip(got[::2], ext[::2])) or \
                any(g < w for g, w in zip(got[1::2], ext[1::2])):
            raise LfsimError(f"{self.path}: VTK returned extent {tuple(got)} with {data.size} "
                             f"values for the region {ext}; the file is truncated or corrupt")
        block = data.reshape(n[2], n[1], n[0])
        return block[ext[4] - got[4]:ext[5] - got[4] + 1, ext[2] - got[2]:ext[3] - got[2] + 1,
                     ext[0] - got[0]:ext[1] - got[0] + 1]

    def describe(self) -> dict:
        d = super().describe()
        if self._array is not None:
            d["array"] = self._array
        return d
