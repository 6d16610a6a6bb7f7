"""Why a predicted view differs from the ideal one: its error split into four parts that add up.

The chain
---------
For one pinhole eye at ``C`` and its pixel whose ray meets the screen at ``X`` (z = 0), four images,
each a step closer to what the display shows (all ``(H, W, 3)``, premultiplied linear RGB in the
units of the projector images, 0 where the ray misses the screen):

``ideal`` (I)
    The volume along the eye's own ray (:func:`.ideal.ideal_views`): true perspective.
``geometric`` (G)
    What a *perfect* display with the same ``h`` and ``V`` shows: an infinitely dense projector row
    and a point-like screen lobe, so the eye sees at ``X`` exactly the one (continuous, virtual)
    centre of projection ``E*`` on the row where its ray through ``X`` continues, and that centre
    draws ``X`` with the Eq. 1 ray ``O(E*, X) -> X`` (SPEC §2). Seen from above, ``E*``, ``X`` and
    ``C`` are collinear, so ``O_x = (1 - h) V_x + h x_C(V_z)`` with ``x_C(V_z)`` where the eye's
    ray (continued) crosses ``z = V_z``: wherever ``E*`` sits on that line, ``O`` is the same, so G
    depends on the display only through ``h`` and ``V``. ``O_y = V_y``, ``O_z = V_z``. With
    ``h = 1`` and the eye at ``V``'s height and distance, ``O = C`` and G = I. The ray is rendered
    with the eye's pinhole footprint (level of detail as in I), started at the distance of the eye
    from ``X`` so that the footprint grows alike along both rays.
``spatial`` (S)
    G with the display's sampling of space: the volume is seen only at the projector pixel centres
    ``P_ij`` (the ``n_x x n_y`` grid of the projector images; on a split layout the grid of the
    ``W`` wide image about ``E*``, as a virtual centre's) through the display's ``s(z)``
    level of detail (:func:`~lfsim.display_model.lightfield.display_footprint`, SPEC §1), and read
    at ``X`` with the bilinear lookup of the analytic predictor (edges clamped). The four pixels
    around ``X`` are drawn by ``E*(X)``, each with its own Eq. 1 ray ``O(E*, P_ij) -> P_ij``: S is
    the predicted view of a display with infinitely many projectors and a lobe narrowed to a line,
    exactly (the limit of ``sum_E img_E lobe_E / sum_E lobe_E``).
``predicted`` (P)
    The predicted view in image units (:func:`.quality.perceived_views`, flat-field normalised,
    or any such array passed in).

``E*`` sits on the row's depth: ``z = -D`` on a line, on the circle of radius ``D`` on an arc
(``D = Display.projector_distance``; side mirrors keep the virtual row where it is). Only S
depends on it, and only through the origins of rays near ``X``.

The parts
---------
Pixels on the screen are *unlit* where the eye's white view (all-ones projector images) is below
:data:`.quality.DARK` of its peak, the rule by which ``perceived_views`` shows them black; the rest
are *lit*. With the total error ``e = P - I``:

* ``coverage``  ``d_cov = e`` on unlit pixels (no projector reaches the eye there; the display
  shows nothing of the ideal content) and off the screen (0 unless ``predicted`` has light there),
* ``geometric`` ``d_geo = G - I`` on lit pixels (Eq. 1's perspective against the eye's: ``h``,
  and the vertical parallax a horizontal-parallax-only display lacks),
* ``spatial``   ``d_spa = S - G`` on lit pixels (projector pixels and ``s(z)`` blur),
* ``angular``   ``d_ang = P - S`` on lit pixels (finitely many views: crosstalk between
  neighbouring views through the lobe, ghost copies, the ripple the flat field leaves),

zero elsewhere, so ``e = d_cov + d_geo + d_spa + d_ang`` at every pixel, exactly. The number of a
part is its *share* of the mean squared error, ``share_k = mean(e . d_k)`` (mean over pixels and
colour channels), with the map ``(H, W)`` of ``e . d_k / 3`` per pixel: the shares sum to
``MSE = mean(|e|^2)`` and the maps to the squared-error map, exactly (up to rounding). A share is
negative where a part cancels another (e.g. blur hiding a geometric offset); each part's own mean
square ``mean(|d_k|^2)`` (``mse``) is reported beside it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..errors import LfsimError
from .eye import EyeCamera

#: the parts, in the order of the chain; their shares sum to the MSE
PARTS = ("geometric", "spatial", "angular", "coverage")


@dataclass
class ErrorBreakdown:
    """The error of one eye's predicted view, split (see the module docstring).

    images : ``{"ideal", "geometric", "spatial", "predicted"}`` -> (H, W, 3) float64.
    lit, unlit : (H, W) bool, screen pixels the white view reaches / does not reach.
    diffs : part -> (H, W, 3) signed difference ``d_k``. maps : part -> (H, W) share map.
    share : part -> share of the MSE. mse : part -> mean square of ``d_k``. total_mse : MSE.
    data_range : the ideal view's peak (PSNR reference).
    """

    camera: EyeCamera
    images: dict
    lit: np.ndarray
    unlit: np.ndarray
    diffs: dict
    maps: dict = field(repr=False)
    share: dict = field(default_factory=dict)
    mse: dict = field(default_factory=dict)
    total_mse: float = 0.0
    data_range: float = 1.0

    @property
    def psnr(self) -> float:
        """PSNR (dB) of the predicted view against the ideal one, over the whole image."""
        if self.total_mse == 0:
            return math.inf
        return 10.0 * math.log10(self.data_range ** 2 / self.total_mse)

    def fractions(self) -> dict:
        """Each part's share divided by the MSE (they sum to 1)."""
        return {k: (v / self.total_mse if self.total_mse > 0 else 0.0)
                for k, v in self.share.items()}

    def summary(self) -> dict:
        """JSON-able numbers: total MSE and PSNR, and per part share, fraction and own MSE."""
        frac = self.fractions()
        return {"eye": list(self.camera.position), "total_mse": self.total_mse,
                "psnr_db": self.psnr, "lit_fraction": float(self.lit.mean()),
                "unlit_fraction": float(self.unlit.mean()),
                "parts": {k: {"share": self.share[k], "fraction": frac[k], "mse": self.mse[k]}
                          for k in PARTS}}

    def __repr__(self) -> str:
        frac = self.fractions()
        parts = ", ".join(f"{k} {100 * frac[k]:.1f} %" for k in PARTS)
        x, y, z = self.camera.position
        return (f"ErrorBreakdown(eye ({x:g}, {y:g}, {z:g}) m: MSE {self.total_mse:.3g} "
                f"({self.psnr:.2f} dB) = {parts})")


# -- geometry: eye pixels, continuous centres, Eq. 1 origins --------------------------------------
def screen_points(camera: EyeCamera, screen_size) -> tuple[np.ndarray, np.ndarray]:
    """``X`` (H, W, 3): where each eye pixel's ray meets z = 0, and the (H, W) screen mask."""
    from .ideal import screen_mask

    d = camera.ray_directions(screen_size)
    o = np.asarray(camera.position)
    mask = screen_mask(camera, screen_size)
    with np.errstate(divide="ignore", invalid="ignore"):
        x = o + d * (-o[2] / d[..., 2])[..., None]
    x = np.where(mask[..., None], x, 0.0)                   # off-screen rays: any finite point
    x[..., 2] = 0.0
    return x, mask


def continuous_centres(display, eye, x) -> np.ndarray:
    """``E*`` (..., 3): the point of the (virtual) projector row where the eye's ray through the
    screen points ``x`` (..., 3) continues, seen from above (``y = 0``, unused by Eq. 1)."""
    eye, x = np.asarray(eye, float), np.asarray(x, float)
    ux, uz = x[..., 0] - eye[0], x[..., 2] - eye[2]         # direction of the ray, (x, z)
    D = float(display.projector_distance)
    if display.layout == "arc":                             # |x + s u| = D, s > 0 (behind)
        a = ux ** 2 + uz ** 2
        b = 2 * (x[..., 0] * ux + x[..., 2] * uz)
        c = x[..., 0] ** 2 + x[..., 2] ** 2 - D ** 2
        s = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    else:                                                   # the line z = -D
        s = (-D - x[..., 2]) / uz
    return np.stack([x[..., 0] + s * ux, np.zeros_like(s), x[..., 2] + s * uz], axis=-1)


def _eq1(display, e, p) -> tuple[np.ndarray, np.ndarray]:
    from ..display_model.rays import eq1_ray
    return eq1_ray(e, p, display.observer, display.h)


# -- rendering custom rays with the light field's volume renderer ----------------------------------
def _render(renderer, origin, direction, footprint, views, width, max_frames) -> np.ndarray:
    """RGB (M, 3) of rays (M, 3) through ``renderer`` (converged), lanes as given."""
    from ..renderer.rays import Rays

    m = renderer.module
    o = m.Array3f(*(m.Float(np.ascontiguousarray(origin[:, a], np.float32)) for a in range(3)))
    d = m.Array3f(*(m.Float(np.ascontiguousarray(direction[:, a], np.float32)) for a in range(3)))
    frames = renderer.converge(Rays(o, d, footprint, width=width), views, max_frames=max_frames)
    rgba = frames[-1].output.image(width, len(origin) // width)
    return np.asarray(rgba, np.float64).reshape(-1, 4)[:, :3]


def geometric_views(renderer, display, cameras: Sequence[EyeCamera], *,
                    max_frames: int = 100) -> np.ndarray:
    """G, ``(K, H, W, 3)``: the perfect display's view of each eye (module docstring); eyes of
    one resolution and FOV, rendered as one batch."""
    from ..renderer.octree.cut import View

    cams = _one_batch(cameras, display)
    (W, H) = cams[0].resolution
    starts, dirs, masks = [], [], []
    for cam in cams:
        eye = np.asarray(cam.position)
        x, mask = screen_points(cam, display.screen_size)
        _, v = _eq1(display, continuous_centres(display, eye, x), x)
        starts.append(x - v * np.linalg.norm(eye - x, axis=-1, keepdims=True))  # same line,
        dirs.append(v)                                                         # eye's distance
        masks.append(mask)
    fp = cams[0].resolved(display.screen_size).footprint             # the ideal view's footprint
    rgb = _render(renderer, np.reshape(starts, (-1, 3)), np.reshape(dirs, (-1, 3)), fp,
                  [View(fp, c.position) for c in cams], W, max_frames).reshape(len(cams), H, W, 3)
    return np.where(np.asarray(masks)[..., None], rgb, 0.0)


def spatial_views(renderer, display, cameras: Sequence[EyeCamera], resolution: tuple[int, int],
                  *, max_frames: int = 100) -> np.ndarray:
    """S, ``(K, H, W, 3)``: the perfect display sampled at projector pixels ``resolution``
    ``(n_x, n_y)`` through ``s(z)`` (module docstring), all eyes as one batch."""
    from ..display_model.lightfield import display_footprint
    from ..renderer.octree.cut import View

    cams = _one_batch(cameras, display)
    (W, H) = cams[0].resolution
    rays = [_spatial_rays(display, c, resolution) for c in cams]
    fp = display_footprint(display)
    o = np.concatenate([r[0].reshape(-1, 3) for r in rays])
    v = np.concatenate([r[1].reshape(-1, 3) for r in rays])
    rgb = _render(renderer, o, v, fp, [View(fp)], W, max_frames).reshape(len(cams), 4, H, W, 3)
    out = [sum(wk[..., None] * rgb[k, c] for c, wk in enumerate(r[2])) for k, r in enumerate(rays)]
    return np.where(np.asarray([r[3] for r in rays])[..., None], np.asarray(out), 0.0)


def _spatial_rays(display, camera, resolution):
    """Eq. 1 rays ``(O, v)`` (4, H, W, 3) of the four projector pixels around each eye pixel's
    ``X``, drawn by ``E*(X)``; their bilinear weights (4 x (H, W)) and the screen mask."""
    (nx, ny), (sw, sh) = resolution, display.screen_size
    x, mask = screen_points(camera, display.screen_size)
    e = continuous_centres(display, camera.position, x)
    # the analytic predictor's lookup: continuous pixel coordinates, edges clamped. The pixel
    # grid starts at the screen's left edge (whole-screen images) or, on a split layout, W/2
    # left of the centre drawing X (a virtual centre's image is the W wide window about it)
    split = getattr(display, "split", False)
    u0 = e[..., 0] - sw / 2 if split else np.full(x.shape[:-1], -sw / 2)
    fi = np.clip((x[..., 0] - u0) * (nx / sw) - 0.5, -0.5, nx - 0.5)
    fj = np.clip((sh / 2 - x[..., 1]) * (ny / sh) - 0.5, -0.5, ny - 0.5)
    i0f, j0f = np.floor(fi), np.floor(fj)
    wi, wj = fi - i0f, fj - j0f
    cols = [np.maximum(i0f, 0), np.minimum(i0f + 1, nx - 1)]
    rows = [np.maximum(j0f, 0), np.minimum(j0f + 1, ny - 1)]
    corners = [(a, b) for b in (0, 1) for a in (0, 1)]
    p = np.stack([np.stack([u0 + (cols[a] + 0.5) * (sw / nx),
                            sh / 2 - (rows[b] + 0.5) * (sh / ny), np.zeros_like(fi)], -1)
                  for a, b in corners])                                # (4, H, W, 3)
    o, v = _eq1(display, e[None], p)
    weights = [(1 - wi) * (1 - wj), wi * (1 - wj), (1 - wi) * wj, wi * wj]   # corner order
    return o, v, weights, mask


def _one_batch(cameras, display) -> list[EyeCamera]:
    cams = list(cameras)
    fovs = [c.fov_for(display.screen_size) for c in cams]
    if not cams or len({c.resolution for c in cams}) != 1 or max(fovs) - min(fovs) > 1e-9:
        raise LfsimError("the eyes of one breakdown must share resolution and fov_x_deg; give "
                         "fov_x_deg explicitly or split the batch")
    return cams


# -- the breakdown --------------------------------------------------------------------------------
def error_breakdown(renderer, display, images, cameras: Sequence[EyeCamera], *,
                    predicted=None, diffuser=None, max_frames: int = 100) -> list[ErrorBreakdown]:
    """Split each eye's predicted-view error into geometric, spatial, angular and coverage parts.

    Parameters
    ----------
    renderer : VolumeRenderer
        The light field's renderer (``LightFieldRenderer.renderer``: store, transfer function,
        placement); it renders the ideal, geometric and spatial views.
    display : Display
        The display the light field was rendered for (``h``, ``V``, screen, row).
    images : array, (N, n_y, n_x, 3 or 4)
        The projector images (premultiplied RGBA over black or RGB); their ``n_x x n_y`` is the
        spatial sampling.
    cameras : sequence of EyeCamera
        Pinhole eyes of one resolution and horizontal FOV (as :func:`.ideal.ideal_views`).
    predicted : array, (K, H, W, 3), optional
        The predicted views in image units; default :func:`.quality.perceived_views` (analytic).
    diffuser : Diffuser, optional
        For the predicted and the white view (default :meth:`Diffuser.for_display`).

    Returns
    -------
    list of ErrorBreakdown, one per camera.
    """
    from .analytic import predict_views
    from .ideal import ideal_views
    from .quality import DARK, perceived_views

    cams = list(cameras)
    imgs = np.asarray(images)
    if imgs.ndim != 4 or imgs.shape[-1] not in (3, 4) or imgs.shape[0] != display.projector_count:
        raise LfsimError(f"images must be ({display.projector_count}, n_y, n_x, 3 or 4) projector "
                         f"images of this display (got shape {imgs.shape})")
    rgb = imgs[..., :3]
    ideal = ideal_views(renderer, cams, display.screen_size, max_frames=max_frames)
    if predicted is None:
        predicted = perceived_views(display, rgb, cams, diffuser=diffuser)
    predicted = np.asarray(predicted, np.float64)
    if predicted.shape != ideal.shape:
        raise LfsimError(f"predicted views must be {ideal.shape} (got {predicted.shape})")
    geometric = geometric_views(renderer, display, cams, max_frames=max_frames)
    spatial = spatial_views(renderer, display, cams, (imgs.shape[2], imgs.shape[1]),
                            max_frames=max_frames)
    white = predict_views(display, np.ones((imgs.shape[0], 2, 2, 3), np.float32), cams,
                          diffuser=diffuser)[..., 1]
    out = []
    for k, cam in enumerate(cams):
        _, mask = screen_points(cam, display.screen_size)
        lit = mask & (white[k] > DARK * max(float(white[k].max()), 1e-30))
        chain = {"ideal": ideal[k].astype(np.float64), "geometric": geometric[k],
                 "spatial": spatial[k], "predicted": predicted[k]}
        out.append(split(cam, chain, lit, mask & ~lit))
    return out


def split(camera: EyeCamera, chain: dict, lit: np.ndarray, unlit: np.ndarray) -> ErrorBreakdown:
    """The telescoping split of ``chain`` (the four images) over ``lit`` / ``unlit`` pixels."""
    I, G, S, P = (np.asarray(chain[k], np.float64)
                  for k in ("ideal", "geometric", "spatial", "predicted"))
    L, U = lit[..., None], ~lit[..., None]          # off-screen error (if any) counts as coverage
    e = P - I
    diffs = {"geometric": np.where(L, G - I, 0.0), "spatial": np.where(L, S - G, 0.0),
             "angular": np.where(L, P - S, 0.0), "coverage": np.where(U, e, 0.0)}
    maps = {k: (e * d).mean(axis=-1) for k, d in diffs.items()}
    return ErrorBreakdown(camera=camera, images=dict(chain), lit=lit, unlit=unlit, diffs=diffs,
                          maps=maps, share={k: float(v.mean()) for k, v in maps.items()},
                          mse={k: float((d * d).mean()) for k, d in diffs.items()},
                          total_mse=float((e * e).mean()),
                          data_range=max(float(I.max()), 1e-12))
