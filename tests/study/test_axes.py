"""Swept axes: lists and ranges, crossed and zipped, in C order (task k = configuration k)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.study import axes as ax


def test_ranges_num_and_step():
    assert ax.expand("a", {"start": 0.0, "stop": 1.0, "num": 5}) == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert ax.expand("a", {"start": 4, "stop": 12, "step": 4}) == (4, 8, 12)       # ints stay
    assert ax.expand("a", {"start": 0.1, "stop": 0.3, "step": 0.1}) == pytest.approx((0.1, 0.2, 0.3))
    assert ax.expand("a", {"start": 1.0, "stop": 0.0, "step": -0.5}) == (1.0, 0.5, 0.0)


@pytest.mark.parametrize("raw, message", [([], "empty"), ({"start": 0, "stop": 1, "num": 0}, "empty"),
                                          ({"start": 1, "stop": 0, "step": 1}, "empty"),
                                          ({"start": 0, "stop": 1}, "one of num or step"),
                                          (3.0, "list of values or a range"),
                                          ([{"a": 1}], "not a number")])
def test_bad_axes(raw, message):
    with pytest.raises(LfsimError, match=message):
        ax.expand("sweep.k", raw)


def test_crossed_and_zipped_expansion_order():
    h = ax.crossed("observer.h", [0.0, 0.5, 1.0])
    z = ax.zipped("design", {"projectors.count": [4, 8], "screen.angular_accuracy_deg": [20.0, 10.0]})
    dims = (h, z)
    configs = ax.configurations(dims)
    assert ax.shape(dims) == (3, 2) and len(configs) == 6
    # independent expectation: itertools over the crossed axis and the zipped pairs
    expect = [{"observer.h": a, "projectors.count": n, "screen.angular_accuracy_deg": p}
              for a, (n, p) in itertools.product([0.0, 0.5, 1.0], [(4, 20.0), (8, 10.0)])]
    assert configs == expect
    # flat index k is the C-order index of the dimensions
    assert configs[int(np.ravel_multi_index((2, 0), (3, 2)))] == expect[4]
    assert ax.configurations(()) == [{}]
    with pytest.raises(LfsimError, match="one length"):
        ax.zipped("bad", {"a.b": [1, 2], "c.d": [1]})


def test_coordinates_and_names():
    assert ax.dim_name("observer.h") == "observer_h"
    assert list(ax.coordinate(([64, 48], [32, 24]))) == ["[64, 48]", "[32, 24]"]
    assert ax.coordinate(("a", "b")).dtype.kind == "U"
    assert ax.coordinate((1, 2)).dtype.kind == "i"
