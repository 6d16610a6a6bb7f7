"""Placement of the volume: index -> model unit cube -> display metres."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.display_model import Display, Placement, index_to_model, transform_points
from lfsim.errors import LfsimError


def _corners(shape):
    nz, ny, nx = shape
    return np.array([[x, y, z] for z in (0, nz) for y in (0, ny) for x in (0, nx)], float)


def test_index_to_model_is_the_centred_box_with_longest_side_one():
    shape, spacing = (93, 64, 64), (3.2, 3.2, 1.5)                 # headsq: z is the short side
    c = transform_points(index_to_model(shape, spacing), _corners(shape))
    np.testing.assert_allclose(c.min(axis=0), -c.max(axis=0))
    np.testing.assert_allclose(c.max(axis=0) - c.min(axis=0), [1.0, 1.0, 93 * 1.5 / (64 * 3.2)])
    # voxel centre (i, j, k) + 0.5 lands inside, one spacing apart
    m = index_to_model(shape, spacing)
    step = transform_points(m, [[1.5, 0.5, 0.5]]) - transform_points(m, [[0.5, 0.5, 0.5]])
    np.testing.assert_allclose(step, [[3.2 / 204.8, 0, 0]])


def test_rotation_convention():
    r = Placement(rotation_deg=(0, 0, 90)).rotation
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)   # about z: x -> y
    r = Placement(rotation_deg=(90, 0, 0)).rotation
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-12)   # about x: y -> z
    r = Placement(rotation_deg=(90, 90, 0)).rotation                   # x first, then y
    np.testing.assert_allclose(r @ [0, 1, 0], [1, 0, 0], atol=1e-12)
    r = Placement(rotation_deg=(10, -25, 70)).rotation
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_model_display_round_trip():
    p = Placement(position=(0.1, -0.05, 0.2), rotation_deg=(15, 30, -40), scale=0.4)
    np.testing.assert_allclose(p.model_to_display() @ p.display_to_model(), np.eye(4), atol=1e-12)
    x = np.array([[0.5, 0.0, 0.0], [0, 0, 0]])
    y = transform_points(p.model_to_display(), x)
    np.testing.assert_allclose(y[1], p.position)                   # model centre -> position
    assert np.linalg.norm(y[0] - y[1]) == pytest.approx(0.2)       # half a side, scaled


def test_fit_real_volume_in_the_workspace(volumes_dir):
    info = json.loads((volumes_dir / "headsq" / "info.json").read_text())
    shape, spacing = tuple(info["shape_zyx"]), tuple(info["spacing_xyz"])
    d = Display.preset()
    for rot in [(0, 0, 0), (0, 45, 0), (-90, 0, 0)]:
        p = Placement.fit(d, shape, spacing, rotation_deg=rot, depth=0.4, margin=0.9)
        c = transform_points(p.index_to_display(shape, spacing), _corners(shape))
        size = c.max(axis=0) - c.min(axis=0)
        room = np.array([1.6, 0.9, 0.4])
        assert np.all(size <= 0.9 * room + 1e-9)
        assert np.max(size / room) == pytest.approx(0.9)           # touches the tightest limit
        np.testing.assert_allclose(c.mean(axis=0), 0.0, atol=1e-12)
    vox = Placement(scale=0.5).voxel_size(shape, spacing)
    assert vox == pytest.approx(0.5 * 1.5 / (64 * 3.2))


def test_bad_placements():
    with pytest.raises(LfsimError, match=r"placement\.scale"):
        Placement(scale=0.0)
    with pytest.raises(LfsimError, match=r"placement\.position"):
        Placement(position=(0.0, 1.0))
    with pytest.raises(LfsimError, match="spacing"):
        index_to_model((8, 8, 8), (1.0, 0.0, 1.0))
    with pytest.raises(LfsimError, match="depth"):
        Placement.fit(Display.preset(), (8, 8, 8), depth=-1.0)
    assert "scale=0.5 m" in repr(Placement())
