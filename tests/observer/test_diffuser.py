"""The holographic diffuser: profile widths, energy conservation, sampling vs density (chi^2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.observer.diffuser import Diffuser, lobe, profile_1d, register


def test_config_validation_and_repr(small):
    d = Diffuser.for_display(small)
    assert d.horizontal_fwhm_deg == small.angular_accuracy_deg
    assert "gaussian" in repr(d) and f"{small.angular_accuracy_deg:g} deg" in repr(d)
    for bad in ({"horizontal_fwhm_deg": 0.0}, {"horizontal_fwhm_deg": float("nan")},
                {"horizontal_fwhm_deg": 180.0},
                {"horizontal_fwhm_deg": 1.0, "vertical_fwhm_deg": 180.0},
                {"horizontal_fwhm_deg": 1.0, "profile": "cauchy"},
                {"horizontal_fwhm_deg": 1.0, "transmittance": 1.5}):
        with pytest.raises(LfsimError):
            Diffuser(**bad)


@pytest.mark.parametrize("profile", ["gaussian", "box"])
def test_profile_fwhm_and_unit_area(backend_name, profile):
    from lfsim.backend import array_module
    m = array_module()
    w = 0.05
    x = np.linspace(-0.2, 0.2, 400001)
    p = np.asarray(profile_1d(m.Float(x), w, profile))
    assert abs(np.trapezoid(p, x) - 1.0) < 1e-3
    peak = np.asarray(profile_1d(m.Float([0.0, 0.4999 * w, 0.5001 * w]), w, profile))
    if profile == "gaussian":
        assert np.allclose(peak[1:] / peak[0], 0.5, atol=1e-3)
    else:
        assert peak[1] == peak[0] and peak[2] == 0


@pytest.mark.parametrize("profile", ["gaussian", "box"])
@pytest.mark.parametrize("incidence_deg", [(0.0, 0.0), (25.0, -10.0)])
def test_lobe_conserves_energy_over_the_sphere(backend_name, profile, incidence_deg):
    """Integrate f |cos θ_out| over the outgoing hemisphere in spherical coordinates (not in the
    slope plane the model is built in): it must equal the transmittance."""
    from lfsim.backend import array_module
    m = array_module()
    d = Diffuser(horizontal_fwhm_deg=6.0, vertical_fwhm_deg=40.0, profile=profile,
                 transmittance=0.9)
    ah, av = (math.radians(a) for a in incidence_deg)
    d_in = np.array([math.tan(ah), math.tan(av), 1.0])
    n_t, n_p = 1000, 2000
    th = (np.arange(n_t) + 0.5) * (math.pi / 2) / n_t
    ph = (np.arange(n_p) + 0.5) * (2 * math.pi) / n_p
    T, P = np.meshgrid(th, ph, indexing="ij")
    out = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    f = np.asarray(lobe(d, m.Array3f(*[m.Float(np.full(len(out), c)) for c in d_in]),
                        m.Array3f(out.T.astype(np.float32))))
    dw = (math.pi / 2 / n_t) * (2 * math.pi / n_p) * np.sin(T).ravel()
    total = float(np.sum(f * out[:, 2] * dw))
    assert total == pytest.approx(0.9, rel=3e-3)
    # nothing goes back towards the projectors
    f_back = np.asarray(lobe(d, m.Array3f(0.0, 0.0, 1.0), m.Array3f(0.1, 0.0, -1.0)))
    assert np.all(f_back == 0)


def _bsdf(mi, **kw):
    register()
    return mi.load_dict({"type": "holographic_diffuser", **kw})


@pytest.mark.parametrize("profile", ["gaussian", "box"])
@pytest.mark.parametrize("wi", [[0.0, 0.0, 1.0], [0.35, -0.2, 0.915]])
def test_sampling_matches_pdf_chi2(mitsuba, profile, wi):
    """Mitsuba's own chi^2 BSDF test (mitsuba.chi2), with lobes wide enough for its grid."""
    import mitsuba.chi2 as chi2
    register()
    wi = [float(c) for c in np.asarray(wi) / np.linalg.norm(wi)]
    bsdf = {"type": "holographic_diffuser", "horizontal_fwhm": 25.0, "vertical_fwhm": 50.0,
            "profile": profile}
    sample_func, pdf_func = chi2.BSDFAdapter("holographic_diffuser", bsdf, wi=wi)
    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample_func,
                              pdf_func=pdf_func, sample_dim=3, sample_count=400_000, res=101,
                              ires=4 if profile == "gaussian" else 64)  # box: sharp edges
    assert test.run(), test.messages


def test_sample_weight_is_eval_over_pdf(mitsuba):
    import drjit as dr
    mi = mitsuba
    bsdf = _bsdf(mi, horizontal_fwhm=0.8, vertical_fwhm=60.0)
    n = 1000
    rng = np.random.default_rng(1)
    si = dr.zeros(mi.SurfaceInteraction3f, n)
    wi = np.array([0.3, 0.1, 0.95]) / np.linalg.norm([0.3, 0.1, 0.95])
    si.wi = mi.Vector3f(*[float(c) for c in wi])
    ctx = mi.BSDFContext()
    bs, w = bsdf.sample(ctx, si, mi.Float(rng.random(n)), mi.Point2f(rng.random((2, n))))
    value, pdf = bsdf.eval_pdf(ctx, si, bs.wo)
    assert np.all(np.asarray(bs.wo.z) < 0)                       # transmitted
    assert np.allclose(np.asarray(pdf), np.asarray(bs.pdf), rtol=1e-4)
    assert np.allclose(np.asarray(w.x), np.asarray(value.x) / np.asarray(pdf), rtol=1e-4)
    # reflection is zero
    assert np.all(np.asarray(bsdf.eval(ctx, si, mi.Vector3f(0.0, 0.0, 1.0)).x) == 0)


def test_plugin_rejects_unknown_property(mitsuba):
    with pytest.raises(Exception, match="unknown propert"):
        _bsdf(mitsuba, horizontal_fwhm=1.0, vertcal_fwhm=30.0)


def test_chi2_rejects_a_wrong_density(mitsuba):
    """The chi^2 harness has teeth: a density tilted by (1 + 0.3 wo.x) is rejected."""
    import mitsuba.chi2 as chi2
    register()
    bsdf = {"type": "holographic_diffuser", "horizontal_fwhm": 25.0, "vertical_fwhm": 50.0}
    sample_func, pdf_func = chi2.BSDFAdapter("holographic_diffuser", bsdf, wi=[0.0, 0.0, 1.0])
    test = chi2.ChiSquareTest(domain=chi2.SphericalDomain(), sample_func=sample_func,
                              pdf_func=lambda wo, *a: pdf_func(wo, *a) * (1 + 0.3 * wo.x),
                              sample_dim=3, sample_count=400_000, res=101)
    import os
    import tempfile
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:       # a failing run writes chi2_data.py here
        os.chdir(tmp)
        try:
            assert not test.run(quiet=True)
        finally:
            os.chdir(cwd)


def test_field_of_view_cut_off(mitsuba):
    """With fov_deg the screen emits nothing beyond +-FOV/2 (horizontal angle of the outgoing
    direction), in the plain Dr.Jit lobe and in the Mitsuba plugin; inside, the lobe is unchanged."""
    import drjit as dr
    mi = mitsuba
    d = Diffuser(horizontal_fwhm_deg=10.0, fov_deg=50.0)
    assert Diffuser.for_display(_display()).fov_deg == 50.0 and "FOV 50 deg" in repr(d)
    with pytest.raises(LfsimError, match="fov_deg"):
        Diffuser(horizontal_fwhm_deg=1.0, fov_deg=180.0)
    free = Diffuser(horizontal_fwhm_deg=10.0)
    out_deg = np.array([20.0, 24.9, 25.1, 30.0])
    # beams arrive along the outgoing directions: the lobe's peak, non-zero without the cut
    a = np.tan(np.radians(out_deg))
    d_out = mi.Vector3f(mi.Float(a), 0.0, 1.0)
    cut, ref = np.asarray(lobe(d, d_out, d_out)), np.asarray(lobe(free, d_out, d_out))
    assert np.all(ref > 0)
    np.testing.assert_array_equal(cut, np.where(out_deg <= 25.0, ref, 0.0))
    bsdf = _bsdf(mi, horizontal_fwhm=10.0, vertical_fwhm=60.0, fov=50.0)
    si = dr.zeros(mi.SurfaceInteraction3f, 4)
    si.wi = dr.normalize(mi.Vector3f(mi.Float(a), 0.0, 1.0))         # towards the eye
    wo = dr.normalize(mi.Vector3f(mi.Float(-a), 0.0, -1.0))          # towards the projector
    val = np.asarray(bsdf.eval(mi.BSDFContext(), si, wo).x)
    assert np.all(val[:2] > 0) and np.all(val[2:] == 0)


def _display():
    from lfsim.display_model import Display
    return Display.preset()
