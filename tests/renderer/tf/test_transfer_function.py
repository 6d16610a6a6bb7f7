"""TransferFunction: parsing, validation, presets, evaluation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer import TransferFunction

BASIC = {
    "extinction": [[0.0, 0.0], [0.5, 10.0], [1.0, 4.0]],
    "color": [[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 1.0]],
}


def test_presets_all_load_and_are_valid():
    names = TransferFunction.presets()
    assert {"ct_bone", "ct_soft", "mri_head", "mri_brain", "transparent", "moderately_opaque"} <= set(names)
    u = np.linspace(0.0, 1.0, 257)
    for name in names:
        tf = TransferFunction.preset(name)
        assert tf.name == name and name in repr(tf)
        assert np.all(tf.evaluate("extinction", u) >= 0)
        assert tf.evaluate("extinction", u).max() > 0, f"{name} is invisible"
        assert np.all((tf.evaluate("color", u) >= 0) & (tf.evaluate("color", u) <= 1))
        assert np.all(tf.evaluate("refraction", u) > 0)


def test_presets_pick_out_the_intended_material(real_volume):
    """On the CT-like headsq (soft tissue ≈ 0.25–0.3 of the range, bone above): ct_bone leaves the
    soft-tissue peak transparent and makes the bright tail opaque."""
    vol = np.asarray(real_volume("headsq"), np.float64)
    u = (vol - vol.min()) / (vol.max() - vol.min())
    tau = TransferFunction.preset("ct_bone").evaluate("extinction", u)
    soft = (u > 0.24) & (u < 0.31)
    assert soft.mean() > 0.1                                 # the peak is there
    assert np.all(tau[soft] == 0.0)
    assert np.median(tau[u > 0.5]) > 100.0


def test_from_dict_defaults_and_repr():
    tf = TransferFunction.from_dict({**BASIC, "name": "basic"})
    assert tf.importance == ((0.0, 0.5),) and tf.refraction == ((0.0, 1.0),)
    assert tf.value_range is None and tf.max_importance == 0.5
    assert repr(tf) == ("TransferFunction(name='basic', value_range=None, extinction=[(0, 0), (0.5, 10), "
                        "(1, 4)], color=[(0, 1, 0, 0), (1, 0, 0, 1)], importance=[(0, 0.5)], "
                        "refraction=[(0, 1)])")


def test_evaluate_is_piecewise_linear_and_held_at_the_ends():
    tf = TransferFunction.from_dict({**BASIC, "extinction": [[0.2, 2.0], [0.6, 10.0]]})
    assert tf.evaluate("extinction", [0.0, 0.2, 0.4, 0.6, 1.0]) == pytest.approx([2, 2, 6, 10, 10])
    np.testing.assert_allclose(tf.evaluate("color", 0.25), [0.75, 0, 0.25])
    np.testing.assert_allclose(tf.weighted_color(0.4), 6.0 * np.array([0.6, 0, 0.4]))
    assert tf.evaluate("color", np.zeros((2, 5))).shape == (2, 5, 3)


def test_from_toml(tmp_path):
    path = tmp_path / "my_tf.toml"
    path.write_text('extinction = [[0.0, 1.0]]\ncolor = [[0.0, 0.5, 0.5, 0.5]]\n'
                    'importance = [[0.0, 0.1], [1.0, 0.9]]\nvalue_range = [-1000, 3000]\n')
    tf = TransferFunction.from_toml(path)
    assert tf.name == "my_tf" and tf.value_range == (-1000.0, 3000.0) and tf.max_importance == 0.9


def _bad(**overrides):
    d = {**BASIC, **overrides}
    return {k: v for k, v in d.items() if v is not None}


@pytest.mark.parametrize("d, words", [
    (_bad(extinction=[[0.0, 1.0], [0.5, 2.0], [0.4, 3.0]]), ["extinction", "non-monotonic", "point 2"]),
    (_bad(color=[[0.0, 0, 0, 0], [0.0, 1, 1, 1]]), ["color", "non-monotonic", "point 1"]),
    (_bad(extinction=[[0.0, math.nan]]), ["extinction", "point 0", "NaN"]),
    (_bad(importance=[[0.0, 0.5], [math.inf, 0.5]]), ["importance", "point 1", "Inf"]),
    (_bad(extinction=[[0.0, 1.0], [1.0, -0.5]]), ["extinction", "point 1", "-0.5", ">= 0"]),
    (_bad(color=[[0.0, 0.2, 1.5, 0.0]]), ["color", "point 0", "1.5", "[0, 1]"]),
    (_bad(importance=[[0.0, 1.2]]), ["importance", "[0, 1]"]),
    (_bad(refraction=[[0.0, 0.0]]), ["refraction", "> 0"]),
    (_bad(colour=[[0.0, 1, 1, 1]]), ["unknown key", "colour", "accepted"]),
    (_bad(extinction=None), ["missing", "extinction"]),
    (_bad(color=[[0.0, 1.0]]), ["color", "point 0", "[u, r, g, b]"]),
    (_bad(extinction=[[0.0, "a"]]), ["extinction", "point 0", "numbers"]),
    (_bad(extinction=[]), ["extinction", "non-empty"]),
    (_bad(extinction=[[1.5, 1.0]]), ["extinction", "u=1.5", "[0, 1]", "value_range"]),
    (_bad(value_range=[10, 5]), ["value_range", "lo < hi"]),
    (_bad(value_range=[0, math.nan]), ["value_range", "finite"]),
    (_bad(type="spline"), ["type", "piecewise_linear"]),
])
def test_bad_input_raises_a_helpful_error(d, words):
    with pytest.raises(LfsimError) as e:
        TransferFunction.from_dict(d)
    assert all(w in str(e.value) for w in words), str(e.value)


def test_direct_construction_is_validated_too():
    with pytest.raises(LfsimError, match="extinction.*>= 0"):
        TransferFunction(extinction=((0.0, -1.0),), color=((0.0, 1.0, 1.0, 1.0),))


def test_unknown_preset_lists_the_available_ones():
    with pytest.raises(LfsimError) as e:
        TransferFunction.preset("ct_bones")
    assert "ct_bones" in str(e.value) and all(n in str(e.value) for n in TransferFunction.presets())


def test_bad_files(tmp_path):
    with pytest.raises(LfsimError, match="not found"):
        TransferFunction.from_toml(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("extinction = [[0.0, 1.0]\n")
    with pytest.raises(LfsimError, match="not valid TOML"):
        TransferFunction.from_toml(bad)
