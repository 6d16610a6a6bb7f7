"""Display configuration: presets, TOML loading, validation messages, repr."""

from __future__ import annotations

import dataclasses

import pytest

from lfsim.display_model import Display, available_presets
from lfsim.errors import LfsimError


def test_holovizio_preset_is_the_seed_display():
    d = Display.preset("holovizio72")
    assert (d.projector_count, d.projector_resolution) == (72, (800, 600))
    assert (d.screen_width, d.screen_height) == (1.60, 0.90)
    assert (d.fov_deg, d.pixel_size) == (50.0, 0.0015)
    # Phi: the seed's 0.8 deg cannot cover the pitch of 72 whole-screen projectors that light the
    # full FOV from every screen point (presets/holovizio72.toml; tests/display_model/test_coverage.py)
    assert d.angular_accuracy_deg == 1.34
    assert d.observer_distance > 0 and 0 <= d.h <= 1
    assert d.projector_count * 800 * 600 == 34_560_000           # SPEC §1: ~35 MPixel
    assert Display.preset() == d                                   # the default preset


def test_small_preset_and_listing():
    d = Display.preset("small")
    assert (d.projector_count, d.projector_resolution, d.projector_distance) == (8, (64, 48), 2.0)
    assert {"holovizio72", "small"} <= set(available_presets())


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
    for part in ("holovizio72", "1.6 x 0.9 m", "s0 = 1.5 mm", "FOV = 50 deg", "Phi = 1.34 deg",
                 "72 x 800x600", "line", "h = 1"):
        assert part in text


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
