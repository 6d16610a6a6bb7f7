"""Viewing-zone maps: grid shape and order, the virtual observer's distance scores best, JSON
and plot outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer import EyeCamera
from lfsim.observer.ideal import ideal_views, screen_mask
from lfsim.observer.quality import compare_views, perceived_views
from lfsim.observer.zones import ZoneMap, plot_zone_map, viewing_zone_map

from .test_perceived_quality import ci_case  # noqa: F401  (the shared, session-scoped case)

XS, ZS = (-0.3, 0.0, 0.3), (0.9, 1.5, 2.4)


@pytest.fixture(scope="module")
def zone(ci_case):  # noqa: F811
    display, images, lf = ci_case
    return viewing_zone_map(display, images, lf.renderer, XS, ZS, resolution=(48, 27),
                            fov_deg=70.0)


@pytest.mark.slow
def test_shape_order_and_values(ci_case, zone):  # noqa: F811
    display, images, lf = ci_case
    assert zone.psnr.shape == zone.ssim.shape == (len(ZS), len(XS)) and zone.flip is None
    assert np.all(np.isfinite(zone.psnr)) and np.all((zone.ssim > 0) & (zone.ssim <= 1))
    assert zone.height == display.observer_height
    # entry (i, j) is the eye (x[j], V_y, z[i]): recompute one off-centre entry directly
    cam = EyeCamera((XS[2], display.observer_height, ZS[0]), resolution=(48, 27), fov_deg=70.0)
    m = compare_views(perceived_views(display, images, [cam])[0],
                      ideal_views(lf.renderer, [cam], display.screen_size)[0],
                      mask=screen_mask(cam, display.screen_size), with_flip=False)
    assert zone.psnr[0, 2] == pytest.approx(m["psnr"], abs=1e-3)
    assert zone.ssim[0, 2] == pytest.approx(m["ssim"], abs=1e-5)


@pytest.mark.slow
def test_virtual_observer_distance_scores_best(zone):
    """h = 1 is exact for eyes at V's height and distance: in every column the row z = V_z wins,
    and V itself is within a hair of the best eye of the whole map."""
    row = ZS.index(1.5)
    assert np.all(np.argmax(zone.ssim, axis=0) == row), zone.ssim
    assert np.all(np.argmax(zone.psnr, axis=0) == row), zone.psnr
    v = zone.ssim[row, XS.index(0.0)]
    assert v >= zone.ssim.max() - 0.005
    assert v > zone.ssim[0].max() + 0.02                  # nearer eyes see the depth distortion
    assert zone.best("ssim")[1] == 1.5


@pytest.mark.slow
def test_json_and_plot(zone, tmp_path):
    d = json.loads(zone.write_json(tmp_path / "zone.json").read_text())
    assert d["x"] == list(XS) and d["z"] == list(ZS)
    assert np.allclose(d["ssim"], zone.ssim) and d["flip"] is None
    assert d["best_ssim"]["z"] == 1.5 and d["settings"]["fov_deg"] == 70.0
    png = plot_zone_map(zone, tmp_path / "zone.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    assert "3 x 3 eyes" in repr(zone)


def test_rejects_empty_grids_and_bad_eyes(small):
    with pytest.raises(LfsimError, match="at least one"):
        viewing_zone_map(small, np.zeros((8, 2, 2, 3)), None, [], [1.0])
    with pytest.raises(LfsimError, match="behind the screen"):
        viewing_zone_map(small, np.zeros((8, 2, 2, 3)), None, [0.0], [-1.0])


def test_best_picks_min_for_flip():
    z = ZoneMap(np.array([0.0, 1.0]), np.array([2.0]), 0.0, np.array([[10.0, 20.0]]),
                np.array([[0.5, 0.4]]), np.array([[0.3, 0.1]]), (0.0, 0.0, 2.0))
    assert z.best("psnr") == (1.0, 2.0) and z.best("ssim") == (0.0, 2.0)
    assert z.best("flip") == (1.0, 2.0)
