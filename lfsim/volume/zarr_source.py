"""Zarr (v2 and v3) arrays and OME-Zarr images as volume sources; regions read chunk by chunk.

Given a group, the array is chosen as follows:

* an OME-Zarr image (``multiscales`` in the attributes, or ``ome.multiscales`` for OME-Zarr 0.5):
  the dataset with the most voxels (the highest resolution; by the spec it is the first). Axes
  other than the three spatial ones (``t``, ``c``) must have size 1. Spacing is the product of the
  dataset's and the multiscale's ``scale`` transforms, in the axes' unit;
* any other group: its only 3D array (an error lists the arrays when there are several).

The unit is the x axis' ``unit`` (OME-Zarr names, e.g. ``micrometer``); orientation is identity
(OME-Zarr 0.4/0.5 has no rotations), ``space`` None.

Leading axes of size 1 of a plain array are dropped (``(1, z, y, x)`` reads as ``(z, y, x)``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .orientation import normalise_unit
from .raw import FileSource, check_spacing, default_name, file_errors, settle_dtype
from .source import check_shape


class ZarrSource(FileSource):
    """A 3D scalar Zarr array, or the full-resolution array of an OME-Zarr image.

    Parameters
    ----------
    path : a ``.zarr`` folder (array or group), or a group path plus ``dataset``.
    dataset : path of the array inside the group (default: chosen as in the module docstring).
    spacing : (x, y, z) override of the OME-Zarr scale (else 1).
    """

    format = "zarr"

    def __init__(self, path, *, dataset: str | None = None, spacing=None):
        import zarr
        path = Path(path)
        self.path, self.name, self.unit = path, default_name(path), None
        with file_errors(path, "Zarr"):
            node = zarr.open(store=str(path), mode="r")
            if dataset is not None:
                node = node[dataset]
            arr, sp, self.dataset = self._choose(node)
        lead = len(arr.shape) - 3
        if lead < 0 or any(n != 1 for n in arr.shape[:lead]):
            raise LfsimError(f"{path}: Zarr array {self.dataset or '/'} has shape {arr.shape}; "
                             "lfsim reads 3D (z, y, x) arrays (extra leading axes of size 1 only)")
        self._arr, self._lead = arr, (0,) * lead
        self.shape = check_shape(arr.shape[lead:], str(path))
        self.spacing = check_spacing(spacing if spacing is not None else sp, str(path))
        self.stored_dtype = np.dtype(arr.dtype)
        self.dtype = settle_dtype(self, self.stored_dtype, str(path))

    # -- choosing the array ----------------------------------------------------------------
    def _choose(self, node):
        """(array, spacing (x, y, z), path inside the store) for an array or a group."""
        if not hasattr(node, "members"):  # an array
            return node, (1.0, 1.0, 1.0), ""
        attrs = dict(node.attrs)
        ms = attrs.get("multiscales") or attrs.get("ome", {}).get("multiscales")
        if ms:
            return self._ome(node, ms[0])
        arrays = [(k, a) for k, a in node.members(max_depth=None) if not hasattr(a, "members")]
        three = [(k, a) for k, a in arrays if len(a.shape) == 3]
        if len(three) != 1:
            names = ", ".join(f"{k} {a.shape}" for k, a in arrays) or "none"
            raise LfsimError(f"{self.path}: Zarr group holds {len(three)} 3D arrays (arrays: "
                             f"{names}); pass dataset='name' to pick one")
        return three[0][1], (1.0, 1.0, 1.0), three[0][0]

    def _ome(self, group, ms: dict):
        datasets = ms.get("datasets") or []
        if not datasets:
            raise LfsimError(f"{self.path}: OME-Zarr multiscales lists no datasets")
        arrays = [group[d["path"]] for d in datasets]
        best = max(range(len(arrays)), key=lambda i: int(np.prod(arrays[i].shape)))
        arr = arrays[best]
        axes = [a if isinstance(a, dict) else {"name": a} for a in ms.get("axes", [])]
        if not axes:  # OME-Zarr 0.1/0.2: implicit t, c, z, y, x
            axes = [{"name": n} for n in "tczyx"[-len(arr.shape):]]
        space = [i for i, a in enumerate(axes)
                 if a.get("type") == "space" or a.get("name") in ("z", "y", "x")]
        if len(axes) != len(arr.shape) or space != list(range(len(axes) - 3, len(axes))):
            raise LfsimError(f"{self.path}: OME-Zarr axes {[a.get('name') for a in axes]} do not "
                             "end in three spatial axes (z, y, x); lfsim reads 3D volumes")
        scale = np.ones(len(axes))
        for t in ms.get("coordinateTransformations", []) + \
                datasets[best].get("coordinateTransformations", []):
            if t.get("type") == "scale" and "scale" in t:
                scale = scale * np.asarray(t["scale"], float)
        self.unit = normalise_unit(axes[-1].get("unit"))
        return arr, tuple(scale[-1:-4:-1]), datasets[best]["path"]

    # -- reading ---------------------------------------------------------------------------
    def _read(self, z, y, x):
        with file_errors(self.path, "Zarr"):
            return np.asarray(self._arr[self._lead + (z, y, x)])

    def describe(self) -> dict:
        return {**super().describe(), "dataset": self.dataset,
                "chunks_zyx": list(self._arr.chunks[len(self._lead):])}
