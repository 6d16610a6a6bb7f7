"""Pre-integration (SPEC Eq. 2): tables against quadrature, the Dr.Jit record against the NumPy
reference, Beer–Lambert, the τ → 0 limit, and updates without recompiling.

The switch ε is the SPEC's (Eq. 2), not read from the module, so a changed ε in the code fails the
quadrature tests here. The Dr.Jit-vs-NumPy comparisons share the tables by design (they test the
float32 kernel against the float64 reference of the same tables); the kernel's independent check
against quadrature of the TF is ``test_preintegration_quadrature.py``."""

from __future__ import annotations

import drjit as dr
import numpy as np
import pytest
from scipy.integrate import quad

from lfsim import backend
from lfsim.errors import LfsimError
from lfsim.renderer import PreintegratedTF, TransferFunction, preintegrate, segment_reference

#: control points on the nodes of a 1025-node table, so the table interpolant *is* the TF
ON_NODES = TransferFunction.from_dict({
    "extinction": [[0.0, 0.0], [0.25, 0.0], [0.375, 40.0], [0.5, 5.0], [1.0, 20.0]],
    "color": [[0.0, 1.0, 1.0, 1.0], [0.5, 0.2, 0.6, 0.9], [1.0, 0.9, 0.1, 0.3]],
    "importance": [[0.0, 0.1], [0.625, 0.9], [1.0, 0.4]],
    "refraction": [[0.0, 1.0], [0.5, 1.3], [1.0, 1.1]],
})
ATTRS = ("extinction", "importance", "refraction")
SPEC_EPSILON = 1e-4     # SPEC §3, Eq. 2 (the switch the code must implement; not imported from it)


@pytest.fixture(scope="module")
def m(backend_name):
    return backend.array_module()


def _average_quad(tf, attr, u0, u1):
    """Exact mean of one attribute (the TF itself, held beyond [0, 1]) over [u0, u1] by quad."""
    lo, hi = min(u0, u1), max(u0, u1)
    kinks = [p for p in tf.breakpoints() if lo < p < hi]
    val, _ = quad(lambda u: tf.evaluate(attr, u), lo, hi, points=kinks or None, limit=200,
                  epsabs=1e-12, epsrel=1e-12)
    return val / (hi - lo)


def _random_segments(rng, n, lo=-0.2, hi=1.2):
    """Random (u0, u1): long, short, tiny (< ε), zero-length and reversed ones, some outside [0, 1]."""
    u0 = rng.uniform(lo, hi, n)
    du = rng.choice([-1, 1], n) * np.exp(rng.uniform(np.log(1e-7), np.log(1.0), n))
    du[: n // 10] = 0.0
    return u0, u0 + du


def test_running_integral_is_exact_at_the_nodes():
    t = preintegrate(ON_NODES, 1025)
    for j in (0, 1, 300, 384, 700, 1024):
        u = j / 1024
        expect, _ = quad(lambda x: ON_NODES.evaluate("extinction", x), 0, u, points=[0.25, 0.375, 0.5],
                         limit=200, epsabs=1e-12)
        assert t.kt_integral[j, 3] == pytest.approx(expect, abs=1e-10)


def test_segment_averages_equal_quadrature():
    """Importance and refraction come back as segment averages; compare them (and α, which
    inverts to τ_i) with quad for long, short, tiny, reversed and out-of-range segments."""
    tables = preintegrate(ON_NODES, 1025)
    rng = np.random.default_rng(1)
    u0, u1 = _random_segments(rng, 300)
    d = np.full(u0.shape, 1e-3)
    _, alpha, imp, ior = segment_reference(tables, u0, u1, d)
    got = {"extinction": -np.log1p(-alpha) / d, "importance": imp, "refraction": ior}
    for k in range(len(u0)):
        for attr in ATTRS:
            if abs(u1[k] - u0[k]) > SPEC_EPSILON:
                want = _average_quad(ON_NODES, attr, u0[k], u1[k])
            else:                                           # SPEC Eq. 2: the point value
                want = float(ON_NODES.evaluate(attr, np.clip(u1[k], 0, 1)))
            assert got[attr][k] == pytest.approx(want, rel=1e-8, abs=1e-8), (attr, u0[k], u1[k])


def test_tiny_segments_approach_the_true_average():
    """The |Δu| ≤ ε switch costs at most |f'| ε / 2 against the true segment average."""
    tables = preintegrate(ON_NODES, 1025)
    u0 = np.linspace(0.01, 0.99, 97)
    for du in (9e-5, -9e-5, 1.1e-4, -1.1e-4):
        _, _, imp, _ = segment_reference(tables, u0, u0 + du, np.ones_like(u0))
        want = [_average_quad(ON_NODES, "importance", a, a + du) for a in u0]
        slope = 0.8 / 0.625
        np.testing.assert_allclose(imp, want, atol=slope * SPEC_EPSILON / 2 + 1e-12)


def test_control_points_off_the_nodes_cost_little():
    """A preset with control points between nodes: 4096 nodes keep averages within 1e-3 of τ_max."""
    tf = TransferFunction.preset("ct_bone")
    tables = preintegrate(tf)
    rng = np.random.default_rng(2)
    u0, u1 = _random_segments(rng, 60)
    _, alpha, _, _ = segment_reference(tables, u0, u1, np.full(u0.shape, 1e-4))
    tau = -np.log1p(-alpha) / 1e-4
    for k in np.flatnonzero(np.abs(u1 - u0) > 1e-3):
        assert tau[k] == pytest.approx(_average_quad(tf, "extinction", u0[k], u1[k]), abs=0.4)


def _constant(tau, rgb=(0.2, 0.5, 0.9)):
    return TransferFunction.from_dict({"extinction": [[0.0, tau]], "color": [[0.0, *rgb]]})


@pytest.mark.parametrize("tau", [0.0, 1e-9, 1e-4, 0.5, 3.0, 250.0])
def test_constant_extinction_follows_beer_lambert(m, tau):
    """α = 1 − exp(−τ d) and c·α = c (1 − exp(−τ d)) (→ k̃ d = τ c d as τ → 0), no NaN."""
    rgb = np.array([0.2, 0.5, 0.9])
    d = np.array([0.0, 1e-6, 1e-3, 0.01, 0.1, 0.4, 1.0, 2.0, 50.0])
    s0 = np.linspace(0, 1, d.size)
    s1 = s0[::-1].copy()
    alpha_want = -np.expm1(-tau * d)
    ca_want = rgb * alpha_want[:, None]
    if tau < 1e-3:                                          # the limit k̃ d, to O(τ d)
        np.testing.assert_allclose(ca_want, tau * rgb * d[:, None], rtol=tau * d.max(), atol=0)

    ca, alpha, _, _ = segment_reference(preintegrate(_constant(tau), 64), s0, s1, d)
    np.testing.assert_allclose(alpha, alpha_want, rtol=1e-12, atol=0)
    np.testing.assert_allclose(ca, ca_want, rtol=1e-9, atol=0)

    ptf = PreintegratedTF.bind(_constant(tau), resolution=64)
    ca, alpha, _, _ = ptf.segment(m.Float(s0), m.Float(s1), m.Float(d))
    ca, alpha = np.array(ca).T, np.array(alpha)
    assert np.all(np.isfinite(ca)) and np.all(np.isfinite(alpha))
    np.testing.assert_allclose(alpha, alpha_want, rtol=2e-6, atol=0)
    np.testing.assert_allclose(ca, ca_want, rtol=2e-6, atol=0)


def test_opacity_series_joins_the_direct_formula(m):
    """g(x) switches from its series to (1 − e^{−x})/x at x = 0.1: no step there."""
    ptf = PreintegratedTF.bind(_constant(1.0), resolution=16)
    d = np.linspace(0.09, 0.11, 2001)
    ca, alpha, _, _ = ptf.segment(m.Float(np.zeros_like(d)), m.Float(np.zeros_like(d)), m.Float(d))
    np.testing.assert_allclose(np.array(alpha), -np.expm1(-d), rtol=1e-6)    # float32 1 − e^{−x}
    np.testing.assert_allclose(np.array(ca)[0], 0.2 * -np.expm1(-d), rtol=1e-6)


def _compare_with_reference(m, tf, s0, s1, d, value_range):
    ptf = PreintegratedTF.bind(tf, value_range=value_range)
    got = ptf.segment(m.Float(s0), m.Float(s1), m.Float(d))
    got = [np.array(got[0]).T, *(np.array(g) for g in got[1:])]
    s0, s1 = (np.asarray(m.Float(s), np.float64) for s in (s0, s1))   # compare at float32 inputs
    want = segment_reference(preintegrate(tf), s0, s1, d, value_range=value_range)
    du = np.abs(s1 - s0) / (value_range[1] - value_range[0])
    keep = np.abs(du / SPEC_EPSILON - 1) > 1e-3      # float32 and float64 may take different sides of ε
    for k, (g, w) in enumerate(zip(got, want)):
        assert np.all(np.isfinite(g))
        np.testing.assert_allclose(g[keep], w[keep], atol=3e-6, rtol=2e-5, err_msg=f"output {k}")
    assert keep.mean() > 0.99


@pytest.mark.parametrize("name", ["ct_bone", "mri_head", "transparent"])
def test_drjit_equals_numpy_reference(m, name):
    rng = np.random.default_rng(3)
    u0, u1 = _random_segments(rng, 20000)
    vr = (-1000.0, 3000.0)
    s0, s1 = vr[0] + u0 * 4000.0, vr[0] + u1 * 4000.0
    d = np.exp(rng.uniform(np.log(1e-5), np.log(0.5), u0.size))
    _compare_with_reference(m, TransferFunction.preset(name), s0, s1, d, vr)


def test_drjit_equals_numpy_on_a_real_ct(m, real_volume):
    """Segments between neighbouring voxels along x of headsq (many equal neighbours: Δs = 0)."""
    vol = np.asarray(real_volume("headsq")[::4], np.float64)
    s0, s1 = vol[..., :-1].ravel(), vol[..., 1:].ravel()
    d = np.full(s0.shape, 1.0 / max(vol.shape))          # one voxel, longest edge = 1
    _compare_with_reference(m, TransferFunction.preset("ct_soft"), s0, s1, d, (vol.min(), vol.max()))


def _traced_run(m, ptf, s0, s1):
    """Run a small loop kernel over ``ptf``; return its result and the JIT kernels launched."""
    with dr.scoped_set_flag(dr.JitFlag.KernelHistory):
        i, acc = m.UInt32(0), m.Float(0)

        def body(i, acc):
            ca, alpha, imp, ior = ptf.segment(s0 + m.Float(i), s1, m.Float(0.01))
            return i + 1, acc + ca.x + alpha + imp + ior

        i, acc = dr.while_loop((i, acc), lambda i, acc: i < 4, body)
        dr.eval(acc)
        kernels = [k for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT]
    return np.array(acc), kernels


def test_update_changes_results_without_recompiling(m):
    s0, s1 = m.Float(np.linspace(0, 2000, 1000)), m.Float(np.linspace(50, 1800, 1000))
    ptf = PreintegratedTF.bind(TransferFunction.preset("ct_bone"), value_range=(0, 2000))
    first, k1 = _traced_run(m, ptf, s0, s1)
    results = [first]
    for name, vr in (("transparent", (0, 2000)), ("mri_head", (-100, 2500))):
        ptf.update(TransferFunction.preset(name), value_range=vr)
        out, k2 = _traced_run(m, ptf, s0, s1)
        assert len(k1) == len(k2) == 1
        assert k2[0]["hash"] == k1[0]["hash"] and k2[0]["cache_hit"], "the update recompiled"
        assert not np.allclose(out, results[-1])
        results.append(out)
    ptf.update(TransferFunction.preset("ct_bone"), value_range=(0, 2000))
    np.testing.assert_array_equal(_traced_run(m, ptf, s0, s1)[0], first)


def test_frozen_function_sees_updates(m):
    """The record is a PyTree: a dr.freeze-d function taking it as an argument replays correctly."""
    @dr.freeze
    def opacity(ptf, s0, s1, d):
        return ptf.segment(s0, s1, d)[1]

    s0, s1, d = m.Float(np.linspace(0, 1, 64)), m.Float(np.linspace(1, 0, 64)), m.Float(0.1)
    ptf = PreintegratedTF.bind(TransferFunction.preset("moderately_opaque"))
    for name in ("moderately_opaque", "transparent", "ct_soft"):
        ptf.update(TransferFunction.preset(name))
        want = segment_reference(preintegrate(ptf.tf), np.array(s0), np.array(s1), np.full(64, 0.1))[1]
        np.testing.assert_allclose(np.array(opacity(ptf, s0, s1, d)), want, rtol=1e-5, atol=1e-7)


def test_bind_rejects_bad_input(m):
    tf = TransferFunction.preset("transparent")
    with pytest.raises(LfsimError, match="resolution"):
        PreintegratedTF.bind(tf, resolution=1)
    with pytest.raises(LfsimError, match="lo < hi"):
        PreintegratedTF.bind(tf, value_range=(5, 5))
    with pytest.raises(LfsimError, match="TransferFunction"):
        PreintegratedTF.bind({"extinction": [[0, 1]]})
    ptf = PreintegratedTF.bind(tf, value_range=(0, 255))
    assert repr(ptf) == ("PreintegratedTF(tf='transparent', resolution=4096, value_range=(0, 255), "
                         f"float_type={m.__name__}.Float)")


def test_tables_are_uploaded_from_64_byte_aligned_memory():
    """Dr.Jit (LLVM) writes a mapped NumPy buffer's alignment into the kernel, so an update from an
    unaligned buffer would be a new kernel; the upload helper must always align."""
    from lfsim.renderer._device import aligned
    for n in (1, 3, 17, 4096, 16384):
        for dtype in (np.float32, np.float64):
            src = np.arange(n, dtype=np.float64)[1:] if n > 1 else np.ones(1)
            out = aligned(src, dtype)
            assert out.ctypes.data % 64 == 0 and out.dtype == dtype
            np.testing.assert_array_equal(out, src.astype(dtype))


def test_carried_colour_lookup_equals_reading_the_table_again(m):
    """segment_from with the last segment's end lookup gives bit for bit what segment gives from
    the scalars alone, along a chain of segments (out-of-range and equal scalars included)."""
    ptf = PreintegratedTF.bind(TransferFunction.preset("moderately_opaque"), value_range=(0, 255))
    rng = np.random.default_rng(8)
    chain = np.concatenate([rng.uniform(-30, 285, 40), [7.0, 7.0, 300.0, -5.0]])
    prev = ptf.colour_lookup(m.Float(chain[0]))
    d = m.Float(0.01)
    for s0, s1 in zip(chain[:-1], chain[1:]):
        fresh = ptf.segment(m.Float(s0), m.Float(s1), d)
        carried, prev = ptf.segment_from(m.Float(s0), prev, m.Float(s1), d)
        for a, b in zip(fresh[:2], carried[:2]):
            np.testing.assert_array_equal(np.array(a), np.array(b))
