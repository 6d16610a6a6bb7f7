"""Display coverage: with all-white projector images, eyes at the virtual observer and across the
viewing zone see the whole screen lit, without stripes (analytic predictor).

*Lit*: the white view is at least a tenth of its peak over the screen (a gap between beams or
beyond the row's reach is ~0; the smooth fall-off towards the edges stays above half the peak). *Ripple*: the largest relative deviation of the white view from
that of the same row with 8x as many projectors at 1/8 of the spacing, divided by 8: the
continuous limit of the same row, with the same lobe, the same fall-off over the screen and the
same row ends, so only the discreteness of the projectors remains.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.observer import EyeCamera, predict_views
from lfsim.observer.ideal import screen_mask

DENSE = 8
EYE_RES = (320, 180)
#: (ripple bound at V, ripple bound anywhere in the zone); 1.2 x pitch gives ~1.2 % inside the
#: row, more near its ends (zone edges, and all of "small", whose pitch is 12 deg)
RIPPLE = {"holovizio72": (0.02, 0.10), "small": (0.10, 0.10)}


def _spacing(d: Display) -> float:
    return d.projector_spacing or 2 * d.projector_distance * math.tan(d.fov / 2) / d.projector_count


def white_views(d: Display, eyes, res=EYE_RES) -> np.ndarray:
    cams = [EyeCamera(tuple(e), resolution=res) for e in eyes]
    return predict_views(d, np.ones((d.projector_count, 2, 2, 3), np.float32), cams)[..., 1], cams


def coverage(d: Display, eyes, res=EYE_RES):
    """``[(lit fraction, ripple)]`` per eye."""
    dense = dataclasses.replace(d, projector_count=DENSE * d.projector_count,
                                projector_spacing=_spacing(d) / DENSE)
    views, cams = white_views(d, eyes, res)
    ref = white_views(dense, eyes, res)[0] / DENSE
    out = []
    for cam, w, r in zip(cams, views, ref):
        m = screen_mask(cam, d.screen_size)
        lit = float((w[m] >= 0.1 * w[m].max()).mean())
        ok = m & (r > 0)
        out.append((lit, float(np.abs(w[ok] / r[ok] - 1).max())))
    return out


def zone_eyes(d: Display) -> list[tuple[float, float, float]]:
    """V, five eyes across 90 % of the viewing zone at V's distance, three at 1.5 V_z."""
    v = d.observer
    eyes = [tuple(v)]
    for z in (v[2], 1.5 * v[2]):
        lo, hi = d.viewing_zone(z)
        eyes += [(x, v[1], z) for x in np.linspace(0.9 * lo, 0.9 * hi, 5 if z == v[2] else 3)]
    return eyes


@pytest.mark.parametrize("name", ["holovizio72", "small"])
def test_row_spans_the_full_fov_from_every_screen_point(name):
    d = Display.preset(name)
    x = d.projector_positions[:, 0]
    spacing, dist = np.diff(x), d.projector_distance
    reach = d.screen_width / 2 + dist * math.tan(d.fov / 2)
    assert np.allclose(spacing, spacing[0])
    assert x.max() + spacing[0] / 2 == pytest.approx(reach, abs=1e-4)    # cells span [-R, R]
    assert x.min() - spacing[0] / 2 == pytest.approx(-reach, abs=1e-4)
    # Phi covers the slope pitch d / D (1.2x, rounded in the preset)
    assert 2 * math.tan(d.phi / 2) / (spacing[0] / dist) == pytest.approx(1.2, abs=0.01)
    assert d.viewing_zone(d.observer_distance)[1] > abs(d.observer_x)      # V is in the zone


@pytest.mark.parametrize("name", ["holovizio72", "small"])
def test_whole_screen_lit_without_stripes(backend_name, name):
    d = Display.preset(name)
    res = coverage(d, zone_eyes(d))
    at_v, anywhere = RIPPLE[name]
    assert min(lit for lit, _ in res) >= 0.98, res
    assert res[0][1] <= at_v, res
    assert max(r for _, r in res) <= anywhere, res


def test_mirrors_fold_the_outer_projectors_once(backend_name):
    d = Display.preset("holovizio72")
    half = d.screen_width / 2
    for p in d.projectors:
        assert p.mirrored == (abs(p.position[0]) > half)
        assert abs(p.physical_position[0]) <= half + 1e-9                # all inside the cabinet


def test_the_old_layouts_fail_the_check(backend_name):
    """The check can fail: the seed-centred row leaves the edges dark, a 0.8 deg lobe on the
    small display's 12 deg pitch leaves stripes."""
    old = dataclasses.replace(Display.preset("holovizio72"), projector_spacing=None,
                              mirrors=False, projector_distance=0.8 / math.tan(math.radians(20)),
                              angular_accuracy_deg=0.8)
    lit, _ = coverage(old, [old.observer])[0]
    assert 0.55 < lit < 0.7                                 # 61 % (from V only the middle)
    small = dataclasses.replace(Display.preset("small"), angular_accuracy_deg=0.8)
    lit, ripple = coverage(small, [small.observer])[0]
    assert lit < 0.6 and ripple > 0.5


def test_viewing_zone():
    d = Display.preset("holovizio72")
    z0 = d.screen_width / (2 * math.tan(d.fov / 2))
    assert d.viewing_zone(z0) == pytest.approx((0.0, 0.0), abs=1e-12)
    lo, hi = d.viewing_zone(2.0)
    assert lo == -hi and hi == pytest.approx(2.0 * math.tan(math.radians(25)) - 0.8)
    lo, hi = d.viewing_zone(1.0)
    assert lo > hi                                          # too close: no eye sees it all
