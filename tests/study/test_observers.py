"""Observers: grids cross their axes, populations are reproducible from their seed and follow
the distributions they name, binocular eyes stand ipd apart across the line of sight."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.study.observers import parse

POP = {"kind": "population", "count": 400, "seed": 7, "x": [-0.3, 0.3],
       "y": {"mean": 0.1, "std": 0.05}, "z": [1.6, 2.4], "ipd": {"mean": 0.063, "std": 0.0035},
       "pupil": {"mean": 0.004, "std": 0.001}}


def test_grid_crosses_x_y_z():
    o = parse({"kind": "grid", "x": [-0.1, 0.1], "y": 0.1, "z": {"start": 1.5, "stop": 2.5, "num": 3}})
    assert len(o) == 6 and o.eye_labels == ("centre",)
    expect = {(x, 0.1, z) for x in (-0.1, 0.1) for z in (1.5, 2.0, 2.5)}
    assert {tuple(np.round(p, 12)) for p in o.positions} == expect


def test_population_is_reproducible_and_follows_its_distributions():
    a, b = parse(POP), parse(POP)
    for k in ("positions", "ipd", "pupil"):
        assert np.array_equal(getattr(a, k), getattr(b, k))
    c = parse({**POP, "seed": 8})
    assert not np.array_equal(a.positions, c.positions)
    x, y, z = a.positions.T
    assert x.min() >= -0.3 and x.max() <= 0.3 and z.min() >= 1.6 and z.max() <= 2.4
    # 400 draws: the sample mean is within 4 standard errors of the stated mean
    assert abs(y.mean() - 0.1) < 4 * 0.05 / 20 and abs(a.ipd.mean() - 0.063) < 4 * 0.0035 / 20
    assert abs(x.mean()) < 4 * (0.6 / np.sqrt(12)) / 20
    assert 0.7 * 0.001 < a.pupil.std() < 1.3 * 0.001
    # a quantity's spread does not move the others (one stream per quantity)
    d = parse({**POP, "pupil": 0.0})
    assert np.array_equal(a.positions, d.positions) and np.array_equal(a.ipd, d.ipd)


def test_binocular_eyes_are_ipd_apart_across_the_line_of_sight():
    o = parse({"kind": "list", "positions": [[0.3, 0.1, 2.0]], "binocular": True, "ipd": 0.064})
    left, right = o.eye_positions()[0]
    centre = np.array([0.3, 0.1, 2.0])
    assert np.linalg.norm(left - right) == pytest.approx(0.064)
    assert np.allclose((left + right) / 2, centre)
    # horizontal and perpendicular to the line of sight towards the screen centre
    sight = -centre / np.linalg.norm(centre)
    assert abs((left - right) @ sight) < 1e-12 and abs(left[1] - right[1]) < 1e-12
    # the viewer's left eye is on their left: for a viewer facing -z, that is -x
    assert left[0] < right[0]
    eyes = o.eyes((1.6, 0.9))
    assert [len(r) for r in eyes] == [2] and eyes[0][0].fov_x_deg == eyes[0][1].fov_x_deg


@pytest.mark.parametrize("table, message", [
    ({"kind": "crowd"}, "kind"), ({"kind": "grid", "count": 3}, "unknown key 'count'"),
    ({"kind": "population", "count": 3}, "seed"), ({"kind": "list", "positions": []}, "non-empty"),
    ({"kind": "grid", "z": -1.0}, "behind the screen"),
    ({"kind": "population", "count": 2, "seed": 0, "x": [1, 0]}, "backwards")])
def test_bad_observers(table, message):
    with pytest.raises(LfsimError, match=message):
        parse(table)
