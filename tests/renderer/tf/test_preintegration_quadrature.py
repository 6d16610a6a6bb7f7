"""Pre-integration (SPEC Eq. 2) against scipy quadrature, with constants taken from the SPEC.

Nothing here is read from ``lfsim.renderer.tf.preintegration`` except the functions under test: the
switch ``ε = 1e-4`` is the SPEC's, the tables are not shared with any reference, and every
tolerance is derived below from float32 arithmetic, not from the module. The expected values are
``quad`` integrals of the transfer function itself, so a change of ε, of the table lookup or of the
running integral moves the answer away from them.

Tolerances. The Dr.Jit path runs in float32 with ``value_range = (0, 1)`` (so ``u = s`` exactly)
and is compared at the float32-rounded inputs. Its remaining error on a segment average is the
float32 rounding of the in-cell position ``x = u (N − 1)`` (≤ 6e-5 of a cell, i.e. ≤ 6e-8 in ``u``
at N = 1025), times the steepest slope (``|f'| ≤ 320`` per unit ``u`` for the extinction below):
< 2e-5 τ units, plus float32 rounding of the in-cell integrals divided by Δu (≤ 40 · 1e-3 · 6e-8 /
2e-4 ≈ 1.2e-5). ``TOL_TAU = 2e-4`` leaves a factor ~5 over that and sits ~700× below the ε
mutant's error (0.144 at |Δu| = 9e-4 on the 320-per-unit slope).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import quad

from lfsim.renderer import (
    PreintegratedTF,
    TransferFunction,
    preintegrate,
    segment_reference,
)

SPEC_EPSILON = 1e-4          # SPEC §3, Eq. 2: |Δu| below which the average becomes the point value
N = 1025                     # table nodes; every control point below lies on a node k / 1024
D = 1e-3                     # segment length: τ d ≤ 0.04, so α = 1 − e^{−τ d} inverts to τ in float32
TOL_TAU = 2e-4               # see the module docstring
pytestmark = pytest.mark.usefixtures("jit_debug")   # table lookups are bounds-checked
TF = TransferFunction.from_dict({
    # a 320-per-unit ramp (0.25 → 0.375) where a point value and the true average differ most
    "extinction": [[0.0, 2.0], [0.25, 0.0], [0.375, 40.0], [0.5, 5.0], [1.0, 20.0]],
    "color": [[0.0, 1.0, 1.0, 1.0], [0.5, 0.2, 0.6, 0.9], [1.0, 0.9, 0.1, 0.3]],
    "importance": [[0.0, 0.1], [0.625, 0.9], [1.0, 0.4]],
    "refraction": [[0.0, 1.0], [0.5, 1.3], [1.0, 1.1]],
})
SLOPE = {"extinction": 320.0, "importance": 0.8 / 0.625, "refraction": 0.6}   # max |f'| per unit u
SCALE = {"extinction": 1.0, "importance": 1e-2, "refraction": 1e-2}          # tolerance in TOL_TAU units


def true_average(attr: str, u0: float, u1: float) -> float:
    """Mean of the TF attribute over [u0, u1] by adaptive quadrature (the TF is held beyond [0, 1])."""
    f = lambda u: float(TF.evaluate(attr, np.clip(u, 0.0, 1.0)))
    lo, hi = min(u0, u1), max(u0, u1)
    kinks = [p for p in (0.0, 0.25, 0.375, 0.5, 0.625, 1.0) if lo < p < hi]
    val, _ = quad(f, lo, hi, points=kinks or None, limit=200, epsabs=1e-13, epsrel=1e-13)
    return val / (hi - lo)


def spec_value(attr: str, u0: float, u1: float) -> float:
    """SPEC Eq. 2: the segment average above ε, the point value f(u1) at or below it."""
    if abs(u1 - u0) > SPEC_EPSILON:
        return true_average(attr, u0, u1)
    return float(TF.evaluate(attr, np.clip(u1, 0.0, 1.0)))


def _segments():
    """(u0, u1) as float32-representable float64: on the steep ramp with |Δu| from just above ε
    to 9e-4 (where ε = 1e-3 would return point values), both directions, plus long, out-of-range
    and end-of-table segments (u = 1 and beyond exercise the last table cell)."""
    rng = np.random.default_rng(18)
    a = rng.uniform(0.26, 0.36, 64)
    du = rng.choice([-1.0, 1.0], 64) * rng.uniform(1.5e-4, 9e-4, 64)
    extra = np.array([[0.999, 1.0], [1.0, 0.9995], [0.98, 1.0], [1.0, 1.07], [0.3, 0.95],
                      [-0.1, 0.2], [1.0, 1.0], [0.9999, 1.0], [0.0, 0.0004], [0.5, 0.5],
                      # ends within a cell below the importance kink at 0.625, where a lookup
                      # one node too high integrates across the kink
                      [0.62490, 0.7], [0.3, 0.62485]])
    u0 = np.concatenate([a, extra[:, 0]]).astype(np.float32).astype(np.float64)
    u1 = np.concatenate([a + du, extra[:, 1]]).astype(np.float32).astype(np.float64)
    return u0, u1


def _expected(u0, u1):
    return {attr: np.array([spec_value(attr, a, b) for a, b in zip(u0, u1)]) for attr in SLOPE}


def _tau(alpha):
    return -np.log1p(-np.asarray(alpha, np.float64)) / D


def _check(got, want, u0, u1, tol):
    for attr in SLOPE:
        err = np.abs(got[attr] - want[attr])
        k = int(np.argmax(err))
        assert err[k] <= tol * SCALE[attr], (attr, u0[k], u1[k], got[attr][k], want[attr][k])


def test_numpy_reference_equals_quadrature():
    """The float64 reference, from tables of N nodes, matches quad to float64 accuracy."""
    u0, u1 = _segments()
    _, alpha, imp, ior = segment_reference(preintegrate(TF, N), u0, u1, np.full(u0.shape, D))
    _check({"extinction": _tau(alpha), "importance": imp, "refraction": ior}, _expected(u0, u1),
           u0, u1, 1e-7)


def test_drjit_segment_equals_quadrature(m):
    """The Dr.Jit kernel (float32) matches quad within the float32 budget of the module docstring."""
    u0, u1 = _segments()
    ptf = PreintegratedTF.bind(TF, resolution=N, value_range=(0.0, 1.0))
    _, alpha, imp, ior = ptf.segment(m.Float(u0), m.Float(u1), m.Float(D))
    got = {"extinction": _tau(np.array(alpha)), "importance": np.array(imp, np.float64),
           "refraction": np.array(ior, np.float64)}
    _check(got, _expected(u0, u1), u0, u1, TOL_TAU)


@pytest.mark.parametrize("du", [5e-5, -5e-5, 9.9e-5])
def test_below_epsilon_is_the_point_value_and_close_to_the_average(m, du):
    """At |Δu| ≤ ε the SPEC takes f(u1); that is within |f'| ε / 2 of the true average."""
    u0 = np.linspace(0.26, 0.36, 41).astype(np.float32).astype(np.float64)
    u1 = (u0 + du).astype(np.float32).astype(np.float64)
    ptf = PreintegratedTF.bind(TF, resolution=N, value_range=(0.0, 1.0))
    tau = _tau(np.array(ptf.segment(m.Float(u0), m.Float(u1), m.Float(D))[1]))
    point = TF.evaluate("extinction", u1)
    np.testing.assert_allclose(tau, point, atol=TOL_TAU)
    mean = np.array([true_average("extinction", a, b) for a, b in zip(u0, u1)])
    assert np.abs(tau - mean).max() <= SLOPE["extinction"] * SPEC_EPSILON / 2 + TOL_TAU


def test_long_segment_opacity_is_beer_lambert_of_the_quadrature(m):
    """α over a long segment is 1 − exp(−τ̄ d) with τ̄ the quad mean (Eq. 2), and c·α the
    quad mean of k̃ = τ c times d g(τ̄ d)."""
    u0, u1, d = 0.1, 0.9, 0.05
    tau = true_average("extinction", u0, u1)
    kt = quad(lambda u: float(TF.weighted_color(np.array([u]))[0, 0]), u0, u1,
              points=[0.25, 0.375, 0.5], limit=200, epsabs=1e-13)[0] / (u1 - u0)
    ptf = PreintegratedTF.bind(TF, resolution=N, value_range=(0.0, 1.0))
    ca, alpha, _, _ = ptf.segment(m.Float(u0), m.Float(u1), m.Float(d))
    assert float(np.array(alpha)[0]) == pytest.approx(-np.expm1(-tau * d), rel=1e-5)
    assert float(np.array(ca)[0][0]) == pytest.approx(kt * -np.expm1(-tau * d) / tau, rel=1e-5)
