"""A Mitsuba 3 scene of the display seen by one eye: projectors, holographic screen, eye, room.

* **Screen**: a ``rectangle`` spanning the screen (normal ``+z``, local ``x`` = display ``x``)
  carrying the ``holographic_diffuser`` BSDF (:mod:`.diffuser`).
* **Projectors**: one stock ``projector`` emitter per projector at its *physical* position
  (:attr:`Projector.physical_position`), with its physical frustum: the unfolded one of
  :attr:`Projector.frustum` about :attr:`Projector.position`, reflected across a side mirror where
  the hardware is that mirror's image of the unfolded centre (whole-screen layouts with mirrors).
* **Side mirrors** (displays with ``mirrors``): two ``rectangle`` shapes on the planes
  ``x = +-W/2`` (:attr:`.Display.mirror_planes`) with a perfect-mirror ``conductor`` BSDF. A
  delta-position projector seen through a mirror cannot be reached by BSDF sampling, so the
  ``all_projectors`` integrator (:mod:`.integrator`) connects each screen point to each projector
  directly and through each mirror image, and traces those paths in this scene. So the mirrors'
  split of each image is found by Mitsuba's ray tracing, independently of the analytic unfolding.
* **Eye**: a ``perspective`` sensor (pinhole) or a ``thinlens`` (pupil) at the eye, looking at
  the screen centre (:class:`.eye.EyeCamera`).
* **Room**: optional ``constant`` emitter (ambient light, radiance ``ambient``).

Off-axis frusta
---------------
Every projector's image plane is parallel to the screen with a shifted frustum ``[l, r] x [b, t]``
(tangents at unit depth, :attr:`Projector.frustum`), while Mitsuba's ``projector`` has a
symmetric one. We keep the stock emitter and give it an affine ``to_world`` that *shears* (and
scales ``y``) its symmetric frustum onto the off-axis one::

    to_world = [[-1, 0, c_x, E_x], [0, s_y, c_y, E_y], [0, 0, 1, E_z]],
    c = centre of [l, r] x [b, t],   fov = 2 atan((r - l) / 2),   s_y = (t - b) n_x / ((r - l) n_y)

(``-1``: the projector looks along ``+z`` towards the viewers, so the audience's right is its left;
``s_y`` allows non-square pixels on the screen, 2 x 1.5 mm in the reference display). Depth
``z`` is unchanged, so pixel ``(i, j)`` lands exactly on :meth:`Projector.unfolded_point` (then
the mirrors, traced, fold it onto :meth:`Projector.pixel_to_screen`) and no resampling blurs the
image. The emitter's intensity then carries a spurious factor
``1 / (1 + c_x a + c_y b)`` (``a``, ``b``: the beam's slopes), which is linear across the image;
we pre-multiply each texel by it at the texel centre and set ``scale = E_z^2 / pi`` so the
irradiance on the screen equals the pixel value (up to ~1e-4 relative between texel centres).
Padding a wider symmetric frustum would instead resample the image off its grid.
"""

from __future__ import annotations

import math

import numpy as np

from .._params import number
from ..errors import LfsimError
from ._images import as_image_stack
from .diffuser import Diffuser, register as register_diffuser
from .eye import EyeCamera


def physical_frame(projector) -> np.ndarray:
    """``(4, 4)`` affine map from the projector's unfolded frame to where the hardware is: the
    identity, or the reflection across the mirror plane halfway between :attr:`position` and
    :attr:`physical_position` (a whole-screen projector folded by a side mirror)."""
    out = np.eye(4)
    (ux, _, _), (px, _, _) = projector.position, projector.physical_position
    if ux != px:
        out[0, 0], out[0, 3] = -1.0, ux + px             # x -> 2 x0 - x, x0 = (ux + px) / 2
    return out


def projector_emitter(projector, image: np.ndarray) -> dict:
    """Scene-dict entry of one projector emitter; ``image`` float32 ``(n_y, n_x, 3)``, linear
    irradiance on the (unfolded) screen plane (see the module docstring for the off-axis
    construction), placed at the physical position (:func:`physical_frame`)."""
    import mitsuba as mi

    ex, ey, ez = projector.position
    l, r, b, t = projector.frustum
    ny, nx = image.shape[:2]
    hx, hy, cx, cy = (r - l) / 2, (t - b) / 2, (l + r) / 2, (b + t) / 2
    sy = hy / (hx * ny / nx)
    unfolded = np.array([[-1.0, 0.0, cx, ex], [0.0, sy, cy, ey],
                         [0.0, 0.0, 1.0, ez], [0.0, 0.0, 0.0, 1.0]])
    to_world = mi.ScalarTransform4f((physical_frame(projector) @ unfolded).tolist())
    # slopes of each texel centre's beam, and the factor the shear puts into the intensity
    a = l + (np.arange(nx) + 0.5) * (r - l) / nx
    bb = t - (np.arange(ny) + 0.5) * (t - b) / ny
    k = 1.0 + cx * a[None, :] + cy * bb[:, None]
    tex = (image * k[..., None]).astype(np.float32)
    return {"type": "projector", "to_world": to_world, "fov": math.degrees(2 * math.atan(hx)),
            "fov_axis": "x", "scale": ez * ez / math.pi,
            "irradiance": {"type": "bitmap", "bitmap": mi.Bitmap(tex), "raw": True,
                           "filter_type": "bilinear", "wrap_mode": "clamp"}}


def mirror_shape(mirror) -> dict:
    """Scene-dict entry of a side mirror (:class:`.projectors.MirrorPlane`): a ``rectangle``
    whose normal points into the cabinet, with a perfect-mirror (``conductor``, ``none``) BSDF."""
    import mitsuba as mi

    (y0, y1), (z0, z1), n = mirror.y_range, mirror.z_range, mirror.normal[0]
    hy, hz, yc, zc = (y1 - y0) / 2, (z1 - z0) / 2, (y0 + y1) / 2, (z0 + z1) / 2
    # local x -> -+z, local y -> y, local z (the normal) -> n x: a proper rotation times a scale
    to_world = [[0.0, 0.0, n, mirror.x], [0.0, hy, 0.0, yc], [-n * hz, 0.0, 0.0, zc],
                [0.0, 0.0, 0.0, 1.0]]
    return {"type": "rectangle", "to_world": mi.ScalarTransform4f(to_world),
            "bsdf": {"type": "conductor", "material": "none"}}


def eye_sensor(camera: EyeCamera, screen_size: tuple[float, float], spp: int = 1) -> dict:
    """Scene-dict entry of the eye: ``perspective`` (pinhole) or ``thinlens`` (pupil)."""
    import mitsuba as mi

    w, h = camera.resolution
    sensor = {"type": "perspective", "fov": camera.fov_for(screen_size), "fov_axis": "x",
              "to_world": mi.ScalarTransform4f().look_at(origin=list(camera.position),
                                                         target=list(camera.target), up=[0, 1, 0]),
              "near_clip": 1e-3, "far_clip": 1e3,
              "sampler": {"type": "independent", "sample_count": spp},
              "film": {"type": "hdrfilm", "width": w, "height": h, "pixel_format": "rgb",
                       "rfilter": {"type": "box"}}}
    if not (isinstance(spp, int) and spp >= 1):
        raise LfsimError(f"spp must be an integer >= 1 (got {spp!r})")
    if camera.pupil_diameter > 0:
        sensor["type"] = "thinlens"
        sensor["aperture_radius"] = camera.pupil_diameter / 2
        sensor["focus_distance"] = float(np.linalg.norm(np.subtract(camera.target,
                                                                    camera.position)))
    return sensor


def build_scene(display, images, camera: EyeCamera, *, diffuser: Diffuser | None = None,
                ambient: float = 0.0, ambient_reflectance: float = 0.0,
                integrator: dict | None = None, spp: int = 1):
    """The Mitsuba scene of ``display`` showing ``images`` to the eye ``camera``.

    Parameters
    ----------
    display : Display
        Screen and projector row.
    images : array, (N, n_y, n_x[, C])
        One linear image per projector (see :func:`._images.as_image_stack`).
    camera : EyeCamera
        The eye.
    diffuser : Diffuser, optional
        The screen's lobe; default :meth:`Diffuser.for_display`.
    ambient : float
        Radiance of the room light (a ``constant`` emitter), 0 for a dark room.
    ambient_reflectance : float
        Diffuse reflectance of the screen's front, used by the ``all_projectors`` integrator.
    integrator : dict, optional
        Mitsuba integrator entry; default ``all_projectors`` (:mod:`.integrator`).
    spp : int
        Samples per pixel of the sensor's sampler.

    Returns
    -------
    mitsuba.Scene
        Needs a JIT RGB variant set (``lfsim.backend.mitsuba_variant()``).
    """
    import mitsuba as mi

    from .integrator import register as register_integrator

    if not mi.variant() or "rgb" not in mi.variant():
        raise LfsimError("the observer scene needs a Mitsuba RGB variant; call "
                         "mitsuba.set_variant(lfsim.backend.mitsuba_variant()) first")
    number(ambient, "observer scene: ambient", lo=0, unit="(radiance)")
    register_diffuser()
    register_integrator()
    stack = as_image_stack(images, display.projector_count)
    diffuser = diffuser or Diffuser.for_display(display)
    w, h = display.screen_size
    scene = {"type": "scene",
             "integrator": integrator or {
                 "type": "all_projectors", "ambient_reflectance": float(ambient_reflectance),
                 "mirrors": ", ".join(repr(m.x) for m in display.mirror_planes)},
             "eye": eye_sensor(camera, display.screen_size, spp),
             "screen": {"type": "rectangle",
                        "to_world": mi.ScalarTransform4f().scale([w / 2, h / 2, 1.0]),
                        "bsdf": diffuser.to_plugin_dict()}}
    for p, img in zip(display.projectors, stack):
        scene[f"projector_{p.index:03d}"] = projector_emitter(p, img)
    for side, mirror in zip(("left", "right"), display.mirror_planes):
        scene[f"mirror_{side}"] = mirror_shape(mirror)
    if ambient > 0:
        scene["room"] = {"type": "constant", "radiance": {"type": "rgb", "value": float(ambient)}}
    return mi.load_dict(scene)


def render_eye_view(scene, *, spp: int = 1, seed: int = 0, integrator=None,
                    per_sample: bool = False) -> np.ndarray:
    """Render the scene's eye with rays through pixel centres, averaged over ``spp`` samples.

    The film position is the pixel centre (no pixel jitter), so a pinhole eye with the
    ``all_projectors`` integrator is deterministic at 1 spp and matches the analytic predictor
    ray for ray; ``spp`` > 1 averages over the pupil (thin lens) and any random choice the
    integrator makes (``integrator``: default the scene's). Returns float32 ``(H, W, 3)`` linear
    radiance, or every sample, ``(H, W, spp, 3)``, with ``per_sample`` (for statistics).
    """
    w, h = scene.sensors()[0].film().crop_size()
    L = eye_radiance(scene, spp=spp, seed=seed, integrator=integrator)
    arr = np.stack([np.asarray(L.x), np.asarray(L.y), np.asarray(L.z)], axis=-1)
    arr = arr.reshape(h, w, spp, 3).astype(np.float32)
    return arr if per_sample else arr.mean(axis=2)


def eye_radiance(scene, *, spp: int = 1, seed: int = 0, integrator=None):
    """:func:`render_eye_view` left on the device: an evaluated ``Color3f``, one lane per
    (row, column, sample)."""
    import drjit as dr
    import mitsuba as mi

    integrator = integrator or scene.integrator()
    sensor = scene.sensors()[0]
    w, h = sensor.film().crop_size()
    n = w * h
    idx = dr.arange(mi.UInt32, n * spp)
    pix = idx // spp
    pos = mi.Point2f((mi.Float(pix % w) + 0.5) / w, (mi.Float(pix // w) + 0.5) / h)
    sampler = sensor.sampler().clone()
    sampler.seed(seed, n * spp)
    ray, weight = sensor.sample_ray(0.0, 0.5, pos, sampler.next_2d())
    L, valid, _, _ = _sample(integrator, scene, sampler, ray)
    L = mi.Color3f(L) * weight
    dr.eval(L)  # one kernel for all three channels (each np.asarray would launch its own)
    return L


def _sample(integrator, scene, sampler, ray):
    """``integrator.sample`` for Python and C++ integrators alike (4-tuple out)."""
    import mitsuba as mi

    res = integrator.sample(scene, sampler, ray, None, mi.Bool(True))
    return (*res, None) if len(res) == 3 else res
