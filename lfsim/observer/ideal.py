"""The ideal view: the volume seen directly by a pinhole at the eye, what a perfect display shows.

An :class:`~.eye.EyeCamera` looks at the screen; its pixel ``(x, y)`` looks along
:meth:`EyeCamera.ray_directions`. The ideal view casts exactly those rays (origin: the eye) through
the volume with the :class:`~lfsim.renderer.renderer.VolumeRenderer` that rendered the light field
(same store, transfer function and placement), so it is pixel-aligned with the predicted view of
the same eye: at ``h = 1`` an eye at the virtual observer's height and distance sees, at screen
point ``X``, projector pixels whose Eq. 1 rays start (nearly) at the eye and pass through ``X``,
the very ray of the ideal view's pixel.

A display shows only what lies behind its screen rectangle as seen from the eye: pixels whose eye
ray misses the screen (:func:`screen_mask`) are set to zero in the ideal view, as they are dark in
the predicted one.

To share the light field's renderer, take it from the light-field render process:
``LightFieldRenderer(store, display, tf, placement=...).renderer``
(:mod:`lfsim.display_model.lightfield`).

Surface meshes (:mod:`lfsim.display_model.meshes`) drawn in the light field are drawn here too:
``ideal_views(..., meshes=lfr.meshes)`` traces them along the eye's rays, cuts the volume at
occluding ones and lays shine-through ones over it, as the projectors' images do. (The Mitsuba
prediction needs no mesh: it sees the projector images, which contain it.)
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import LfsimError
from .eye import EyeCamera


def screen_mask(camera: EyeCamera, screen_size: tuple[float, float]) -> np.ndarray:
    """``(H, W)`` bool: True where the eye pixel's ray meets the screen rectangle (z = 0)."""
    d = camera.ray_directions(screen_size)
    o = np.asarray(camera.position)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[..., 2]
        x = o + d * t[..., None]
    (w, h) = screen_size
    return (d[..., 2] < 0) & (np.abs(x[..., 0]) <= w / 2) & (np.abs(x[..., 1]) <= h / 2)


def eye_rays(cameras: Sequence[EyeCamera], screen_size: tuple[float, float], module):
    """The pixel rays of all ``cameras`` as one :class:`~lfsim.renderer.rays.Rays` batch and the
    :class:`~lfsim.renderer.octree.cut.View` of each eye.

    Lanes: eye, then row (top first), then column. The directions are each camera's
    (:meth:`EyeCamera.directions_numpy`, the one construction of :mod:`lfsim.camera`, its FOV
    resolved for ``screen_size``); the footprint is the pinhole's (``2 tan(fov_x / 2) / W``
    metres per metre of ray), taken from the first camera: all cameras of a batch must share
    resolution and field of view.
    """
    from ..renderer._device import to_device
    from ..renderer.octree.cut import View
    from ..renderer.rays import Rays

    cams = [c.resolved(screen_size) for c in cameras]
    if not cams:
        raise LfsimError("ideal views need at least one EyeCamera")
    fovs = [c.fov_x_deg for c in cams]
    if len({c.resolution for c in cams}) != 1 or max(fovs) - min(fovs) > 1e-9:
        raise LfsimError("eyes of one batch must share resolution and fov_x_deg; give fov_x_deg "
                         "explicitly or split the batch")
    W, _ = cams[0].resolution
    footprint = cams[0].footprint
    d = np.concatenate([c.directions_numpy().reshape(-1, 3) for c in cams])
    o = np.repeat(np.array([c.position for c in cams]), d.shape[0] // len(cams), axis=0)
    origin = module.Array3f(*(to_device(module.Float, o[:, a]) for a in range(3)))
    direction = module.Array3f(*(to_device(module.Float, d[:, a]) for a in range(3)))
    views = [View(footprint, c.position) for c in cams]
    return Rays(origin, direction, footprint, width=W), views


def ideal_views(renderer, cameras: Sequence[EyeCamera], screen_size: tuple[float, float], *,
                max_frames: int = 100, meshes=None) -> np.ndarray:
    """What a perfect display shows each eye: ``(K, H, W, 3)`` float32 linear RGB.

    Parameters
    ----------
    renderer : VolumeRenderer
        The renderer (store, transfer function, :class:`VolumeGeometry` placement) of the light
        field; its working set converges for the eye rays first.
    cameras : sequence of EyeCamera
        Eyes of one resolution and field of view.
    screen_size : (width, height)
        Screen size in metres (``Display.screen_size``); pixels whose ray misses the screen are 0.
    meshes : MeshSet, optional
        Surface meshes in display metres (e.g. ``LightFieldRenderer.meshes``), composited by depth.

    Returns
    -------
    ndarray, (K, H, W, 3)
        Premultiplied RGB over the renderer's background (black by default), the units of the
        projector images.
    """
    cams = list(cameras)
    rays, views = eye_rays(cams, screen_size, renderer.module)
    W, H = cams[0].resolution
    if meshes:
        from ..display_model.meshes import render_view

        rgba = render_view(renderer, rays, views, meshes, max_frames=max_frames)[0]
        rgba = rgba.reshape(len(cams), H, W, 4)
    else:
        frames = renderer.converge(rays, views, max_frames=max_frames)
        rgba = frames[-1].output.image(W, H * len(cams)).reshape(len(cams), H, W, 4)
    masks = np.stack([screen_mask(c, screen_size) for c in cams])
    return np.where(masks[..., None], rgba[..., :3], 0.0).astype(np.float32)

