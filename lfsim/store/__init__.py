"""Bricked multiresolution stores (SPEC §5): the out-of-core volume the renderer reads.

Data flow: a :class:`~lfsim.volume.VolumeSource` → :func:`preprocess` (with :class:`BuildParams`:
brick edge, apron, workers) → a sealed OME-Zarr store on disk (:func:`seal` writes its manifest,
:func:`load_manifest` checks it) → :class:`BrickStore` (bricks and per-brick flags
``EMPTY | CONSTANT | STORED`` level by level, over the :class:`OctreeLayout`; ``verify()`` gives a
:class:`VerifyReport`) → the renderer's loader. :func:`store_summary` / :func:`format_summary`
describe a store (``lfsim info``); :mod:`.faults` damages stores on purpose, for tests and the
fault benchmarks.
"""

from . import faults
from .bricking import CONSTANT, EMPTY, STORED
from .build import BuildParams, preprocess
from .info import format_summary, store_summary
from .integrity import load_manifest, seal
from .layout import OctreeLayout
from .reader import BrickStore, VerifyReport

__all__ = ["BrickStore", "BuildParams", "CONSTANT", "EMPTY", "OctreeLayout", "STORED",
           "VerifyReport", "faults", "format_summary", "load_manifest", "preprocess", "seal",
           "store_summary"]
