"""Display coverage: with all-white projector images, eyes across the viewing zone see the whole
screen lit, without stripes (analytic predictor), and the virtual row gives every screen point the
full field of view.

*Lit*: the white view is at least a tenth of its peak over the screen (a gap between beams or
beyond the row's reach is ~0). *Ripple*: the largest relative deviation of the white view from
its continuous limit, written here from the SPEC's lobe (not from the code under test): centres
at a uniform slope pitch ``p`` sum a unit-area horizontal profile to ``1 / p``, so

    L_ref(X -> eye) = tau / p * v(b_out - b_in) * sec^4(theta_out),

with ``v`` the vertical Gaussian of FWHM 60 deg in slope units (``2 tan 30 deg``), ``b_in = X_y / D``
(centres at height 0, depth D), ``b_out`` the eye's vertical slope. It is measured where the eye's
horizontal slope from ``X`` lies at least two lobe widths inside ``+-tan(FOV/2)`` (beyond, the row
ends and the FOV cut-off take over: a fall-off, not a ripple).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.observer import EyeCamera, predict_views
from lfsim.observer.ideal import screen_mask

EYE_RES = (320, 180)


def white_views(d: Display, eyes, res=EYE_RES):
    cams = [EyeCamera(tuple(e), resolution=res) for e in eyes]
    return predict_views(d, np.ones((d.projector_count, 2, 2, 3), np.float32), cams)[..., 1], cams


def continuous_limit(d: Display, cam: EyeCamera, pitch: float, depth: float):
    """``(L_ref, inside)`` on the eye's pixels (see the module docstring); ``pitch`` and
    ``depth`` given by the test, the lobe written out here."""
    dirs = cam.ray_directions(d.screen_size)
    eye = np.asarray(cam.position)
    x = eye + dirs * (-eye[2] / dirs[..., 2])[..., None]
    out = eye - x
    a_out, b_out = out[..., 0] / out[..., 2], out[..., 1] / out[..., 2]
    sigma_v = 2 * math.tan(math.radians(30.0)) / (2 * math.sqrt(2 * math.log(2)))
    v = np.exp(-0.5 * ((b_out - x[..., 1] / depth) / sigma_v) ** 2) / (math.sqrt(2 * math.pi) * sigma_v)
    sec4 = (1 + a_out ** 2 + b_out ** 2) ** 2
    w_h = 2 * math.tan(math.radians(d.angular_accuracy_deg) / 2)
    inside = np.abs(a_out) <= math.tan(math.radians(d.fov_deg / 2)) - 2 * w_h
    return v * sec4 / pitch, inside & screen_mask(cam, d.screen_size)


def coverage(d: Display, eyes, pitch: float, depth: float, res=EYE_RES):
    """``[(lit fraction, ripple)]`` per eye."""
    views, cams = white_views(d, eyes, res)
    out = []
    for cam, w in zip(cams, views):
        m = screen_mask(cam, d.screen_size)
        lit = float((w[m] >= 0.1 * w[m].max()).mean())
        ref, inside = continuous_limit(d, cam, pitch, depth)
        out.append((lit, float(np.abs(w[inside] / ref[inside] - 1).max())))
    return out


def zone_eyes(d: Display) -> list[tuple[float, float, float]]:
    """V, five eyes across 90 % of the viewing zone at V's distance, three at 1.5 V_z, one high."""
    v = d.observer
    eyes = [tuple(v), (v[0], v[1] + 0.3, v[2])]
    for z in (v[2], 1.5 * v[2]):
        lo, hi = d.viewing_zone(z)
        eyes += [(x, v[1], z) for x in np.linspace(0.9 * lo, 0.9 * hi, 5 if z == v[2] else 3)]
    return eyes


SPLIT_PITCH = 1.6 / (72 * 0.8 / math.tan(math.radians(25.0)))     # W / (N D), D = W / (2 tan 25)


def test_virtual_row_gives_every_screen_point_the_full_fov():
    """Seen from any screen point, the centres that light it are N beams at the uniform pitch
    W / (N D) filling +-FOV/2 (each end within one pitch)."""
    d = Display.preset()
    t, dist, n = math.tan(math.radians(25.0)), d.projector_distance, d.projector_count
    centres = d.virtual_centres()
    e = np.array([c.position for c in centres])
    assert e[:, 0].min() == pytest.approx(-1.6 + 0.8 / n) and e[:, 0].max() == pytest.approx(1.6 - 0.8 / n)
    for x in np.linspace(-0.8, 0.8, 33):
        lit = np.array([c.screen_range[0] <= x <= c.screen_range[1] for c in centres])
        slopes = np.sort((x - e[lit, 0]) / dist)
        assert lit.sum() in (n, n + 1)                   # n + 1 where x sits on a range edge
        np.testing.assert_allclose(np.diff(slopes), SPLIT_PITCH, rtol=1e-9)
        # within one pitch of both ends of +-tan(FOV/2), never beyond
        assert slopes[0] <= -t + SPLIT_PITCH + 1e-9 and slopes[-1] >= t - SPLIT_PITCH - 1e-9
        assert slopes[0] >= -t - 1e-9 and slopes[-1] <= t + 1e-9


def test_seed_display_white_field_ripple_within_4_percent(backend_name):
    """Phi = 0.8 deg over the 0.742 deg virtual pitch: +-3.2 % from the lobe overlap (Poisson),
    measured <= 4 % from every eye across the viewing zone, no per-eye calibration."""
    d = Display.preset()
    assert d.angular_accuracy_deg == 0.8
    res = coverage(d, zone_eyes(d), SPLIT_PITCH, d.projector_distance)
    assert min(lit for lit, _ in res) >= 0.98, res
    assert max(r for _, r in res) <= 0.04, res
    assert max(r for _, r in res) >= 0.02, res           # the ripple is there, as predicted


def test_the_same_phi_on_the_unsplit_row_stripes(backend_name):
    """The check can fail: Phi = 0.8 deg on the unsplit row (pitch 1.117 deg) ripples by ~30 %,
    and that row's own Phi = 1.34 deg stays within the bound."""
    d = Display.preset("unsplit72")
    pitch = 0.066262 / 3.40
    narrow = dataclasses.replace(d, angular_accuracy_deg=0.8)
    (_, ripple), = coverage(narrow, [narrow.observer], pitch, 3.40)
    assert ripple > 0.2
    (lit, ripple), = coverage(d, [d.observer], pitch, 3.40)
    assert lit >= 0.98 and ripple <= 0.04


@pytest.mark.parametrize("n", [24, 36, 48, 72, 96, 144])
def test_designed_displays_are_lit_without_stripes(backend_name, n):
    d = Display.design(n)
    pitch = 1.6 / (n * 0.8 / math.tan(math.radians(25.0)))
    (lit, ripple), = coverage(d, [d.observer], pitch, d.projector_distance, res=(160, 90))
    assert lit >= 0.98 and ripple <= 0.04, (n, lit, ripple)


def test_small_display_is_lit(backend_name):
    d = Display.preset("small")
    views, cams = white_views(d, zone_eyes(d))
    for cam, w in zip(cams, views):
        m = screen_mask(cam, d.screen_size)
        assert (w[m] >= 0.1 * w[m].max()).mean() >= 0.98


def test_the_old_centre_fov_row_leaves_the_edges_dark(backend_name):
    """The lit check can fail: a whole-screen row spanning the FOV from the screen centre only."""
    old = dataclasses.replace(Display.preset("unsplit72"), projector_spacing=None,
                              mirrors=False, projector_distance=0.8 / math.tan(math.radians(20)),
                              angular_accuracy_deg=0.8)
    views, cams = white_views(old, [old.observer])
    m = screen_mask(cams[0], old.screen_size)
    lit = (views[0][m] >= 0.1 * views[0][m].max()).mean()
    assert 0.55 < lit < 0.7                                 # 61 % (from V only the middle)


def test_viewing_zone():
    d = Display.preset("holovizio72")
    z0 = d.screen_width / (2 * math.tan(d.fov / 2))
    assert d.viewing_zone(z0) == pytest.approx((0.0, 0.0), abs=1e-12)
    lo, hi = d.viewing_zone(2.0)
    assert lo == -hi and hi == pytest.approx(2.0 * math.tan(math.radians(25)) - 0.8)
    lo, hi = d.viewing_zone(1.0)
    assert lo > hi                                          # too close: no eye sees it all
