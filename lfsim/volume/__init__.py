"""Volume sources (SPEC §5, input side): a scalar volume on disk, read region by region.

Data flow: a file (raw, npy, NRRD, NIfTI, TIFF, SLC, VTK, MetaImage or OME-Zarr) →
:func:`open_volume` (format by suffix or magic bytes, non-finite value policy) → a
:class:`VolumeSource` (``(z, y, x)`` regions, ``spacing`` ``(x, y, z)`` in ``unit``,
``orientation`` / ``space`` placing the axes in the world) → :func:`lfsim.store.preprocess`.
:class:`ZoomedSource` makes a procedural upsampling of a source on demand (the seed paper's
64-GVoxel test data); :class:`NpySource` / :class:`RawSource` wrap files directly;
:func:`check_input` validates an input path with a one-line error.
"""

from .open import open_volume
from .raw import NpySource, RawSource
from .source import ValueStats, VolumeSource, check_input
from .zoom import ZoomedSource

__all__ = ["NpySource", "RawSource", "ValueStats", "VolumeSource", "ZoomedSource",
           "check_input", "open_volume"]
