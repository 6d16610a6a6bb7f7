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
eyes (:func:`fit_parallax`); the outputs compare ``b`` (horizontal) and ``c``, ``b`` of ``X_y``
(vertical) with the geometry above. The metric ``features_found`` (per eye) also stores every
located position (``screen_x_fK``, ``screen_y_fK``), from which the report's section
(:func:`parallax_section`) plots displacement against eye displacement beside the pinhole lines.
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


def fit_parallax(eyes: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares ``X = a + b C_x + c C_y`` per feature: ``(fit_x, fit_y)``, each ``(3, K)``
    rows ``a, b, c``, for the screen x and y of ``pts`` ``(n_eyes, K, 2)`` seen from ``eyes``
    ``(n_eyes, 3)`` (all at one distance, moved both ways)."""
    if np.ptp(eyes[:, 2]) > 1e-9:
        raise LfsimError("the parallax metric needs every eye at one distance z (a list or grid "
                         "of observers with one z)")
    design = np.column_stack([np.ones(len(eyes)), eyes[:, 0], eyes[:, 1]])
    if np.linalg.matrix_rank(design) < 3:
        raise LfsimError("the parallax metric needs eyes moved both horizontally and vertically "
                         "(at least three eye positions not on one line)")
    return (np.linalg.lstsq(design, pts[..., 0], rcond=None)[0],
            np.linalg.lstsq(design, pts[..., 1], rcond=None)[0])


def _parallax(context) -> dict:
    q, pos, found = measure(context)
    eyes = pos.reshape(-1, 3)
    pts = found.reshape(len(eyes), len(q), 2)
    if not np.isfinite(pts).all():
        fit_parallax(eyes, np.zeros_like(pts))              # the eyes' errors first
        return {k: float("nan") for k in OUTPUTS}
    fit_x, fit_y = fit_parallax(eyes, pts)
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
    """Per eye: how many features its view shows (a located blob each) and where, on the screen
    (``screen_x_fK``, ``screen_y_fK``, metres; NaN where not found)."""
    _, _, found = measure(context)
    out = {"features_found": np.isfinite(found).all(axis=-1).sum(axis=-1).astype(float)}
    for k in range(len(FEATURES)):
        out[f"screen_x_f{k}"] = found[:, :, k, 0]
        out[f"screen_y_f{k}"] = found[:, :, k, 1]
    return out


OUTPUTS = ("parallax_h_error", "parallax_h_onscreen", "parallax_h_slope_max", "parallax_v_ratio",
           "parallax_v_offset")
register_metric("parallax", _parallax, outputs=OUTPUTS, per="config")
register_metric("features_found", _found, outputs=("features_found",) + tuple(
    f"screen_{a}_f{k}" for k in range(len(FEATURES)) for a in "xy"))


# -- the report's section: apparent displacement against eye displacement ----------------------
def study_features(study, config: dict) -> np.ndarray:
    """The features in display metres ``(K, 3)`` under ``config``'s placement (from the study,
    without a worker's context)."""
    from ..display_model import transform_points

    shape, spacing = study.volume_shape()
    placement = study.placement_for(config, study.display_for(config), shape, spacing)
    return transform_points(placement.index_to_display(shape, spacing), feature_index(shape))


def parallax_section(ds, study, plot_dir):
    """Per configuration (four at most): the screen displacement of each feature against the
    eye's horizontal and vertical displacement, pinhole geometry drawn beside it, and a sentence
    per feature (:func:`.report.register_section`)."""
    if "parallax_h_error" not in ds or "screen_x_f0" not in ds or study is None:
        return None
    from . import plots

    dims = plots.config_dims(ds)
    figs, sentences = [], []
    for c, (config, label) in enumerate(zip(study.configurations()[:4], plots.config_labels(ds))):
        sel = ds.isel(dict(zip(dims, np.unravel_index(c, [ds.sizes[d] for d in dims]))))
        eyes = np.stack([sel[f"eye_{a}"].values.ravel() for a in "xyz"], axis=-1)
        pts = np.stack([np.stack([sel[f"screen_{a}_f{k}"].values.ravel() for a in "xy"], -1)
                        for k in range(len(FEATURES))], axis=1)
        if not np.isfinite(pts).all():
            continue
        q = study_features(study, config)
        fit_x, fit_y = fit_parallax(eyes, pts)
        slope = pinhole_slope(q, float(eyes[0, 2]))
        caption = (f"{label}: apparent displacement of each feature on the screen against the "
                   "eye's displacement (dots: located in the predicted views; lines: pinhole "
                   "geometry -Q_z / (C_z - Q_z); vertically an HPO display shows none).")
        figs.append((_parallax_figure(eyes, pts, q, slope, label, plot_dir, c, plots), caption))
        for k in range(len(q)):
            sentences.append(
                f"{label}: feature at z = {q[k, 2]:+.2f} m moves {fit_x[1, k]:+.4f} m per metre "
                f"of horizontal eye travel (pinhole {slope[k]:+.4f}) and {fit_y[2, k]:+.4f} m per "
                f"metre of vertical travel (a real point: {slope[k]:+.4f}; Eq. 1: 0).")
    return figs, sentences


def _parallax_figure(eyes, pts, q, slope, label, plot_dir, c, plots) -> str:
    plt = plots.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0), layout="constrained")
    centre = eyes.mean(axis=0)
    for ax_, a, moved in ((axes[0], 0, "horizontal"), (axes[1], 1, "vertical")):
        other = 1 - a
        on_line = np.abs(eyes[:, other] - np.median(eyes[:, other])) < 1e-9
        shift = eyes[on_line, a] - centre[a]
        span = np.array([shift.min(), shift.max()])
        for k in range(len(q)):
            seen = pts[on_line, k, a]
            dots, = ax_.plot(shift, seen - seen.mean(), "o", ms=4,
                             label=f"z = {q[k, 2]:+.2f} m")
            ax_.plot(span, slope[k] * span, "--" if a else "-", lw=1, color=dots.get_color())
        ax_.set_xlabel(f"{moved} eye displacement (m)")
        ax_.set_ylabel(f"screen {'xy'[a]} displacement (m)")
        ax_.set_title("horizontal: measured (dots), pinhole (lines)" if a == 0 else
                      "vertical: measured (dots, flat: HPO), pinhole (dashed)")
        ax_.grid(alpha=0.3)
    axes[0].legend(fontsize="small")
    fig.suptitle(f"Motion parallax, {label}")
    return plots.save(fig, plot_dir, f"parallax_{c}")


def _register_section() -> None:
    from .report import register_section

    register_section(parallax_section, variables=("screen_x_f*", "screen_y_f*"))


_register_section()
