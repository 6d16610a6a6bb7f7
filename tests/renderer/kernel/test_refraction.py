"""Continuous refraction: Snell's law against NumPy (with total internal reflection), constant n
renders the unrefracted image, n sin θ is invariant across parallel layers, and bent rays are
walked through the octree consistently."""

from __future__ import annotations

import dataclasses

import drjit as dr
import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.enhancers import Enhancer
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.kernel.refraction import refract
from lfsim.renderer.tf.transfer_function import TransferFunction

from ..enhancers._scene import N, Scene, orbit, store_of




def refract_reference(d, g, n1, n2):
    n = g / np.linalg.norm(g, axis=1, keepdims=True)
    n = np.where(((n * d).sum(1) > 0)[:, None], -n, n)
    cos_i = -(n * d).sum(1)
    eta = n1 / n2
    k = 1 - eta ** 2 * (1 - cos_i ** 2)
    through = eta[:, None] * d + (eta * cos_i - np.sqrt(np.maximum(k, 0)))[:, None] * n
    mirror = d + 2 * cos_i[:, None] * n
    out = np.where((k < 0)[:, None], mirror, through)
    return out / np.linalg.norm(out, axis=1, keepdims=True), k < 0


def test_snell_and_total_internal_reflection_match_numpy(m):
    rng = np.random.default_rng(8)
    n = 512
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    g = rng.normal(size=(n, 3)) * 5
    n1, n2 = rng.uniform(1.0, 1.6, n), rng.uniform(1.0, 1.6, n)
    f = lambda x: m.Float(x.astype(np.float32))  # noqa: E731
    v = lambda x: m.Array3f(*x.astype(np.float32).T)  # noqa: E731
    out, tir = refract(v(d), v(g), f(n1), f(n2), m.Float(1e-6))
    want, want_tir = refract_reference(d, g, n1, n2)
    got = np.stack([np.asarray(c) for c in (out.x, out.y, out.z)], 1)
    np.testing.assert_allclose(got, want, atol=2e-5)
    np.testing.assert_array_equal(np.asarray(tir), want_tir)
    assert 20 < want_tir.sum() < n - 20
    # Snell: n1 sin θ1 = n2 sin θ2 where it goes through
    nn = g / np.linalg.norm(g, axis=1, keepdims=True)
    sin = lambda x: np.linalg.norm(np.cross(x, nn), axis=1)  # noqa: E731
    ok = ~want_tir
    np.testing.assert_allclose((n1 * sin(d))[ok], (n2 * sin(got))[ok], atol=1e-4)
    # equal indices or a flat gradient keep the direction bit for bit
    same, _ = refract(v(d), v(g), f(n1), f(n1), m.Float(1e-6))
    flat, _ = refract(v(d), v(g * 1e-9), f(n1), f(n2), m.Float(1e-6))
    for x in (same, flat):
        np.testing.assert_array_equal(np.stack([np.asarray(c) for c in (x.x, x.y, x.z)], 1),
                                      d.astype(np.float32))


def test_constant_index_renders_the_unrefracted_image(m, neghip_store):
    store = neghip_store
    cut = load_cut(store, full_cut_keys(store.layout, 0), m)
    geometry = VolumeGeometry.centred(store.layout.shape)
    spec = TransferFunction.preset("transparent")
    constant = dataclasses.replace(spec, refraction=((0.0, 1.33),))
    rays = orbit(30, size=32, fov=30, distance=2.0).rays(m)

    def render(tf, refraction):
        ptf = PreintegratedTF.bind(tf, value_range=store.value_range)
        out = RayCaster(RenderSettings(refraction=refraction)).render(
            rays, cut.index, cut.atlas, ptf, geometry)
        return out.image(32, 32), np.asarray(out.visibility)

    straight, vis = render(constant, False)
    bent_constant, vis_constant = render(constant, True)
    np.testing.assert_array_equal(bent_constant, straight)
    np.testing.assert_array_equal(vis_constant, vis)
    bent, _ = render(spec, True)                       # n from 1 to 1.2 over the value range
    assert np.isfinite(bent).all() and np.abs(bent - straight).max() > 0.05
    assert straight[..., 3].max() > 0.3


class _SnellInvariant(Enhancer):
    """Records, per ray, ``n_{i−1} sin θ_i`` of the first and the last bending segment
    (θ against the gradient) and the sine of the first and last direction."""

    def start(self, k, m, ray):
        z = dr.zeros(m.Float, dr.width(ray.t_near))
        return (z, z, z, z, z)                         # n_prev, q_first, q_last, sin_first, sin_last

    def step(self, k, record, state, active):
        n_prev, q0, q1, s0, s1 = state
        g = record.gradient
        strong = active & (dr.squared_norm(g) > 1e-6)
        sin = dr.norm(dr.cross(record.direction, dr.normalize(g)))
        q = dr.select(n_prev > 0, n_prev, record.refraction) * sin
        first = strong & (q0 == 0)
        return record, (dr.select(active, record.refraction, n_prev),
                        dr.select(first, q, q0), dr.select(strong, q, q1),
                        dr.select(first, sin, s0), dr.select(strong, sin, s1))

    def end(self, k, rgba, state):
        _, q0, q1, s0, s1 = state
        return type(rgba)(q0, q1, s0, s1)


def test_n_sin_theta_is_invariant_across_parallel_layers(m, tmp_path):
    """Scalar rising along z only: every gradient is ±z exactly, so Snell's invariant holds."""
    z = (np.arange(N) + 0.5) / N
    ramp = np.broadcast_to(np.clip((z - 0.2) / 0.6, 0, 1)[:, None, None], (N, N, N))
    scene = Scene(m, store_of(np.array(ramp), tmp_path),
                  {"extinction": [[0.0, 0.1]], "color": [[0.0, 1.0, 1.0, 1.0]],
                   "refraction": [[0.0, 1.0], [1.0, 1.6]]})
    out = scene.render(orbit(35, size=12, fov=10), enhancers=[_SnellInvariant()], refraction=True)
    q0, q1, s0, s1 = (out[..., i].ravel() for i in range(4))
    hit = q0 > 0
    assert hit.sum() > 100
    np.testing.assert_allclose(q1[hit], q0[hit], rtol=2e-4)
    assert (s1[hit] > 1.2 * s0[hit]).all()            # from dense to thin: away from the normal


def test_refraction_needs_the_stackless_walk_and_no_t_max():
    with pytest.raises(LfsimError, match="stackless"):
        RenderSettings(refraction=True, traversal="kd_restart")
    assert "refraction=True" in repr(RenderSettings(refraction=True))
