"""Experiments 1 and 2 of issue 13 run as studies (CPU size), their physics held against formulas
derived from the SPEC alone, and each shown to fail for a broken Eq. 1.

The references: pinhole geometry (a real point at ``Q`` seen from ``C`` appears on the screen at
``C + (Q - C) C_z / (C_z - Q_z)``), the HPO screen height ``V_y + (Q_y - V_y) V_z / (V_z - Q_z)``
and the compressed depth ``Z' = h Q_z V_z / (V_z - (1 - h) Q_z)``; the last is checked here
against a brute-force construction from Eq. 1 as SPEC §2 writes it (a dense projector row, the
beam of each that reaches each eye, two eyes' lines of sight crossed), written out in this file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lfsim.study import metrics_depth as md
from lfsim.study import metrics_parallax as mp

STUDIES = Path(__file__).resolve().parents[2] / "experiments" / "studies"


# -- exact answers, no rendering --------------------------------------------------------------
def test_feature_volume_file_is_the_known_answer():
    """features.npy (the studies' source) is exactly what feature_volume() builds."""
    stored = np.load(STUDIES / "features.npy")
    assert stored.dtype == np.uint8 and np.array_equal(stored, mp.feature_volume())
    # each blob's brightness-weighted centroid is the feature (index -> display by the SPEC's
    # placement frame: the model cube centred at the origin, SCALE m on a side)
    vox = mp.SCALE / mp.SHAPE[0]
    zz, yy, xx = np.meshgrid(*(np.arange(n) + 0.5 for n in mp.SHAPE), indexing="ij")
    for f in mp.FEATURES:
        centre = (f + mp.SCALE / 2) / vox                          # (x, y, z) voxels
        near = (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 + (zz - centre[2]) ** 2 < 25
        w = stored * near
        got = np.array([(w * a).sum() / w.sum() for a in (xx, yy, zz)])
        np.testing.assert_allclose(got * vox - mp.SCALE / 2, f, atol=0.1 * vox)


def _brute_force_depth(q, h, v, eye_l, eye_r, n_centres=20001):
    """The depth two eyes perceive a point ``q`` at, from Eq. 1 directly (seen from above).

    A dense row of centres ``E`` at z = -1.7 m; for each screen point ``P`` along x, the centre
    whose beam through ``P`` reaches the eye (``E``, ``P``, eye collinear); its Eq. 1 ray
    ``O -> P`` with ``O_x = (1-h) V_x + h (E_x + (P_x - E_x) / (P_z - E_z) (V_z - E_z))``; the
    eye sees ``q`` at the ``P`` whose ray passes through ``q`` (found by root bracketing).
    Then the two lines of sight eye -> P are crossed.
    """
    px = np.linspace(-0.8, 0.8, n_centres)

    def seen_at(eye):
        ez = -1.7
        ex = px + (px - eye[0]) * (0 - ez) / (eye[1] - 0)          # centre behind P on eye's line
        ox = (1 - h) * v[0] + h * (ex + (px - ex) / (0 - ez) * (v[1] - ez))
        x_at_q = px + (ox - px) * q[1] / v[1]                      # the ray O -> P at z = q_z
        f = x_at_q - q[0]
        k = np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:]))[0]
        return px[k] - f[k] * (px[k + 1] - px[k]) / (f[k + 1] - f[k])

    p_l, p_r = seen_at(eye_l), seen_at(eye_r)
    s_l, s_r = (eye_l[0] - p_l) / eye_l[1], (eye_r[0] - p_r) / eye_r[1]
    return (p_r - p_l) / (s_l - s_r)


@pytest.mark.parametrize("h", [0.0, 0.25, 0.5, 0.75, 1.0])
def test_compressed_depth_against_eq1_brute_force(h):
    v = (0.0, 2.0)
    for q_z in (-0.3, -0.1, 0.15, 0.3):
        for eye_z, x in ((1.8, 0.0), (2.6, 0.1), (3.0, -0.3)):
            eyes = ((x - 0.0315, eye_z), (x + 0.0315, eye_z))
            got = _brute_force_depth((0.05, q_z), h, v, *eyes)
            assert md.compressed_depth(q_z, h, v[1]) == pytest.approx(got, abs=1e-6)
    # and the triangulation helper against the same crossing
    assert md.triangulate((-0.03, 2.0), 0.01, (0.03, 2.0), -0.01) == pytest.approx(
        2.0 * 0.02 / (0.02 + 0.06))


def test_locate_finds_blobs_where_drawn():
    """A synthetic view of two Gaussian spots at known screen points: located to < 0.2 mm."""
    from lfsim.observer import EyeCamera

    cam = EyeCamera((0.1, 0.05, 2.0), resolution=(220, 150), fov_x_deg=22.0)
    xy = mp.screen_points(cam, (1.6, 0.9))
    spots = np.array([[-0.2, 0.1], [0.15, -0.08]])
    img = sum(np.exp(-((xy[..., 0] - s[0]) ** 2 + (xy[..., 1] - s[1]) ** 2) / (2 * 0.012 ** 2))
              for s in spots)
    got = mp.locate(np.repeat(img[..., None], 3, -1), cam, (1.6, 0.9), spots + 0.02)
    np.testing.assert_allclose(got, spots, atol=2e-4)
    assert np.isnan(mp.locate(np.zeros_like(xy[..., :1].repeat(3, -1)), cam, (1.6, 0.9),
                              spots)).all()


# -- the experiments --------------------------------------------------------------------------
def _run(name: str, out: Path, sweep_h=None):
    """Run ``experiments/studies/NAME.toml`` in this process (so monkeypatches reach the
    renderer) into ``out``; ``sweep_h`` replaces the h axis. Returns the Dataset and the spec."""
    import tomllib

    from lfsim.study import run_study
    from lfsim.study.spec import parse_study
    from lfsim.study.tasks import close_renderers

    path = STUDIES / f"{name}.toml"
    doc = tomllib.loads(path.read_text())
    if sweep_h is not None:
        doc["sweep"]["observer.h"] = sweep_h
    spec = parse_study(doc, path)
    try:
        return run_study(spec, out, workers=0, progress=False), spec
    finally:
        close_renderers()


@pytest.fixture
def h_forced(monkeypatch):
    """A broken Eq. 1: the light field's rays built with a fixed ``h``, whatever the display's."""
    import lfsim.display_model.lightfield as lf

    def force(h):
        real = lf.generate_rays
        monkeypatch.setattr(lf, "generate_rays", lambda display, *a, **k:
                            real(dataclasses.replace(display, h=h), *a, **k))
    return force


def _checks_pass(ds, spec) -> list:
    from lfsim.study.checks import evaluate_checks

    return [r for r in evaluate_checks(ds, spec) if not r.passed]


@pytest.mark.slow
def test_parallax_experiment(tmp_path, backend_name):
    ds, spec = _run("parallax", tmp_path / "out")
    assert _checks_pass(ds, spec) == []
    ds = ds.squeeze("observer_h")                                  # the one h: 1
    assert (ds["features_found"] == len(mp.FEATURES)).all()
    assert float(ds["parallax_h_error"]) < 0.02                    # horizontal: pinhole
    # the largest slope is the pinhole one of the nearest feature, -Q_z / (C_z - Q_z)
    assert float(ds["parallax_h_slope_max"]) == pytest.approx(0.3 / 1.7, rel=0.02)
    assert float(ds["parallax_v_ratio"]) < 0.02                    # vertical: none
    assert float(ds["parallax_v_offset"]) < 1e-3                   # at Eq. 1's height
    # the stored positions: the on-axis eye sees each feature where a pinhole at V does
    centre = int(np.flatnonzero((ds["eye_x"].values.ravel() == 0)
                                & (ds["eye_y"].values.ravel() == 0))[0])
    for k, (x, y, z) in enumerate(mp.FEATURES):
        t = 2.0 / (2.0 - z)
        assert float(ds[f"screen_x_f{k}"].isel(observer=centre, eye=0)) == pytest.approx(
            x * t, abs=1e-3)
        assert float(ds[f"screen_y_f{k}"].isel(observer=centre, eye=0)) == pytest.approx(
            y * t, abs=1e-3)
    assert (tmp_path / "out" / "report.html").is_file()
    assert (tmp_path / "out" / "plots" / "parallax_0.png").is_file()


@pytest.mark.slow
def test_parallax_experiment_fails_for_eq1_without_h(tmp_path, backend_name, h_forced):
    h_forced(0.0)                   # h dropped from Eq. 1: every ray starts at V (one view)
    ds, spec = _run("parallax", tmp_path / "out")
    assert any(r.classname.startswith("horizontal parallax") for r in _checks_pass(ds, spec))
    assert float(ds["parallax_h_error"].squeeze()) > 0.5


@pytest.mark.slow
def test_depth_compression_experiment(tmp_path, backend_name):
    ds, spec = _run("depth", tmp_path / "out")
    assert _checks_pass(ds, spec) == []
    assert float(ds["depth_error"].max()) < 0.05
    # the depths themselves against the curve, computed here from the true depths
    for k in range(len(mp.FEATURES)):
        q_z = float(ds[f"true_depth_f{k}"].isel(observer_h=0, observer=0))
        assert q_z == pytest.approx(mp.FEATURES[k, 2], abs=1e-9)
        for h in ds["observer_h"].values:
            seen = ds[f"perceived_depth_f{k}"].sel(observer_h=h).values
            np.testing.assert_allclose(seen, h * q_z * 2.0 / (2.0 - (1 - h) * q_z),
                                       atol=0.05 * 0.3)
    assert (tmp_path / "out" / "plots" / "depth_compression.png").is_file()


@pytest.mark.slow
def test_depth_experiment_fails_when_h_is_ignored(tmp_path, backend_name, h_forced):
    h_forced(1.0)                   # h ignored: full parallax whatever h says
    ds, spec = _run("depth", tmp_path / "out", sweep_h=[0.5])
    assert float(ds["depth_error"].max()) > 0.2
    assert _checks_pass(ds, spec)
