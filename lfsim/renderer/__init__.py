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
"""

from .camera import PinholeCamera
from .compositing import Compositor, FrontToBack
from .mimda import MImDA
from .preintegration import (DEFAULT_RESOLUTION, EPSILON, PreintegratedTF, PreintegrationTables,
                             preintegrate, segment_reference)
from .raycaster import RayCaster, RenderOutput, RenderSettings
from .rays import Footprint, Rays, VolumeGeometry
from .renderer import Frame, VolumeRenderer
from .transfer_function import TransferFunction
from .working_set import WorkingSet, WorkingSetSettings

__all__ = ["Compositor", "DEFAULT_RESOLUTION", "EPSILON", "Footprint", "Frame", "FrontToBack",
           "MImDA", "PinholeCamera", "PreintegratedTF", "PreintegrationTables", "RayCaster", "Rays",
           "RenderOutput", "RenderSettings", "TransferFunction", "VolumeGeometry",
           "VolumeRenderer", "WorkingSet", "WorkingSetSettings", "preintegrate",
           "segment_reference"]
