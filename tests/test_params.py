"""lfsim._params: typed getters, strict bools, dotted key paths, unknown keys listed with the
accepted ones."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim._params import (REQUIRED, boolean, choice, interval, is_number, number, reject_unknown,
                           string, take, vector)
from lfsim.errors import LfsimError


def test_is_number_rejects_bools_and_non_finite():
    assert is_number(1) and is_number(2.5) and is_number(np.float32(3)) and is_number(np.int64(4))
    for v in (True, False, np.bool_(True), float("nan"), float("inf"), "1", None, [1]):
        assert not is_number(v), v


@pytest.mark.parametrize("lo, hi, lo_open, hi_open, words", [
    (0, 4, True, False, "in (0, 4]"),
    (0, 1, False, True, "in [0, 1)"),
    (0, None, True, False, "> 0"),
    (1, None, False, False, ">= 1"),
    (None, 5, False, True, "< 5"),
    (None, None, False, False, ""),
])
def test_interval_words(lo, hi, lo_open, hi_open, words):
    assert interval(lo, hi, lo_open, hi_open) == words


def test_number_bounds_are_open_or_closed_as_asked():
    assert number(4, "k", lo=0, hi=4, lo_open=True) == 4.0
    assert isinstance(number(4, "k"), float)
    with pytest.raises(LfsimError, match=r"^k=0 must be a finite number in \(0, 4\] voxels$"):
        number(0, "k", lo=0, hi=4, lo_open=True, unit="voxels")
    with pytest.raises(LfsimError, match=r"k=1 must be a finite number in \[0, 1\)"):
        number(1, "k", lo=0, hi=1, hi_open=True)


def test_number_rejects_a_bool_and_boolean_rejects_a_number():
    with pytest.raises(LfsimError, match="render.step=True must be a finite number"):
        number(True, "render.step")
    with pytest.raises(LfsimError, match="render.multilevel=1 must be true or false"):
        boolean(1, "render.multilevel")
    assert boolean(np.bool_(False), "b") is False


def test_integer():
    assert number(3, "n", integer=True, lo=1) == 3 and isinstance(number(3.0, "n", integer=True), int)
    with pytest.raises(LfsimError, match=r"n=2.5 must be an integer >= 1"):
        number(2.5, "n", integer=True, lo=1)
    with pytest.raises(LfsimError, match="an integer"):
        number(True, "n", integer=True)


def test_choice_string_vector():
    assert choice("a", "k", ("a", "b")) == "a"
    with pytest.raises(LfsimError, match="k='c' must be one of 'a', 'b'"):
        choice("c", "k", ("a", "b"))
    with pytest.raises(LfsimError, match="must be a string"):
        string(3, "k")
    assert vector([1, 2, 3], "v", 3) == (1.0, 2.0, 3.0)
    assert vector(np.array([0.0, 0.5]), "v", 2, lo=0, hi=1) == (0.0, 0.5)
    for bad in ([1, 2], [1, 2, True], [1, 2, float("nan")], "abc", np.zeros((3, 1)), [[1, 2, 3]]):
        with pytest.raises(LfsimError, match="v=.* must be 3 finite numbers"):
            vector(bad, "v", 3)
    with pytest.raises(LfsimError, match=r"each in \[0, 1\]"):
        vector([0, 2, 0], "v", 3, lo=0, hi=1)
    with pytest.raises(LfsimError, match="not all zero"):
        vector([0, 0, 0], "v", 3, nonzero=True)


def test_reject_unknown_lists_the_unknown_and_the_accepted():
    reject_unknown({"a": 1}, ["a", "b"], "src")
    with pytest.raises(LfsimError, match=r"^src: unknown key screen\.widht; accepted: "
                                         r"screen\.height, screen\.width$"):
        reject_unknown({"widht": 1, "height": 2}, ["width", "height"], "src", prefix="screen.")
    with pytest.raises(LfsimError, match="unknown properties x, y; accepted: none"):
        reject_unknown(["y", "x"], [], "plugin", noun="property")


def test_params_getters_defaults_paths_and_report_unused():
    p = take({"step": 0.5, "flag": True, "mode": "b", "name": "n", "v": [1, 2, 3],
              "sub": {"x": 1.0, "typo": 2}}, "cfg.toml")
    assert p.number("step", 1.0, lo=0, lo_open=True) == 0.5
    assert p.number("absent", 7) == 7                  # the default, returned as given
    assert p.boolean("flag") is True and p.choice("mode", ("a", "b")) == "b"
    assert p.string("name") == "n" and p.vector("v", 3) == (1.0, 2.0, 3.0)
    sub = p.table("sub")
    assert sub.number("x") == 1.0
    with pytest.raises(LfsimError, match=r"^cfg.toml: unknown key sub\.typo; accepted: sub\.x$"):
        sub.report_unused()
    p.report_unused()                                  # every top-level key was read
    with pytest.raises(LfsimError, match=r"^cfg.toml: sub\.y is missing$"):
        sub.number("y", REQUIRED)
    with pytest.raises(LfsimError, match=r"cfg.toml: sub\.x=1.0 must be true or false"):
        sub.boolean("x")


def test_params_report_unused_accepts_keys_read_elsewhere():
    p = take({"type": "octree", "step": 1.0}, "render")
    p.number("step")
    p.report_unused(also=["type"])
    with pytest.raises(LfsimError, match="render: unknown key type; accepted: step"):
        p.report_unused()


def test_params_rejects_a_non_table():
    with pytest.raises(LfsimError, match="^cfg: screen must be a table, got list$"):
        take({"screen": [1]}, "cfg").table("screen")
    with pytest.raises(LfsimError, match="cfg must be a table, got int"):
        take(3, "cfg")
