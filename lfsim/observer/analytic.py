"""The analytic observer: the Mitsuba model evaluated directly in plain Dr.Jit (no Mitsuba).

For every eye pixel: the pixel's ray meets the screen at ``X``; every centre of projection ``E'``
seen from the screen (:meth:`.Display.virtual_centres`: a projector directly, or its mirror image
through the side mirrors) that lights ``X`` and whose beam through ``X`` can reach the eye
contributes

    L += img_k(i, j) * lobe(X - E', eye - X)          (lobe: :func:`.diffuser.lobe`)

where ``k`` is the centre's physical projector and ``(i, j)`` the continuous pixel coordinates of
``X``'s unfolded point ``x_u = sign * X_x + shift`` in that projector's image
(:class:`.projectors.VirtualCentre`, :meth:`.Projector.screen_to_pixel`), read with bilinear
filtering, edges clamped, as Mitsuba's ``bitmap`` texture does. A centre lights ``X`` only inside
its ``screen_range`` (the projector's frustum, folded). Because the horizontal lobe is narrow,
only a few centres contribute: the beam slope ``a_E = (X_x - E'_x) / (X_z - E'_z)`` falls
monotonically along the (sorted) virtual row, so a binary search finds the first centre within
``Diffuser.horizontal_reach`` of the eye's slope ``a_eye = (eye_x - X_x) / (eye_z - X_z)``, and the
loop stops at the last one (exact for a box profile, < 1e-9 of the peak for a Gaussian). The
screen emits only within the display's FOV (:class:`.diffuser.Diffuser`). Rays missing the screen
see the ambient radiance; screen points add ``ambient_reflectance * ambient``.

All eyes of a batch are evaluated in one kernel (lanes: eye, then row, then column).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..camera import pixel_directions
from ..errors import LfsimError
from ._images import as_image_stack
from .diffuser import Diffuser, lobe
from .eye import EyeCamera


@dataclass(frozen=True)
class ProjectorImages:
    """Projector images uploaded once for repeated predictions (see :func:`prepare_images`).

    Attributes: ``texels`` (flat Dr.Jit Float, ``(N, n_y, n_x, 3)`` order) and ``shape``.
    """

    texels: object
    shape: tuple[int, int, int, int]

    def __repr__(self) -> str:
        n, ny, nx, _ = self.shape
        return f"ProjectorImages({n} x {nx}x{ny} RGB)"

    @classmethod
    def of(cls, images) -> "ProjectorImages":
        """From a :class:`~lfsim.renderer.DeviceImages` (one image per projector, in order):
        its RGB interleaved on the device (alpha dropped; no read-back, no upload)."""
        import drjit as dr
        from ..backend import module_of
        m = module_of(images.rgba[0])
        texels = dr.ravel(m.Array3f(*images.rgba[:3]), order="F")
        return cls(texels=texels, shape=(images.count, images.height, images.width, 3))

    def numpy(self) -> np.ndarray:
        """The images read back, ``(N, n_y, n_x, 3)`` float32."""
        return np.asarray(self.texels, np.float32).reshape(self.shape)

    def white(self) -> "ProjectorImages":
        """All-ones images of the same shape, made on the device (the flat-field prediction of
        :func:`~.quality.perceived_views`; nothing is uploaded)."""
        import drjit as dr
        texels = dr.full(type(self.texels), 1.0, dr.width(self.texels))
        dr.eval(texels)
        return ProjectorImages(texels=texels, shape=self.shape)


def prepare_images(images, display, module=None) -> ProjectorImages:
    """Validate and upload ``images`` (N, n_y, n_x[, C]) once; pass the result to
    :func:`predict_views` instead of the array to skip the upload (~0.4 s for 72 x 800x600)."""
    if module is None:
        from .. import backend
        module = backend.array_module()
    stack = as_image_stack(images, display.projector_count)
    return ProjectorImages(texels=module.Float(stack.ravel()), shape=stack.shape)


def predict_views(display, images, cameras: Sequence[EyeCamera], **kwargs) -> np.ndarray:
    """What each pinhole eye in ``cameras`` sees, ``(K, H, W, 3)`` float32 linear radiance.

    :func:`predict_radiance` read back to NumPy; the same parameters.
    """
    cams = list(cameras)
    L = predict_radiance(display, images, cams, **kwargs)
    (W, H) = cams[0].resolution
    out = np.stack([np.asarray(L.x), np.asarray(L.y), np.asarray(L.z)], axis=-1)
    return out.reshape(len(cams), H, W, 3).astype(np.float32)


def predict_radiance(display, images, cameras: Sequence[EyeCamera], *,
                     diffuser: Diffuser | None = None, ambient: float = 0.0,
                     ambient_reflectance: float = 0.0, module=None):
    """What each pinhole eye sees, left on the device: an evaluated Dr.Jit ``Array3f`` with one
    lane per (eye, row, column), eyes outermost — for callers that keep working on the device.

    Parameters
    ----------
    display : Display
        Screen and projector row.
    images : array, (N, n_y, n_x[, C]), or ProjectorImages
        One linear image per projector (irradiance on the screen), or :func:`prepare_images`.
    cameras : sequence of EyeCamera
        Pinhole eyes, all of the same resolution.
    diffuser : Diffuser, optional
        Default :meth:`Diffuser.for_display`.
    ambient, ambient_reflectance : float
        Room light radiance and the screen's diffuse reflectance (as in :func:`.scene.build_scene`).
    module : module, optional
        Dr.Jit array namespace; default :func:`lfsim.backend.array_module`.
    """
    import drjit as dr

    if module is None:
        from .. import backend
        module = backend.array_module()
    m = module
    cams = list(cameras)
    if not cams:
        raise LfsimError("predict_views needs at least one EyeCamera")
    if len({c.resolution for c in cams}) != 1:
        raise LfsimError("all eye cameras of one batch must share a resolution; split the batch")
    if any(c.pupil_diameter > 0 for c in cams):
        raise LfsimError("the analytic predictor models a pinhole eye; set pupil_diameter = 0 "
                         "or render with Mitsuba (render_eye_view)")
    diffuser = diffuser or Diffuser.for_display(display)
    if not isinstance(images, ProjectorImages):
        images = prepare_images(images, display, m)
    elif images.shape[0] != display.projector_count:
        raise LfsimError(f"prepared images are for {images.shape[0]} projectors, the display has "
                         f"{display.projector_count}")
    _, ny, nx, _ = images.shape
    (W, H), (sw, sh) = cams[0].resolution, display.screen_size

    # ---- per-eye constants: position, (right, up, forward), tangent of half the fov -----------
    per_eye = np.array([[*c.position, *np.concatenate(c.basis()),
                         math.tan(math.radians(c.fov_for(display.screen_size)) / 2)]
                        for c in cams], dtype=np.float32)                       # (K, 13)
    eyes = m.Float(per_eye.ravel())
    tex = images.texels

    # ---- the virtual row: centre E', its projector, unfolding and lit screen interval -------
    row = _centre_table(display)
    n_c = row.shape[0]
    ex, ey, ez = (m.Float(row[:, c]) for c in range(3))
    proj_of = m.UInt32(row[:, 3].astype(np.uint32))
    sign, shift, lit_lo, lit_hi, u0, du = (m.Float(row[:, c]) for c in range(4, 10))
    a_row = (0.0 - row[:, 0]) / (0.0 - row[:, 2])
    monotone = bool(np.all(np.diff(a_row) < 0)) if n_c > 1 else True

    # ---- lane -> (eye, pixel) -> ray -> screen point X ------------------------------------
    lane = dr.arange(m.UInt32, len(cams) * W * H)
    k_eye = lane // (W * H)
    rest = lane - k_eye * (W * H)
    py = rest // W
    px = rest - py * W
    g = [dr.gather(m.Float, eyes, k_eye * 13 + c) for c in range(13)]
    o = m.Array3f(g[0], g[1], g[2])
    basis = tuple(m.Array3f(*g[3 + 3 * a:6 + 3 * a]) for a in range(3))     # right, up, forward
    tx = g[12]
    d = pixel_directions(m.Float(px), m.Float(py), (W, H), (tx, tx * (H / W)), basis)
    t = -o.z / d.z
    x = o + d * t
    on = (d.z < 0) & (dr.abs(x.x) <= sw / 2) & (dr.abs(x.y) <= sh / 2)
    to_eye = o - x

    # ---- the image row of X (the same for every projector) ------------------------------
    fj = dr.clip((sh / 2 - x.y) * (ny / sh) - 0.5, -0.5, ny - 0.5)
    j0f = dr.floor(fj)
    wj = fj - j0f
    j0 = m.UInt32(dr.maximum(j0f, 0.0))
    j1 = m.UInt32(dr.minimum(j0f + 1.0, ny - 1.0))

    # ---- the contributing centres: binary search on the beam slope -----------------------
    reach = float(diffuser.horizontal_reach)
    a_eye = to_eye.x / to_eye.z

    def slope(c):
        return (x.x - dr.gather(m.Float, ex, c)) / (x.z - dr.gather(m.Float, ez, c))

    lo = dr.zeros(m.UInt32, dr.width(lane))
    if monotone and n_c > 1:
        hi = dr.full(m.UInt32, n_c, dr.width(lane))

        def search(lo, hi):
            mid = (lo + hi) // 2
            right = slope(dr.minimum(mid, n_c - 1)) <= a_eye + reach
            return dr.select(right, lo, mid + 1), dr.select(right, mid, hi)

        lo, hi = dr.while_loop((lo, hi), lambda lo, hi: lo < hi, search, label="find_projector")

    # ---- sum over centres: X's unfolded point in the centre's projector image --------------
    def texel(k, i, j):
        return dr.gather(m.Array3f, tex, (k * ny + j) * nx + i)

    def body(c, L):
        e = m.Array3f(dr.gather(m.Float, ex, c), dr.gather(m.Float, ey, c), dr.gather(m.Float, ez, c))
        k = dr.gather(m.UInt32, proj_of, c)
        xu = dr.gather(m.Float, sign, c) * x.x + dr.gather(m.Float, shift, c)
        fi = dr.clip((xu - dr.gather(m.Float, u0, c)) * nx / dr.gather(m.Float, du, c) - 0.5,
                     -0.5, nx - 0.5)
        i0f = dr.floor(fi)
        wi = fi - i0f
        i0 = m.UInt32(dr.maximum(i0f, 0.0))
        i1 = m.UInt32(dr.minimum(i0f + 1.0, nx - 1.0))
        lit = (x.x >= dr.gather(m.Float, lit_lo, c)) & (x.x <= dr.gather(m.Float, lit_hi, c))
        col = dr.lerp(dr.lerp(texel(k, i0, j0), texel(k, i1, j0), wi),
                      dr.lerp(texel(k, i0, j1), texel(k, i1, j1), wi), wj)
        return c + 1, L + dr.select(lit, col * lobe(diffuser, x - e, to_eye), 0.0)

    def more(c, L):
        inside = on & (c < n_c)
        if monotone:
            inside &= slope(dr.minimum(c, n_c - 1)) >= a_eye - reach
        return inside

    _, L = dr.while_loop((lo, m.Array3f(0.0)), more, body, label="sum_projectors")

    # ---- room light ---------------------------------------------------------------------
    if ambient > 0:
        L = dr.select(on, L + ambient_reflectance * ambient, m.Array3f(ambient))
    dr.eval(L)
    return L


def predict_view(display, images, camera: EyeCamera, **kwargs) -> np.ndarray:
    """One eye: :func:`predict_views` for ``[camera]``, ``(H, W, 3)``."""
    return predict_views(display, images, [camera], **kwargs)[0]


def _centre_table(display) -> np.ndarray:
    """The virtual row as a float32 table ``(n, 10)``: ``E'`` (3), projector index, sign, shift,
    lit screen interval (2), and the projector's unfolded image range ``u0``, ``u1 - u0``."""
    rows = []
    for c in display.virtual_centres():
        u0, u1 = display.projectors[c.projector].image_range
        rows.append([*c.position, c.projector, c.sign, c.shift, *c.screen_range, u0, u1 - u0])
    return np.array(rows, dtype=np.float64).astype(np.float32)


def reference_pixel(display, images, eye, screen_point, diffuser: Diffuser | None = None):
    """Slow NumPy reference of one screen point seen from ``eye`` (both (3,) m): RGB (3,).

    For every projector and every reflection count ``m`` in -3..3, folds the screen point back
    into the projector's unfolded image (``x_u = s X_x + m W``) and, where it lands inside the
    image, adds that pixel's light from the mirrored centre ``E' = s (C_x - m W)``; bilinear
    lookups and the lobe written out by hand.
    """
    diffuser = diffuser or Diffuser.for_display(display)
    stack = as_image_stack(images, display.projector_count).astype(np.float64)
    eye, xp = np.asarray(eye, float), np.asarray(screen_point, float)
    # slope widths from the FWHM in degrees, written out (not Diffuser.widths)
    w_h = 2.0 * math.tan(diffuser.horizontal_fwhm_deg * math.pi / 360.0)
    w_v = 2.0 * math.tan(diffuser.vertical_fwhm_deg * math.pi / 360.0)
    out, w = np.zeros(3), display.screen_width
    reflections = range(-3, 4) if display.split else (0,)
    d_out = eye - xp
    if diffuser.fov_deg is not None and abs(d_out[0] / d_out[2]) > math.tan(
            math.radians(diffuser.fov_deg) / 2):
        return out
    for (p, img), m in ((pi, m) for pi in zip(display.projectors, stack) for m in reflections):
        s = 1.0 - 2.0 * (m % 2)
        (u0, u1), xu = p.image_range, s * xp[0] + m * w
        if not u0 <= xu <= u1:
            continue
        ny, nx = img.shape[:2]
        fi = np.clip((xu - u0) * nx / (u1 - u0) - 0.5, -0.5, nx - 0.5)
        fj = np.clip((display.screen_height / 2 - xp[1]) * ny / display.screen_height - 0.5, -0.5, ny - 0.5)
        i0, j0 = int(np.floor(fi)), int(np.floor(fj))
        a, b = fi - i0, fj - j0
        col = ((1 - a) * (1 - b) * _clamped(img, i0, j0) + a * (1 - b) * _clamped(img, i0 + 1, j0)
               + (1 - a) * b * _clamped(img, i0, j0 + 1) + a * b * _clamped(img, i0 + 1, j0 + 1))
        e = np.array(p.position, float)
        e[0] = s * (e[0] - m * w)
        d_in = xp - e
        da = d_out[0] / d_out[2] - d_in[0] / d_in[2]
        db = d_out[1] / d_out[2] - d_in[1] / d_in[2]
        prof = _profile_np(da, w_h, diffuser.profile) * _profile_np(db, w_v, diffuser.profile)
        sec2 = 1 + (d_out[0] ** 2 + d_out[1] ** 2) / d_out[2] ** 2
        out += col * diffuser.transmittance * prof * sec2 ** 2
    return out


def _clamped(img, i, j):
    """Texel ``(i, j)`` of ``img`` (n_y, n_x, C), indices clamped to the image (edge texels)."""
    ny, nx = img.shape[:2]
    return img[min(max(j, 0), ny - 1), min(max(i, 0), nx - 1)]


def _profile_np(delta, width, profile):
    if profile == "box":
        return (abs(delta) <= width / 2) / width
    sigma = width / (2 * math.sqrt(2 * math.log(2)))
    return math.exp(-0.5 * (delta / sigma) ** 2) / (math.sqrt(2 * math.pi) * sigma)
