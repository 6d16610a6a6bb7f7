"""Orientation and length unit of a volume, as its source states them.

Convention (every :class:`~.source.VolumeSource`):

``orientation``
    3×3 direction matrix ``D`` whose columns are the unit vectors, in the source's world frame,
    along which the array's x, y, z indices grow
    (``world = origin + D · diag(spacing) · (x, y, z)``; ``x`` is the fastest array axis, ``z``
    the slowest). Identity when the source says nothing.
``space``
    The world frame's name: ``'RAS'`` when the source places the volume in a patient frame, then
    ``D`` maps into RAS+ (world +x = patient Right, +y = Anterior, +z = Superior: nibabel's and
    3D Slicer's convention), whatever frame the file used (an NRRD ``space`` of LPS, ITK's LPS
    MetaImages, ...); ``None`` when the world frame is the file's own, with no anatomical meaning.
``unit``
    Length unit of the spacing as OME-Zarr / UDUNITS-2 names it (``'millimeter'``,
    ``'micrometer'``, ...), ``None`` when unknown.

Where each reader finds them: NIfTI — the affine nibabel chooses (sform, else qform), unit from
``xyzt_units``; NRRD — ``space directions`` and ``space`` (or ``space dimension``: a frame of its
own), unit from ``space units``; MetaImage — ``TransformMatrix`` (LPS, converted to RAS); VTI —
``Direction``; OME-Zarr — the axes' ``unit``. A shear or rounding in the file is removed by taking
the nearest rotation/reflection (polar decomposition), so ``D`` is always orthonormal.
"""

from __future__ import annotations

import numpy as np

from ..errors import LfsimError

#: LPS (DICOM, ITK) to RAS: x and y flip
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])

#: NRRD ``space`` values naming a patient frame, as the matrix taking their axes to RAS
_NRRD_SPACES = {
    "right-anterior-superior": np.eye(3), "ras": np.eye(3),
    "left-anterior-superior": np.diag([-1.0, 1, 1]), "las": np.diag([-1.0, 1, 1]),
    "left-posterior-superior": LPS_TO_RAS, "lps": LPS_TO_RAS,
    "scanner-xyz": np.eye(3),  # the scanner's own RAS-like frame (NRRD spec)
    "3d-right-handed": None, "3d-left-handed": None,  # frames of their own: no patient axes
}

#: spellings of units in the formats' headers -> OME-Zarr / UDUNITS-2 names
_UNITS = {"mm": "millimeter", "millimeter": "millimeter", "millimeters": "millimeter",
          "um": "micrometer", "µm": "micrometer", "\\u00b5m": "micrometer", "micron": "micrometer",
          "micrometer": "micrometer", "microns": "micrometer", "nm": "nanometer",
          "nanometer": "nanometer", "cm": "centimeter", "centimeter": "centimeter",
          "m": "meter", "meter": "meter", "metre": "meter", "inch": "inch", "in": "inch",
          "angstrom": "angstrom", "å": "angstrom"}


def check_orientation(matrix, what: str) -> np.ndarray:
    """``matrix`` as the nearest orthonormal 3×3 matrix, or a one-line error if it is singular."""
    try:
        m = np.asarray(matrix, float).reshape(3, 3)
    except (TypeError, ValueError):
        raise LfsimError(f"{what}: orientation {matrix!r} is not a 3×3 matrix") from None
    if not np.isfinite(m).all():
        raise LfsimError(f"{what}: orientation matrix holds NaN/Inf; fix the file's direction")
    u, s, vt = np.linalg.svd(m)
    if s.min() < 1e-6 * max(s.max(), 1e-300):
        raise LfsimError(f"{what}: orientation matrix {m.tolist()} is singular (two array axes "
                         "point the same way); fix the file's direction")
    return u @ vt


def normalise_unit(unit, what: str = "unit") -> str | None:
    """A length unit in the OME-Zarr/UDUNITS spelling (``'mm'`` -> ``'millimeter'``), ``None``
    for unknown/absent; an unrecognised name is kept as given (lower-case)."""
    if unit is None:
        return None
    text = str(unit).strip().strip('"').lower()
    if text in ("", "unknown", "none", "pixel", "voxel"):
        return None
    return _UNITS.get(text, text)


def nifti_orientation(affine, zooms) -> np.ndarray:
    """RAS direction matrix of a NIfTI image from nibabel's affine (columns divided by the
    voxel sizes)."""
    a = np.asarray(affine, float)[:3, :3]
    z = np.asarray(zooms[:3], float)
    z = np.where(z > 0, z, 1.0)
    return a / z[None, :]


def nrrd_orientation(header, what: str) -> tuple[np.ndarray, str | None]:
    """``(D, space)`` of an NRRD header: ``space directions`` (rows = axes) normalised, taken to
    RAS when ``space`` names a patient frame."""
    dirs = header.get("space directions")
    if dirs is None:
        return np.eye(3), None
    rows = [np.asarray(v, float) for v in dirs]
    rows = [v for v in rows if v.shape == (3,) and np.isfinite(v).all()]  # 'none' axes dropped
    if len(rows) != 3:
        return np.eye(3), None
    m = np.stack([v / (np.linalg.norm(v) or 1.0) for v in rows], axis=1)  # columns = axes
    space = str(header.get("space", "")).strip().lower()
    to_ras = _NRRD_SPACES.get(space)
    if to_ras is None:
        return m, None
    return to_ras @ m, "RAS"
