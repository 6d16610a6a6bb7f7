"""Keyframe interpolation against hand computations."""

from __future__ import annotations

import numpy as np

from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.sequence.interpolate import (
    blend_tf,
    blend_tools,
    camera_poses,
    model_poses,
    positions,
    rotations,
    stepwise,
)
from lfsim.sequence.spec import CameraPose, Key, ModelPose


def test_slerp_midpoint_is_the_half_angle_rotation():
    # identity to 90° about z: half-way is 45° about z, q = (0, 0, sin 22.5°, cos 22.5°)
    q = rotations([0.0, 2.0], [[0, 0, 0, 1], [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]],
                  [1.0])[0]
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 8), np.cos(np.pi / 8)], atol=1e-12)


def test_rotations_hold_outside_the_keys():
    keys = [[0, 0, 0, 1], [1, 0, 0, 0]]
    q = rotations([1.0, 2.0], keys, [0.0, 3.0])
    np.testing.assert_allclose(np.abs(q), [[0, 0, 0, 1], [1, 0, 0, 0]], atol=1e-12)


def test_catmull_rom_passes_through_keys_and_uses_chord_tangents():
    t = np.array([0.0, 1.0, 3.0, 4.0])
    p = np.array([[0, 0], [1, 2], [2, -1], [5, 0]], float)
    np.testing.assert_allclose(positions(t, p, t, "catmull_rom"), p, atol=1e-12)
    # the derivative at key 1 is the chord (p2 - p0) / (t2 - t0), by finite differences
    h = 1e-6
    d = (positions(t, p, [1 + h], "catmull_rom") - positions(t, p, [1 - h], "catmull_rom")) / (2 * h)
    np.testing.assert_allclose(d[0], (p[2] - p[0]) / 3.0, atol=1e-5)
    # it is not the polyline between keys
    assert not np.allclose(positions(t, p, [2.0], "catmull_rom"), positions(t, p, [2.0]))


def test_linear_positions_and_hold():
    out = positions([1.0, 3.0], [[0, 0, 0], [2, 4, 6]], [0.0, 2.0, 5.0])
    np.testing.assert_allclose(out, [[0, 0, 0], [1, 2, 3], [2, 4, 6]])


def test_model_and_camera_poses():
    keys = (Key(0.0, ModelPose((0, 0, 0), (0, 0, 0, 1), 1.0)),
            Key(1.0, ModelPose((1, 0, 0), (0, 0, 0, 1), 3.0)))
    mid = model_poses(keys, [0.5])[0]
    assert mid.position == (0.5, 0.0, 0.0) and mid.scale == 2.0
    cams = (Key(0.0, CameraPose(up=(0, 1, 0), fov_y_deg=20)),
            Key(1.0, CameraPose(up=(1, 0, 0), fov_y_deg=40)))
    c = camera_poses(cams, [0.5])[0]
    np.testing.assert_allclose(c.up, np.array([1, 1, 0]) / np.sqrt(2))
    assert c.fov_y_deg == 30


def test_tools_interpolate_when_alike_else_switch():
    a = ({"type": "probe", "centre": [0, 0, 0], "radius": 0.1, "axis": [0, 0, -1]},)
    b = ({"type": "probe", "centre": [1, 0, 0], "radius": 0.3, "axis": [-1, 0, 0]},)
    m = blend_tools(a, b, 0.5)[0]
    np.testing.assert_allclose(m["centre"], [0.5, 0, 0])
    np.testing.assert_allclose(m["radius"], 0.2)
    np.testing.assert_allclose(m["axis"], np.array([-1, 0, -1]) / np.sqrt(2))  # stays unit
    c = ({"type": "clip_plane", "normal": [0, 0, 1]},)
    keys = (Key(0.0, a), Key(1.0, c))
    assert stepwise(keys, 0.9, blend_tools) == a and stepwise(keys, 1.0, blend_tools) == c


def test_transfer_functions_with_same_knots_interpolate():
    f = TransferFunction(extinction=((0.0, 0.0), (1.0, 10.0)), color=((0.0, 1, 0, 0),))
    g = TransferFunction(extinction=((0.0, 2.0), (1.0, 30.0)), color=((0.0, 0, 0, 1),))
    h = blend_tf(f, g, 0.25)
    assert h.extinction == ((0.0, 0.5), (1.0, 15.0))
    assert h.color == ((0.0, 0.75, 0.0, 0.25),)
    other = TransferFunction(extinction=((0.0, 0.0), (0.5, 10.0)), color=((0.0, 1, 0, 0),))
    assert blend_tf(f, other, 0.5) is None
