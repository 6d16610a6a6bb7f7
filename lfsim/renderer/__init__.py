"""Volume renderer (SPEC §3, §5): the out-of-core octree ray caster.

Data flow, one module per stage::

    transfer_function, preintegration   τ, c, i, n and their pre-integrated tables (Eq. 2)
    loader → cache (atlas) → cut        CPU working set: asynchronous loads, LRU brick cache,
                                        visibility-driven refinement (working_set ties them)
    spatial_index                       the per-frame octree index of the cut (neighbour pointers)
    traversal                           stackless octree walk (and the kd-restart baseline)
    sampling → enhancers → shading      multilevel samples, view-dependent tools, Blinn–Phong
    compositing                         front-to-back (MImDA replaces it)
    raycaster                           one fused kernel over rays (camera, or display Eq. 1)
    renderer                            the frame as a list of stages (VolumeRenderer)
    reference                           the dense, slow, obvious oracle

Public names for scripts and the CLI: the camera (:class:`Camera`, the one interface of
:mod:`lfsim.camera`; :class:`PinholeCamera`, :func:`view_rotation`,
:func:`oriented`), the cut's :class:`View`, :func:`full_cut` (the whole finest level in core, for
benchmarks and references), :func:`render_reference` over a :class:`DenseVolume`,
:class:`PullUp` (the visibility pull-up plan), :func:`unpack_keys` (octree keys),
:func:`to_device` (NumPy → a flat Dr.Jit array) and :class:`BrickReadWarning`.
"""

from ._device import to_device
from .camera import Camera, PinholeCamera, oriented, view_rotation
from .compositing import Compositor, FrontToBack
from .cut import View
from .incore import full_cut
from .keys import unpack_keys
from .loader import BrickReadWarning
from .mimda import MImDA
from .preintegration import (
                             DEFAULT_RESOLUTION,
                             EPSILON,
                             PreintegratedTF,
                             PreintegrationTables,
                             preintegrate,
                             segment_reference,
)
from .raycaster import RayCaster, RenderOutput, RenderSettings
from .rays import Footprint, Rays, VolumeGeometry
from .reference import DenseVolume, render_reference
from .renderer import Frame, VolumeRenderer
from .transfer_function import TransferFunction
from .visibility import PullUp
from .working_set import WorkingSet, WorkingSetSettings

__all__ = ["BrickReadWarning", "Camera", "Compositor", "DEFAULT_RESOLUTION", "DenseVolume",
           "EPSILON", "Footprint", "Frame", "FrontToBack", "MImDA", "PinholeCamera", "PreintegratedTF",
           "PreintegrationTables", "PullUp", "RayCaster", "Rays", "RenderOutput",
           "RenderSettings", "TransferFunction", "View", "VolumeGeometry", "VolumeRenderer",
           "WorkingSet", "WorkingSetSettings", "full_cut", "oriented", "preintegrate",
           "render_reference", "segment_reference", "to_device", "unpack_keys", "view_rotation"]
