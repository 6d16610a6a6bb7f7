"""Keyframe tracks sampled at frame times.

Positions: piecewise linear, or Catmull–Rom — the cubic Hermite spline through the keys whose
tangent at key ``i`` is the centred difference ``(p_{i+1} − p_{i−1}) / (t_{i+1} − t_{i−1})``
(one-sided at the ends; non-uniform times), built with :class:`scipy.interpolate.CubicHermiteSpline`.
Rotations: spherical linear interpolation of the keys' quaternions
(:class:`scipy.spatial.transform.Slerp`). Scalars (scale, field of view) linear. Before its first
and after its last key a track holds its end value.

Tool chains and transfer functions are interpolated where two neighbouring keys have the same
structure (tools: same types in the same order with the same keys; transfer functions: the same
control-point positions ``u`` of every attribute) and otherwise switch to the later key at its
time.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicHermiteSpline
from scipy.spatial.transform import Rotation, Slerp

from .spec import CameraPose, Key, ModelPose


def positions(times, values, t, method: str = "linear") -> np.ndarray:
    """``(len(t), D)`` positions at times ``t`` from keys ``(times[i], values[i])``."""
    times, values, t = np.asarray(times, float), np.asarray(values, float), np.asarray(t, float)
    if len(times) == 1:
        return np.repeat(values[:1], len(t), axis=0)
    tc = np.clip(t, times[0], times[-1])
    if method == "linear" or len(times) == 2:
        return np.stack([np.interp(tc, times, values[:, d]) for d in range(values.shape[1])], -1)
    slope = np.gradient(values, times, axis=0, edge_order=1)
    # np.gradient's interior formula weights the two sides by spacing; Catmull–Rom takes the chord
    slope[1:-1] = (values[2:] - values[:-2]) / (times[2:] - times[:-2])[:, None]
    return CubicHermiteSpline(times, values, slope, axis=0)(tc)


def rotations(times, quaternions, t) -> np.ndarray:
    """``(len(t), 4)`` quaternions ``[x, y, z, w]`` slerped between the keys."""
    times, t = np.asarray(times, float), np.asarray(t, float)
    rots = Rotation.from_quat(np.asarray(quaternions, float))
    if len(times) == 1:
        return np.repeat(rots.as_quat()[:1], len(t), axis=0)
    return Slerp(times, rots)(np.clip(t, times[0], times[-1])).as_quat()


def scalars(times, values, t) -> np.ndarray:
    return np.interp(np.asarray(t, float), np.asarray(times, float), np.asarray(values, float))


def model_poses(keys: tuple[Key, ...], t, method: str = "linear") -> list[ModelPose]:
    times = [k.time for k in keys]
    p = positions(times, [k.value.position for k in keys], t, method)
    q = rotations(times, [k.value.quaternion for k in keys], t)
    scales = [k.value.scale for k in keys]
    if any(s is None for s in scales):         # a key without scale: the mode's default, held
        s = [None] * len(np.atleast_1d(t)) if all(v is None for v in scales) else \
            scalars(times, [v if v is not None else np.nan for v in scales], t)
        s = [None if v is None or not np.isfinite(v) else float(v) for v in s]
    else:
        s = [float(v) for v in scalars(times, scales, t)]
    return [ModelPose(tuple(p[i]), tuple(q[i]), s[i]) for i in range(len(p))]


def camera_poses(keys: tuple[Key, ...], t, method: str = "linear") -> list[CameraPose]:
    times = [k.time for k in keys]
    pos = positions(times, [k.value.position for k in keys], t, method)
    tgt = positions(times, [k.value.target for k in keys], t, method)
    up = positions(times, [k.value.up for k in keys], t, "linear")
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    fov = scalars(times, [k.value.fov_y_deg for k in keys], t)
    return [CameraPose(tuple(pos[i]), tuple(tgt[i]), tuple(up[i]), float(fov[i]))
            for i in range(len(pos))]


def stepwise(keys: tuple[Key, ...], t: float, blend):
    """The value at ``t`` of a track whose neighbouring keys ``a, b`` mix by ``blend(a, b, w)``
    (``w`` in [0, 1]; ``blend`` returns None where the two cannot be mixed: then ``a`` holds until
    ``b``'s time)."""
    times = np.array([k.time for k in keys])
    if t <= times[0]:
        return keys[0].value
    if t >= times[-1]:
        return keys[-1].value
    i = int(np.searchsorted(times, t, side="right")) - 1
    a, b = keys[i], keys[i + 1]
    mixed = blend(a.value, b.value, (t - a.time) / (b.time - a.time))
    return a.value if mixed is None else mixed


def blend_tools(a: tuple, b: tuple, w: float):
    """Two tool chains mixed field by field (numbers and number lists linearly; a unit vector
    stays unit), or None when their structure differs."""
    if len(a) != len(b) or any(x.get("type") != y.get("type") or set(x) != set(y)
                               for x, y in zip(a, b)):
        return None
    out = []
    for x, y in zip(a, b):
        tool = {}
        for k, v in x.items():
            u = y[k]
            if _numeric(v) and _numeric(u) and np.shape(v) == np.shape(u):
                m = (1 - w) * np.asarray(v, float) + w * np.asarray(u, float)
                na, nb = np.linalg.norm(v), np.linalg.norm(u)
                if np.ndim(v) == 1 and abs(na - 1) < 1e-6 and abs(nb - 1) < 1e-6:
                    m = m / max(np.linalg.norm(m), 1e-12)
                tool[k] = m.tolist() if np.ndim(m) else float(m)
            else:
                tool[k] = v if w < 1 else u
        out.append(tool)
    return tuple(out)


def blend_tf(a, b, w: float):
    """Two transfer functions with the same control-point positions mixed value by value, or
    None."""
    from ..renderer.tf.transfer_function import TransferFunction

    attrs = ("extinction", "color", "importance", "refraction")
    pa, pb = ({k: np.asarray(getattr(f, k), float) for k in attrs} for f in (a, b))
    if a.value_range != b.value_range or any(
            pa[k].shape != pb[k].shape or not np.array_equal(pa[k][:, 0], pb[k][:, 0])
            for k in attrs):
        return None
    mixed = {k: tuple(tuple(float(c) for c in row) for row in (1 - w) * pa[k] + w * pb[k])
             for k in attrs}
    return TransferFunction(**mixed, value_range=a.value_range, name=f"{a.name}~{b.name}")


def _numeric(v) -> bool:
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, (list, tuple)) and bool(v) and all(
        isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)
