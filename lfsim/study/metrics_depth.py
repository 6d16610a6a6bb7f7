"""Depth compression: the depth a pair of eyes perceives on the display against Eq. 1's curve.

The experiment (``experiments/studies/depth.toml``): the features of
:mod:`.metrics_parallax` (true depths ``Q_z`` in [-0.3, 0.3] m), binocular observers (IPD 63 mm)
at distances other than ``V_z``, ``h`` swept over {0, 0.25, 0.5, 0.75, 1}. Each feature is located
in the left and the right predicted view (:func:`.metrics_parallax.locate`: the same feature in
both is the match), and its perceived position is where the two lines of sight cross.

The analytic curve (SPEC §2, Eq. 1), seen from above
----------------------------------------------------
Take a dense row of centres of projection. An eye at ``C`` sees at screen point ``P`` the centre
``E`` whose beam through ``P`` continues to ``C`` (``E``, ``P``, ``C`` collinear), and that centre
draws ``P`` with the ray from ``O`` through ``P``, where by Eq. 1 (``Q = P``)::

    O_x = (1 - h) V_x + h L(V_z),      O_z = V_z,

``L(V_z)`` being where the line ``E -> P`` (the line ``C -> P``) crosses ``z = V_z``:
``L(V_z) = P_x + (C_x - P_x) V_z / C_z``. The feature ``Q`` is seen at ``P`` when it lies on that
ray: ``Q_x = P_x + (O_x - P_x) Q_z / V_z``. With ``a = Q_z / V_z`` and ``c = Q_z / C_z`` this is
linear in ``P_x``::

    P_x (1 - a (1 - h) - h c) = Q_x - a (1 - h) V_x - h c C_x.

Divide by ``k = 1 - (1 - h) Q_z / V_z`` and multiply by ``C_z``: ``P_x (C_z - Z') = X' C_z - Z' C_x``
with ::

    Z' = h Q_z V_z / (V_z - (1 - h) Q_z),     X' = (Q_x V_z - (1 - h) Q_z V_x) / (V_z - (1 - h) Q_z),

which is exactly where an eye at ``C`` sees a *real* point ``(X', Z')`` through a pinhole. So every
eye, at any distance and lateral position, sees one and the same point: the display shows ``Q``
moved to depth ``Z'`` (and across to ``X'``), and two eyes triangulate it there. ``h = 1`` gives
``Z' = Q_z`` (true depth), ``h = 0`` gives ``Z' = 0`` (everything on the screen plane), and
between them depth is compressed: ``Z' / Q_z = h V_z / (V_z - (1 - h) Q_z)`` is above ``h`` in
front of the screen (``Q_z > 0``) and below it behind, so the far side is flattened more. The
curve does not depend on the eye distance: observers away from ``V_z`` must see it too.

Triangulation
-------------
Left and right eyes at ``C_L``, ``C_R`` see a feature at screen points ``P_L``, ``P_R``; from
above, the lines ``C_L -> P_L`` and ``C_R -> P_R`` meet at the perceived point (``z`` of the
crossing, :func:`triangulate`). Outputs per observer: ``depth_error``, the largest
``|Z_measured - Z'|`` over the features as a fraction of the true depth range ``max |Q_z|``;
``perceived_depth_f0`` ... and ``true_depth_f0`` ... (one per feature, metres) for the report's
plot against the curve (:func:`depth_section`, registered with :func:`.report.register_section`).
``features_found`` (:mod:`.metrics_parallax`, per eye) says whether every feature was located.
"""

from __future__ import annotations

import numpy as np

from ..errors import LfsimError
from . import metrics_parallax as mp
from .metrics import register_metric


def compressed_depth(q_z, h: float, v_z: float) -> np.ndarray:
    """``Z' = h Q_z V_z / (V_z - (1 - h) Q_z)``: the depth Eq. 1 shows a point at depth ``Q_z``
    (metres, arrays broadcast) with multi-view factor ``h`` for virtual observer distance ``V_z``
    (module docstring)."""
    q_z = np.asarray(q_z, np.float64)
    return h * q_z * v_z / (v_z - (1 - h) * q_z)


def triangulate(c_l, p_l, c_r, p_r) -> np.ndarray:
    """Depth ``z`` (m) where, seen from above, the line from eye ``c_l`` (x, z) through screen
    point ``p_l`` (x on ``z = 0``) crosses the one from ``c_r`` through ``p_r``; arrays broadcast
    (``c_*`` ``(..., 2)`` as (x, z), ``p_*`` ``(...)``). NaN for parallel lines."""
    c_l, c_r = np.asarray(c_l, np.float64), np.asarray(c_r, np.float64)
    # line: x(z) = p + (c_x - p) z / c_z; equal x: p_l + s_l z = p_r + s_r z
    s_l = (c_l[..., 0] - p_l) / c_l[..., 1]
    s_r = (c_r[..., 0] - p_r) / c_r[..., 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (p_r - p_l) / (s_l - s_r)
    return np.where(np.isfinite(z), z, np.nan)


def _depth(context) -> dict:
    q, pos, found = mp.measure(context)
    if pos.shape[1] != 2:
        raise LfsimError("the depth metric needs binocular observers (observers.binocular = true)")
    xz = pos[:, :, None, :][..., [0, 2]]                                   # (n_obs, 2, 1, 2)
    z = triangulate(xz[:, 0], found[:, 0, :, 0], xz[:, 1], found[:, 1, :, 0])  # (n_obs, K)
    expect = compressed_depth(q[:, 2], context.display.h, context.display.observer[2])
    err = np.max(np.abs(z - expect[None, :]), axis=1) / np.max(np.abs(q[:, 2]))
    out = {"depth_error": err}
    for k in range(len(mp.FEATURES)):
        out[f"perceived_depth_f{k}"] = z[:, k]
        out[f"true_depth_f{k}"] = np.full(len(z), q[k, 2])
    return out


K = len(mp.FEATURES)
OUTPUTS = (("depth_error",) + tuple(f"perceived_depth_f{k}" for k in range(K))
           + tuple(f"true_depth_f{k}" for k in range(K)))
register_metric("depth", _depth, outputs=OUTPUTS, per="observer")


# -- the report's section: perceived against true depth, with the curve -------------------------
def depth_section(ds, study, plot_dir):
    """The report's plot of perceived against true depth per configuration, the analytic curve of
    each beside its points, and a sentence per configuration (:func:`.report.register_section`)."""
    if "perceived_depth_f0" not in ds or study is None:
        return None
    from . import plots

    dims = plots.config_dims(ds)
    labels = plots.config_labels(ds)
    def flat(name):               # (configs, observers): eyes are not a dimension of these
        return ds[name].transpose(*dims, "observer").values.reshape(len(labels), -1)
    z_true = np.stack([flat(f"true_depth_f{k}") for k in range(K)], axis=-1)
    z_seen = np.stack([flat(f"perceived_depth_f{k}") for k in range(K)], axis=-1)
    plt = plots.pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.6))
    sentences = []
    for c, (config, label) in enumerate(zip(study.configurations(), labels)):
        display = study.display_for(config)
        v_z = float(display.observer[2])
        grid = np.linspace(np.nanmin(z_true) * 1.1, np.nanmax(z_true) * 1.1, 101)
        line, = ax.plot(grid, compressed_depth(grid, display.h, v_z), lw=1.2,
                        label=f"h = {display.h:g}: Eq. 1 curve")
        ax.plot(z_true[c].ravel(), z_seen[c].ravel(), "o", color=line.get_color(), ms=4)
        curve = compressed_depth(z_true[c], display.h, v_z)
        dev = np.nanmax(np.abs(z_seen[c] - curve)) / np.nanmax(np.abs(z_true[c]))
        deep, near = np.nanargmax(z_true[c][0]), np.nanargmin(z_true[c][0])
        sentences.append(
            f"{label} (h = {display.h:g}, V_z = {v_z:g} m): the feature at "
            f"{z_true[c][0, deep]:+.3g} m is seen at {np.nanmean(z_seen[c][:, deep]):+.3g} m "
            f"(curve {curve[0, deep]:+.3g} m), the one at {z_true[c][0, near]:+.3g} m at "
            f"{np.nanmean(z_seen[c][:, near]):+.3g} m (curve {curve[0, near]:+.3g} m); largest "
            f"deviation from the curve {100 * dev:.1f} % of the depth range over "
            f"{z_seen.shape[1]} observers.")
    ax.plot([], [], "o", color="grey", label="triangulated from the predicted views")
    ax.set_xlabel("true depth Q_z (m)")
    ax.set_ylabel("perceived depth (m)")
    ax.set_title("Depth compression: perceived against true depth")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    stem = plots.save(fig, plot_dir, "depth_compression")
    caption = ("Perceived depth (binocular triangulation of the predicted views, dots) against "
               "true depth, and Z' = h Q_z V_z / (V_z - (1 - h) Q_z) from Eq. 1 (lines), per h.")
    return [(stem, caption)], sentences


def _register_section() -> None:
    from .report import register_section

    register_section(depth_section, variables=("perceived_depth_f*", "true_depth_f*"))


_register_section()
