"""Viewing-zone maps: grid order, values, zone and ppd against hand values (constant fake views);
the virtual observer's distance scores best on a real light field; JSON and plot outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer.zones import ZoneMap, plot_zone_map, viewing_zone_map

from .test_perceived_quality import ci_case  # noqa: F401  (the shared, session-scoped case)

XS, ZS = (-0.3, 0.0, 0.3), (0.9, 1.5, 2.4)


@pytest.fixture(scope="module")
def zone(ci_case):  # noqa: F811
    display, images, lf = ci_case
    return viewing_zone_map(display, images, lf.renderer, XS, ZS, resolution=(48, 27),
                            fov_deg=70.0)


def _fake_views(monkeypatch, error_of):
    """Replace the predictor and the ideal views by constant images: ideal 1, predicted
    ``1 + error_of(x, z)``; the PSNR of each eye is then ``-20 log10(error)`` (range 1), by hand."""
    import lfsim.observer.zones as zones

    def seen(display, images, cams, **kw):
        return np.stack([np.full(c.resolution[::-1] + (3,), 1.0 + error_of(c.position[0],
                                                                           c.position[2]))
                         for c in cams])

    def ideal(renderer, cams, screen_size):
        return [np.ones(c.resolution[::-1] + (3,)) for c in cams]
    monkeypatch.setattr(zones, "perceived_views", seen)
    monkeypatch.setattr(zones, "_ideal_views_grouped", ideal)


def test_grid_order_values_and_zone_against_hand_values(small, monkeypatch):
    """Entry (i, j) is the eye (x[j], V_y, z[i]); `lit` is |x| + W/2 <= z tan(FOV/2)."""
    err = lambda x, z: 0.01 * (1 + 10 * (x + 1) + z)            # noqa: E731  distinct per eye
    _fake_views(monkeypatch, err)
    xs, zs = (-0.3, 0.0, 0.1, 0.3), (0.9, 2.0, 2.4)
    zone = viewing_zone_map(small, np.zeros((8, 2, 2, 3)), None, xs, zs, resolution=(48, 27),
                            fov_deg=60.0, with_flip=True)
    want = np.array([[-20 * np.log10(err(x, z)) for x in xs] for z in zs])
    np.testing.assert_allclose(zone.psnr, want, rtol=1e-12)
    assert zone.height == small.observer_height
    half = np.tan(np.radians(small.fov_deg) / 2)
    lit = np.array([[abs(x) + small.screen_width / 2 <= z * half for x in xs] for z in zs])
    assert lit.any() and not lit.all()
    np.testing.assert_array_equal(zone.lit, lit)
    # FLIP ran at the eyes' pixels per degree: 48 px over 60 deg
    want_ppd = 24 / np.tan(np.radians(30)) * np.pi / 180
    np.testing.assert_allclose(zone.settings["flip_ppd"], want_ppd, rtol=1e-12)
    assert zone.settings["resolution"] == [48, 27] and "48x27 px eyes" in repr(zone)
    # the smallest error, hence the best PSNR, is at x = -0.3, z = 0.9: outside the zone, so
    # "best" is the best eye inside it
    assert not lit[0, 0]
    inside = [(x, z) for i, z in enumerate(zs) for j, x in enumerate(xs) if lit[i, j]]
    assert zone.best("psnr") == min(inside, key=lambda p: err(*p))


def test_best_is_none_when_no_eye_is_inside():
    z = ZoneMap(np.array([0.0, 1.0]), np.array([2.0]), 0.0, np.array([[10.0, 20.0]]),
                np.array([[0.5, 0.4]]), None, (0.0, 0.0, 2.0), lit=np.array([[False, False]]))
    assert z.best("ssim") is None and z.to_dict()["best_ssim"] is None


def test_figure_draws_the_zone_edges(small, monkeypatch):
    from lfsim.observer.zones import zone_figure

    _fake_views(monkeypatch, lambda x, z: 0.01)
    zone = viewing_zone_map(small, np.zeros((8, 2, 2, 3)), None, (-0.3, 0.3), (1.5, 2.5),
                            resolution=(48, 27), fov_deg=60.0)
    ax = zone_figure(zone).axes[0]
    edges = [line for line in ax.lines if line.get_gid() == "zone_edge"]
    assert len(edges) == 2
    left, right = (np.column_stack([e.get_ydata(), e.get_xdata()]) for e in edges)
    half = np.tan(np.radians(small.fov_deg) / 2)
    # on the drawn edges x = -+(z tan(FOV/2) - W/2), by hand
    np.testing.assert_allclose(left[:, 1], -(left[:, 0] * half - small.screen_width / 2))
    np.testing.assert_allclose(right[:, 1], right[:, 0] * half - small.screen_width / 2)
    assert "48x27 px" in ax.get_title()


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
    assert d["settings"]["resolution"] == [48, 27] and np.shape(d["inside_zone"]) == (3, 3)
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
