"""Open any supported volume file as a :class:`VolumeSource`, and the non-finite value policy.

Formats, chosen by suffix, else by the file's first bytes (``format=`` forces one):

=======  ===================================  =======  =======================================
raw      ``.raw .bin .dat`` (shape, dtype,    nifti    ``.nii .nii.gz .hdr .img``
         byte_order required)                 tiff     ``.tif .tiff``
npy      ``.npy``                             vtk      ``.vtk`` (legacy, read by VTK)
nrrd     ``.nrrd .nhdr``                      vti/vtr  ``.vti .vtr`` (XML, read by VTK)
zarr     a folder (``.zarr``, OME-Zarr)       mha      ``.mha .mhd`` (MetaImage, read by VTK)
slc      ``.slc``
=======  ===================================  =======  =======================================

Formats a reader must load whole (legacy ``.vtk``, compressed MetaImage, ASCII NRRD) are refused
above an in-memory limit (4 GiB, ``LFSIM_IN_MEMORY_GIB``); the others are read region by region.
Every source reports ``spacing`` (x, y, z), ``unit``, ``orientation`` and ``space``
(:mod:`lfsim.volume.orientation`); ``unit=`` sets the unit when the file has none or a wrong one.

Non-finite values (float volumes only): ``nonfinite='reject'`` (default) raises on the first read
of a region holding NaN/Inf (``validate=True`` scans the whole volume at open instead, and the
error names the total count); ``'zero'`` reads NaN/±Inf as 0; ``'clamp'`` reads +Inf as the
largest finite value, -Inf and NaN as the smallest (one streamed pass finds them on first read).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .formats import NiftiSource, SlcSource, TiffSource, open_nrrd
from .orientation import normalise_unit
from .raw import NpySource, RawSource, check_spacing
from .source import ValueStats, VolumeSource, check_input
from .vtk_source import VtkSource
from .zarr_source import ZarrSource

_SUFFIXES = {".raw": "raw", ".bin": "raw", ".dat": "raw", ".npy": "npy", ".nrrd": "nrrd",
             ".nhdr": "nrrd", ".nii": "nifti", ".hdr": "nifti", ".img": "nifti", ".tif": "tiff",
             ".tiff": "tiff", ".vtk": "vtk", ".vti": "vti", ".vtr": "vtr", ".mha": "mha",
             ".mhd": "mha", ".slc": "slc", ".zarr": "zarr"}
_MAGIC = [(b"\x93NUMPY", "npy"), (b"NRRD", "nrrd"), (b"II*\0", "tiff"), (b"MM\0*", "tiff"),
          (b"II+\0", "tiff"), (b"MM\0+", "tiff"), (b"# vtk DataFile", "vtk"), (b"11111", "slc"),
          (b"ObjectType = Image", "mha")]
_READERS = {"npy": NpySource, "nrrd": open_nrrd, "nifti": NiftiSource, "tiff": TiffSource,
            "vtk": VtkSource, "vti": VtkSource, "vtr": VtkSource, "mha": VtkSource,
            "slc": SlcSource, "zarr": ZarrSource}
_VTK_FORMATS = ("vtk", "vti", "vtr", "mha")
POLICIES = ("reject", "zero", "clamp")


def open_volume(path, *, shape=None, dtype=None, byte_order=None, spacing=None, offset: int = 0,
                format: str | None = None, nonfinite: str = "reject",
                validate: bool = False, unit: str | None = None) -> VolumeSource:
    """Open a volume file for region reads.

    Parameters
    ----------
    path : file or folder (Zarr).
    shape, dtype, byte_order, offset : raw files only: ``(z, y, x)`` voxel counts, stored dtype,
        ``'little'``/``'big'`` (required for multi-byte dtypes), header bytes to skip.
    spacing : ``(x, y, z)`` voxel size overriding the file's (raw files: default 1).
    format : force a reader (``'raw'``, ``'npy'``, ``'nrrd'``, ``'nifti'``, ``'tiff'``,
        ``'vtk'``, ``'vti'``, ``'vtr'``, ``'mha'``, ``'slc'``, ``'zarr'``) instead of guessing.
    nonfinite : ``'reject'``, ``'zero'`` or ``'clamp'`` (module docstring).
    validate : scan the whole volume now and fail early on non-finite values (``'reject'``).
    unit : length unit of the spacing (``'mm'``, ``'micrometer'``, ...), replacing the file's.

    Returns
    -------
    VolumeSource whose ``describe()`` records the path and format.
    """
    path = Path(path)
    if nonfinite not in POLICIES:
        raise LfsimError(f"nonfinite={nonfinite!r} is not one of {', '.join(POLICIES)}")
    check_input(path, "any")  # a pipe or device would hang the format guess or the reader
    fmt = format or _guess(path, shape)
    check_input(path, "dir" if fmt == "zarr" else "file")
    if spacing is not None:
        spacing = check_spacing(spacing, str(path))
    if fmt == "raw":
        src = RawSource(path, shape, dtype, byte_order=byte_order, spacing=spacing, offset=offset)
    elif fmt in _READERS:
        given = [k for k, v in (("shape", shape), ("dtype", dtype), ("byte_order", byte_order),
                                ("offset", offset or None)) if v is not None]
        if given:
            raise LfsimError(f"{path}: {', '.join(given)} apply to raw files only; {fmt} files "
                             "carry them in their header (spacing= may still override)")
        kw = {"spacing": spacing, **({"kind": fmt} if fmt in _VTK_FORMATS else {})}
        src = _READERS[fmt](path, **kw)
        src._init = ((path,), kw)                         # reopened, not copied, when pickled
    else:
        raise LfsimError(f"{path}: unknown format {fmt!r}; use one of raw, "
                         f"{', '.join(_READERS)}")
    if unit is not None:
        src.unit = normalise_unit(unit)
    if src.dtype.kind != "f":
        return src
    if validate and nonfinite == "reject":
        check_finite(src)
    return NonFiniteFilter(src, nonfinite)


def _guess(path: Path, shape) -> str:
    if path.is_dir():
        return "zarr"
    name = path.name.lower()
    suffix = ".nii" if name.endswith(".nii.gz") else path.suffix.lower()
    if suffix in _SUFFIXES:
        return _SUFFIXES[suffix]
    with open(path, "rb") as fh:
        head = fh.read(512)
    for magic, fmt in _MAGIC:
        if head.lstrip().startswith(magic):
            return fmt
    if head.startswith(b"<?xml") or head.startswith(b"<VTKFile"):
        if b'type="ImageData"' in head:
            return "vti"
        if b'type="RectilinearGrid"' in head:
            return "vtr"
    if len(head) >= 348 and head[344:347] in (b"n+1", b"ni1"):
        return "nifti"
    if head[:2] == b"\x1f\x8b":
        return "nifti"  # gzip: lfsim's only gzip-wrapped format is .nii.gz
    if shape is not None:
        return "raw"
    raise LfsimError(f"{path}: cannot tell the file format from its name or first bytes; pass "
                     "format=, or shape/dtype/byte_order for a raw file")


# -- non-finite values -----------------------------------------------------------------------
def check_finite(source: VolumeSource) -> ValueStats:
    """Stream ``source`` once; return its :class:`ValueStats` or raise if it holds NaN/Inf."""
    st = source.stats()
    if st.nonfinite_count:
        raise LfsimError(f"{source.name}: {st.nonfinite_count} non-finite voxels (NaN/Inf), the "
                         f"first at (z, y, x)={st.first_nonfinite}; fix the data or open it with "
                         "nonfinite='zero' or 'clamp'")
    return st


class NonFiniteFilter(VolumeSource):
    """Apply a non-finite policy to a float source on every read (module docstring)."""

    def __init__(self, inner: VolumeSource, policy: str = "reject"):
        if policy not in POLICIES:
            raise LfsimError(f"nonfinite={policy!r} is not one of {', '.join(POLICIES)}")
        self.inner, self.policy, self._range = inner, policy, None
        self.shape, self.dtype = inner.shape, inner.dtype
        self.spacing, self.name = inner.spacing, inner.name
        self.unit, self.orientation, self.space = inner.unit, inner.orientation, inner.space

    @property
    def path(self):
        return getattr(self.inner, "path", None)

    @property
    def format(self):
        return getattr(self.inner, "format", None)

    def inputs(self):
        return self.inner.inputs()

    def identity(self, *args, **kwargs) -> dict:
        return self.inner.identity(*args, **kwargs)  # the policy is part of describe()

    def _read(self, z, y, x):
        a = self.inner.read(z, y, x)
        bad = ~np.isfinite(a)
        if not bad.any():
            return a
        if self.policy == "reject":
            first = tuple(int(i) + s.start for i, s in zip(np.argwhere(bad)[0], (z, y, x)))
            raise LfsimError(f"{self.name}: {int(bad.sum())} non-finite voxels (NaN/Inf) in region "
                             f"z {z.start}:{z.stop}, y {y.start}:{y.stop}, x {x.start}:{x.stop}, "
                             f"the first at (z, y, x)={first}; fix the data or open it with "
                             "nonfinite='zero' or 'clamp'")
        a = a.copy()
        if self.policy == "zero":
            a[bad] = 0
            return a
        lo, hi = self.finite_range()
        a[np.isposinf(a)] = hi
        a[np.isneginf(a) | np.isnan(a)] = lo
        return a

    def finite_range(self) -> tuple[float, float]:
        """(min, max) of the finite values, streamed once and kept."""
        if self._range is None:
            st = self.inner.stats()
            self._range = (st.vmin, st.vmax)
        return self._range

    def stats(self, slab: int = 64) -> ValueStats:
        if self.policy == "reject":
            return check_finite(self.inner)
        return super().stats(slab)

    def describe(self) -> dict:
        return {**self.inner.describe(), "nonfinite": self.policy}

    def __repr__(self) -> str:
        return f"{self.inner!r}.nonfinite({self.policy})"
