"""Motion parallax of a horizontal-parallax-only display against pinhole geometry (SPEC §1, §2).

The experiment (``experiments/studies/parallax.toml``): small bright features (Gaussian blobs,
:func:`feature_volume`) at known depths ``z`` in [-0.3, 0.3] m, eyes moved horizontally and
vertically at one distance; each feature is located in every predicted view (:func:`locate`) and
its apparent position on the screen is fitted against the eye position.

Pinhole geometry (the reference, from the SPEC's frame alone)
-------------------------------------------------------------
A real point ``Q`` seen from an eye at ``C`` (``C_z > 0``, the screen at ``z = 0``) appears on the
screen where the line ``C -> Q`` crosses ``z = 0``::

    X(C) = C + (Q - C) C_z / (C_z - Q_z)        (x and y alike)

so at a fixed eye distance ``C_z`` the screen image moves, per metre the eye moves sideways or up,
by ``dX_x/dC_x = dX_y/dC_y = 1 - C_z/(C_z - Q_z) = -Q_z / (C_z - Q_z)``: against the eye for a
point in front of the screen, with it behind, not at all on the screen.

What the display shows (SPEC §2, Eq. 1 with ``h = 1``)
------------------------------------------------------
*Horizontally* (seen from above) the ray drawn by projector centre ``E`` at screen point ``P``
starts at ``O`` on the line ``E -> P``, so the volume point on it lies on that line; the eye at
``C`` sees at ``P`` the centre whose beam through ``P`` continues to ``C``, i.e. ``E``, ``P`` and
``C`` are collinear from above. Hence ``C``, ``P``, ``Q`` are collinear from above: the horizontal
screen position is the pinhole one, ``X_x(C)`` above, and the horizontal parallax must equal
``-Q_z / (C_z - Q_z)`` (in the limit of a dense projector row).

*Vertically* every Eq. 1 ray starts at ``O_y = V_y``, ``O_z = V_z``, whatever the projector and
the eye, and the screen spreads each beam over all heights. So ``Q`` is drawn at the height where
the line from ``(V_y, V_z)`` through ``(Q_y, Q_z)`` meets ``z = 0``::

    P_y = V_y + (Q_y - V_y) V_z / (V_z - Q_z)

for *every* eye. "No vertical parallax" means precisely: the screen height at which a feature
appears does not change when the eye moves (up, down or sideways), ``dP_y/dC_y = dP_y/dC_x = 0``,
where a real point would move by ``-Q_z / (C_z - Q_z)`` per metre; and it sits at the ``P_y``
above, the height seen from ``V``.

Measurement
-----------
Each predicted view (flat-normalised, in the projector images' units) is mapped pixel by pixel to
the screen point its ray meets; pixels brighter than :data:`THRESHOLD` of the view's peak form
connected blobs (``scipy.ndimage.label``) and each blob's brightness-weighted centroid in screen
metres is its position. Blobs are matched to features by the nearest screen position seen from
``V`` (identification only; the features are :data:`SEPARATION` apart, far more than any shift).
Per feature, ``X_x`` and ``X_y`` are fitted by least squares as ``a + b C_x + c C_y`` over the
eyes; the outputs compare ``b`` (horizontal) and ``c``, ``b`` of ``X_y`` (vertical) with the
geometry above.
"""

from __future__ import annotations

import numpy as np

from ..errors import LfsimError
from .metrics import register_metric

#: feature centres in display metres at the nominal placement (model centre at the origin,
#: longest side :data:`SCALE`): distinct x (identification), alternating heights, z in [-0.3, 0.3]
FEATURES = np.array([[-0.26, 0.10, 0.30], [-0.13, -0.10, -0.15], [0.00, 0.10, 0.00],
                     [0.13, -0.10, 0.15], [0.26, 0.10, -0.30]])
SEPARATION = 0.13
#: the feature volume: a cube of SHAPE voxels, SCALE metres on a side
SHAPE = (64, 64, 64)
SCALE = 0.8
#: blob standard deviation, voxels (12.5 mm at SCALE / 64)
SIGMA = 1.5
#: blob pixels: brighter than this fraction of the view's peak
THRESHOLD = 0.08


# -- the known-answer volume ------------------------------------------------------------------
def feature_volume(shape=SHAPE, scale: float = SCALE, sigma: float = SIGMA) -> np.ndarray:
    """The ``(z, y, x)`` uint8 volume: a Gaussian blob of peak 255 at each of :data:`FEATURES`
    (placed with its model centre at the origin, longest side ``scale`` m, unit spacing)."""
    idx = feature_index(shape, scale)
    zz, yy, xx = np.meshgrid(*(np.arange(n) + 0.5 for n in shape), indexing="ij")
    vol = np.zeros(shape)
    for x, y, z in idx:
        vol = np.maximum(vol, np.exp(-((xx - x) ** 2 + (yy - y) ** 2 + (zz - z) ** 2)
                                     / (2 * sigma ** 2)))
    return np.round(255 * vol).astype(np.uint8)


def feature_index(shape=SHAPE, scale: float = SCALE) -> np.ndarray:
    """:data:`FEATURES` in continuous voxel coordinates ``(x, y, z)`` (placement module frame)."""
    from ..display_model import Placement

    m = np.linalg.inv(Placement(scale=scale).index_to_display(shape))
    return FEATURES @ m[:3, :3].T + m[:3, 3]


def feature_positions(context) -> np.ndarray:
    """The features in display metres ``(K, 3)`` under the study's placement; the store must hold
    the feature volume (its shape is checked)."""
    from ..display_model import transform_points

    shape = tuple(context.store.layout.shape)
    if shape != SHAPE:
        raise LfsimError(f"the parallax/depth metrics need the feature volume "
                         f"(lfsim.study.metrics_parallax.feature_volume, shape {SHAPE}); the "
                         f"study's volume has shape {shape}")
    spacing = tuple(context.store.manifest["source"]["spacing_xyz"])
    m = context.placement.index_to_display(shape, spacing)
    return transform_points(m, feature_index(shape, SCALE))


# -- locating features in a view ----------------------------------------------------------------
def screen_points(camera, screen_size) -> np.ndarray:
    """Where each pixel centre's ray meets the screen plane ``z = 0``: ``(H, W, 2)`` metres
    (NaN for rays that do not reach it)."""
    d = camera.ray_directions(screen_size)
    c = np.asarray(camera.position)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(d[..., 2] < 0, -c[2] / d[..., 2], np.nan)
    return c[:2] + t[..., None] * d[..., :2]


def locate(view: np.ndarray, camera, screen_size, nominal: np.ndarray) -> np.ndarray:
    """Screen positions ``(K, 2)`` metres of the features in ``view`` ``(H, W, 3)``: the
    brightness-weighted centroid of each blob, matched to the nearest ``nominal`` ``(K, 2)``
    position; NaN where no blob is found."""
    from scipy import ndimage

    lum = np.nan_to_num(np.asarray(view, np.float64)).mean(axis=-1)
    xy = screen_points(camera, screen_size)
    ok = np.isfinite(xy).all(axis=-1)
    peak = lum[ok].max() if ok.any() else 0.0
    out = np.full((len(nominal), 2), np.nan)
    if not peak > 0:
        return out
    labels, n = ndimage.label((lum > THRESHOLD * peak) & ok)
    if n == 0:
        return out
    w = np.where(ok, lum, 0.0)
    mass = ndimage.sum(w, labels, np.arange(1, n + 1))
    cx = ndimage.sum(w * np.nan_to_num(xy[..., 0]), labels, np.arange(1, n + 1)) / mass
    cy = ndimage.sum(w * np.nan_to_num(xy[..., 1]), labels, np.arange(1, n + 1)) / mass
    blobs = np.stack([cx, cy], axis=-1)
    dist = np.linalg.norm(blobs[None, :, :] - nominal[:, None, :], axis=-1)
    for k in range(len(nominal)):
        j = int(np.argmin(dist[k]))
        if dist[k, j] < SEPARATION / 2:
            out[k] = blobs[j]
    return out


def nominal_positions(features: np.ndarray, v) -> np.ndarray:
    """Screen positions of ``features`` seen from ``v`` through a pinhole ``(K, 2)``: only to tell
    which blob is which."""
    v = np.asarray(v, np.float64)
    t = v[2] / (v[2] - features[:, 2])
    return v[:2] + (features[:, :2] - v[:2]) * t[:, None]


def measure(context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(features (K, 3), eye positions (n_obs, n_eye, 3), screen positions (n_obs, n_eye, K, 2))``
    of every eye of ``context``, computed once per task (``scratch``)."""
    if "features_on_screen" not in context.scratch:
        q = feature_positions(context)
        nominal = nominal_positions(q, context.display.observer)
        screen = context.display.screen_size
        n_obs, n_eye = context.shape
        pos = np.array([[c.position for c in row] for row in context.cameras])
        found = np.array([[locate(context.predicted[i, j], context.cameras[i][j], screen, nominal)
                           for j in range(n_eye)] for i in range(n_obs)])
        context.scratch["features_on_screen"] = (q, pos, found)
    return context.scratch["features_on_screen"]


# -- the parallax metric ------------------------------------------------------------------------
def pinhole_slope(q: np.ndarray, eye_z: float) -> np.ndarray:
    """``-Q_z / (C_z - Q_z)``: screen displacement per eye displacement of a real point (module
    doc), ``(K,)``."""
    return -q[:, 2] / (eye_z - q[:, 2])


def hpo_height(q: np.ndarray, v) -> np.ndarray:
    """``P_y = V_y + (Q_y - V_y) V_z / (V_z - Q_z)``: the screen height of each feature on an HPO
    display driven by Eq. 1 (module doc), ``(K,)`` metres."""
    v = np.asarray(v, np.float64)
    return v[1] + (q[:, 1] - v[1]) * v[2] / (v[2] - q[:, 2])


def _parallax(context) -> dict:
    q, pos, found = measure(context)
    eyes = pos.reshape(-1, 3)
    pts = found.reshape(len(eyes), len(q), 2)
    if np.ptp(eyes[:, 2]) > 1e-9:
        raise LfsimError("the parallax metric needs every eye at one distance z (a list or grid "
                         "of observers with one z)")
    design = np.column_stack([np.ones(len(eyes)), eyes[:, 0], eyes[:, 1]])
    if np.linalg.matrix_rank(design) < 3:
        raise LfsimError("the parallax metric needs eyes moved both horizontally and vertically "
                         "(at least three eye positions not on one line)")
    if not np.isfinite(pts).all():
        nan = float("nan")
        return {k: nan for k in OUTPUTS}
    fit_x = np.linalg.lstsq(design, pts[..., 0], rcond=None)[0]     # (3, K): a, b, c of X_x
    fit_y = np.linalg.lstsq(design, pts[..., 1], rcond=None)[0]     # (3, K): of X_y
    expect = pinhole_slope(q, float(eyes[0, 2]))
    off = np.abs(q[:, 2]) > 1e-6
    pred_y = hpo_height(q, context.display.observer)
    # the fitted height at the eyes' mean position (the intercept alone extrapolates to C = 0)
    mean_y = fit_y[0] + fit_y[1] * eyes[:, 0].mean() + fit_y[2] * eyes[:, 1].mean()
    return {"parallax_h_error": float(np.max(np.abs(fit_x[1, off] - expect[off])
                                             / np.abs(expect[off]))),
            "parallax_h_onscreen": float(np.max(np.abs(fit_x[1, ~off]), initial=0.0)),
            "parallax_h_slope_max": float(np.max(np.abs(fit_x[1]))),
            "parallax_v_ratio": float(np.max(np.abs(fit_y[1:])) / np.max(np.abs(expect))),
            "parallax_v_offset": float(np.max(np.abs(mean_y - pred_y)))}


def _found(context) -> dict:
    """How many of the features each eye's view shows (a located blob each), ``(n_obs, n_eye)``."""
    _, _, found = measure(context)
    return {"features_found": np.isfinite(found).all(axis=-1).sum(axis=-1).astype(float)}


OUTPUTS = ("parallax_h_error", "parallax_h_onscreen", "parallax_h_slope_max", "parallax_v_ratio",
           "parallax_v_offset")
register_metric("parallax", _parallax, outputs=OUTPUTS, per="config")
register_metric("features_found", _found)
