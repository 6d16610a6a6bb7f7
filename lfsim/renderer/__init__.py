"""Volume renderer (SPEC §3, §5): the out-of-core octree ray caster.

The sub-packages are the frame's stages, in data-flow order (their imports run one way)::

    tf/         transfer_function, preintegration,   τ, c, i, n, their pre-integrated tables
                tf_emptiness, presets/               (Eq. 2) and TF-dependent emptiness masks
    octree/     loader → cache → atlas → cut,        the host working set: asynchronous loads,
                working_set, visibility,             LRU brick cache, device atlas, visibility-
                spatial_index, keys                  driven refinement, the per-frame index
    kernel/     traversal, sampling → enhancers →    the device kernel: stackless walk, multilevel
                shading, compositing, mimda,         samples, Blinn–Phong, front-to-back or
                refraction, raycaster,               MImDA (Eq. 3), refraction, one fused kernel,
                reconstruction                       quincunx frame reconstruction (SPEC §5)
    enhancers/  clip plane, probe, band picker,      the view-dependent tools (SPEC §4)
                layers, multilevel shading
    renderer    the frame as a list of stages (VolumeRenderer); camera, rays, incore, reference
                (the dense, slow, obvious oracle) sit beside it

Public names for scripts and the CLI: the camera (:class:`Camera`, the one interface of
:mod:`lfsim.camera`; :class:`PinholeCamera`, :func:`view_rotation`,
:func:`oriented`), the cut's :class:`View`, :func:`full_cut` (the whole finest level in core, for
benchmarks and references), :func:`render_reference` over a :class:`DenseVolume`,
:class:`PullUp` (the visibility pull-up plan), ``CONTRIBUTED`` and ``REACHED`` (visibility codes),
:func:`unpack_keys` (octree keys), :func:`to_device` (NumPy → a flat Dr.Jit array),
:class:`DeviceImages` (a frame's images left on the device) and :class:`BrickReadWarning`.
"""

from ._device import to_device
from .camera import Camera, PinholeCamera, oriented, view_rotation
from .kernel.compositing import Compositor, FrontToBack
from .octree.cut import View
from .incore import full_cut
from .octree.keys import unpack_keys
from .octree.loader import BrickReadWarning
from .kernel.mimda import MImDA
from .tf.preintegration import (
                             DEFAULT_RESOLUTION,
                             EPSILON,
                             PreintegratedTF,
                             PreintegrationTables,
                             preintegrate,
                             segment_reference,
)
from .images import DeviceImages
from .kernel.raycaster import RayCaster, RenderOutput, RenderSettings
from .rays import Footprint, Rays, VolumeGeometry
from .reference import DenseVolume, render_reference
from .renderer import Frame, VolumeRenderer
from .tf.transfer_function import TransferFunction
from .octree.visibility import CONTRIBUTED, REACHED, PullUp
from .octree.working_set import WorkingSet, WorkingSetSettings

__all__ = ["BrickReadWarning", "CONTRIBUTED", "Camera", "Compositor", "DEFAULT_RESOLUTION", "DenseVolume",
           "DeviceImages",
           "EPSILON", "Footprint", "Frame", "FrontToBack", "MImDA", "PinholeCamera", "PreintegratedTF",
           "PreintegrationTables", "PullUp", "REACHED", "RayCaster", "Rays", "RenderOutput",
           "RenderSettings", "TransferFunction", "View", "VolumeGeometry", "VolumeRenderer",
           "WorkingSet", "WorkingSetSettings", "full_cut", "oriented", "preintegrate",
           "render_reference", "segment_reference", "to_device", "unpack_keys", "view_rotation"]
