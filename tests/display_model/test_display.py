"""Display configuration: presets, TOML loading, validation messages, repr."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from lfsim.display_model import Display, available_presets
from lfsim.errors import LfsimError


def test_holovizio_preset_is_the_seed_display():
    d = Display.preset("holovizio72")
    assert (d.projector_count, d.projector_resolution) == (72, (800, 600))
    assert (d.screen_width, d.screen_height) == (1.60, 0.90)
    assert (d.fov_deg, d.pixel_size) == (50.0, 0.0015)
    assert d.angular_accuracy_deg == 0.8                           # the seed's Phi, derived
    assert d.split and d.mirrors and d.layout == "line"
    # D = W / (2 tan 25 deg), written out: the on-axis lens covers the display's FOV
    assert d.projector_distance == pytest.approx(0.8 / math.tan(math.radians(25.0)), rel=1e-12)
    assert d.projector_distance == pytest.approx(1.7156, abs=1e-4)
    assert d.observer_distance > 0 and 0 <= d.h <= 1
    assert d.projector_count * 800 * 600 == 34_560_000           # SPEC §1: ~35 MPixel
    assert Display.preset() == d                                   # the default preset


def test_unsplit_preset_keeps_the_old_layout():
    d = Display.preset("unsplit72")
    assert not d.split and d.mirrors and d.angular_accuracy_deg == 1.34
    assert d.projector_distance == 3.40 and d.projector_spacing == 0.066262
    assert len(d.virtual_centres()) == 72                          # one centre per projector


def test_phi_rule_from_the_ripple_formula():
    """Phi for a pitch: the Poisson ripple 2 exp(-2 pi^2 sigma^2 / p^2) written here from the
    lobe's FWHM (degrees -> slope by hand) stays <= 4 %, and one step (0.1 deg) less does not."""
    from lfsim.display_model.display import angular_accuracy_for_pitch
    for n in (24, 36, 48, 72, 96, 144):
        p = 1.6 / (n * 0.8 / math.tan(math.radians(25.0)))         # W / (N D)
        phi = angular_accuracy_for_pitch(p)
        assert _ripple(phi, p) <= 0.04 < _ripple(phi - 0.1, p), (n, phi)
    assert angular_accuracy_for_pitch(1.6 / (72 * 1.7156)) == 0.8


def _ripple(phi_deg, p):
    sigma = 2 * math.tan(math.radians(phi_deg) / 2) / 2.354820045     # FWHM -> sigma, slope units
    return 2 * math.exp(-2 * math.pi ** 2 * sigma ** 2 / p ** 2)


@pytest.mark.parametrize("n", [24, 36, 48, 72, 96, 144])
def test_design_sweep_needs_only_the_count(n, tmp_path):
    d = Display.design(n)
    w, dist = d.screen_width, d.projector_distance
    assert d.split and d.projector_count == n
    x = d.projector_positions[:, 0]
    np.testing.assert_allclose(np.diff(x), w / n)                   # spans the screen width
    assert x[0] == pytest.approx(-w / 2 + w / (2 * n))
    assert d.virtual_pitch == pytest.approx(w / (n * dist), rel=1e-9)
    assert len(d.virtual_centres()) == 2 * n
    # the preset TOML with `count` changed and nothing else gives the same display
    text = (Path(__file__).parents[2] / "lfsim/display_model/presets/holovizio72.toml").read_text()
    (tmp_path / "d.toml").write_text(text.replace("count = 72", f"count = {n}"))
    assert dataclasses.replace(Display.from_toml(tmp_path / "d.toml"), name=d.name) == d


def test_design_without_mirrors_spans_the_fov_from_every_point():
    d = Display.design(24, mirrors=False)
    t = math.tan(math.radians(25.0))
    assert not d.split and not d.mirrors
    assert d.projector_spacing == pytest.approx((1.6 + 2 * d.projector_distance * t) / 24)


def test_unlit_layouts_are_refused():
    with pytest.raises(LfsimError, match="unlit from V.*projectors.distance"):
        Display.design(72, distance=2.5)                 # lens narrower than the FOV
    with pytest.raises(LfsimError, match="unlit from V.*field of view"):
        Display.design(72, observer=(0.0, 0.0, 1.2))     # edges seen beyond 25 deg
    with pytest.raises(LfsimError, match="projectors.split needs projectors.mirrors"):
        dataclasses.replace(Display.preset(), mirrors=False)
    with pytest.raises(LfsimError, match="count"):
        Display.design(0)


def test_small_preset_and_listing():
    d = Display.preset("small")
    assert (d.projector_count, d.projector_resolution, d.projector_distance) == (8, (64, 48), 2.0)
    assert {"holovizio72", "unsplit72", "small"} <= set(available_presets())


def test_round_trip_through_dict_and_toml(tmp_path):
    d = Display.preset("small")
    assert Display.from_dict(d.to_dict()) == d
    text = (
        '[screen]\nwidth = 1.6\nheight = 0.9\npixel_size = 0.0015\nfov_deg = 50.0\n'
        'angular_accuracy_deg = 14.8\n'
        '[projectors]\ncount = 8\nresolution = [64, 48]\nlayout = "line"\ndistance = 2.0\n'
        'spacing = 0.43315\nmirrors = false\n'
        '[observer]\nx = 0.0\nheight = 0.1\ndistance = 2.0\nh = 1.0\n')
    (tmp_path / "mine.toml").write_text(text)
    loaded = Display.from_toml(tmp_path / "mine.toml")
    assert loaded.name == "mine"
    assert dataclasses.replace(loaded, name="small") == d


def test_repr_prints_the_configuration():
    text = repr(Display.preset())
    for part in ("holovizio72", "1.6 x 0.9 m", "s0 = 1.5 mm", "FOV = 50 deg", "Phi = 0.8 deg",
                 "72 x 800x600", "line", "h = 1", "split into 144 virtual centres",
                 "pitch 0.742 deg"):
        assert part in text
    assert "Phi = 1.34 deg" in repr(Display.preset("unsplit72"))


def _with(section, key, value):
    d = Display.preset("small").to_dict()
    if section is None:
        d[key] = value
    else:
        d[section][key] = value
    return d


BAD = [  # (section, key, value, key the message must name)
    ("screen", "width", 0.0, "screen.width"),
    ("screen", "width", -1.6, "screen.width"),
    ("screen", "height", 0, "screen.height"),
    ("screen", "pixel_size", 0.0, "screen.pixel_size"),
    ("screen", "pixel_size", -0.001, "screen.pixel_size"),
    ("screen", "fov_deg", 0.0, "screen.fov_deg"),
    ("screen", "fov_deg", 180.0, "screen.fov_deg"),
    ("screen", "fov_deg", -5.0, "screen.fov_deg"),
    ("screen", "angular_accuracy_deg", 0.0, "screen.angular_accuracy_deg"),
    ("screen", "angular_accuracy_deg", 90.0, "screen.angular_accuracy_deg"),
    ("screen", "width", "wide", "screen.width"),
    ("projectors", "count", 0, "projectors.count"),
    ("projectors", "count", -3, "projectors.count"),
    ("projectors", "count", 2.5, "projectors.count"),
    ("projectors", "resolution", [0, 48], "projectors.resolution"),
    ("projectors", "resolution", [64, -1], "projectors.resolution"),
    ("projectors", "resolution", [64], "projectors.resolution"),
    ("projectors", "distance", 0.0, "projectors.distance"),
    ("projectors", "distance", -2.0, "projectors.distance"),
    ("projectors", "spacing", 0.0, "projectors.spacing"),
    ("projectors", "spacing", -0.1, "projectors.spacing"),
    ("projectors", "layout", "circle", "projectors.layout"),
    ("projectors", "mirrors", "yes", "projectors.mirrors"),
    ("projectors", "split", 1, "projectors.split"),
    ("observer", "distance", 0.0, "observer.distance"),
    ("observer", "distance", -1.0, "observer.distance"),
    ("observer", "h", -0.1, "observer.h"),
    ("observer", "h", 1.5, "observer.h"),
    ("screen", "widht", 1.6, "screen.widht"),                      # misspelt key
    ("observer", "hh", 1.0, "observer.hh"),
    (None, "screens", {}, "screens"),                              # unknown section
]


@pytest.mark.parametrize("section, key, value, named", BAD, ids=[f"{b[3]}={b[2]!r}" for b in BAD])
def test_bad_input_names_the_key(section, key, value, named):
    with pytest.raises(LfsimError, match=named.replace(".", r"\.")):
        Display.from_dict(_with(section, key, value))


def test_lens_fov_out_of_range_is_rejected():
    d = _with("projectors", "lens_fov_deg", 180.0)
    del d["projectors"]["distance"]
    with pytest.raises(LfsimError, match=r"projectors\.lens_fov_deg"):
        Display.from_dict(d)


def test_distance_and_lens_fov_conflict():
    with pytest.raises(LfsimError, match="not both"):
        Display.from_dict(_with("projectors", "lens_fov_deg", 40.0))


def test_missing_key_is_named():
    d = Display.preset("small").to_dict()
    del d["screen"]["width"]
    with pytest.raises(LfsimError, match=r"missing key\(s\) screen\.width"):
        Display.from_dict(d)


def test_replace_validates_too():
    with pytest.raises(LfsimError, match=r"observer\.h"):
        dataclasses.replace(Display.preset("small"), h=2.0)


def test_files_and_presets_that_do_not_exist(tmp_path):
    with pytest.raises(LfsimError, match="not found"):
        Display.from_toml(tmp_path / "nope.toml")
    (tmp_path / "bad.toml").write_text("[screen\nwidth = ")
    with pytest.raises(LfsimError, match="not valid TOML"):
        Display.from_toml(tmp_path / "bad.toml")
    with pytest.raises(LfsimError, match="holovizio72"):
        Display.preset("holovizio73")
