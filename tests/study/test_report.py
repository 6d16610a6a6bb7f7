"""The study report: plots and findings from a synthetic result Dataset, the page in headless
Chromium (no console errors, no failed requests, every image decoded, a screenshot with plots).

The Dataset follows the layout of :mod:`lfsim.study` (b) and is built here from a known model
(PSNR rises with the projector count, the angular share falls with it), so the generated sentences
can be checked against what the model says they must report.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from lfsim.study import report
from lfsim.study.spec import parse_study

REPO = Path(__file__).resolve().parents[2]
CHROMIUM = Path("/usr/bin/chromium")
COUNTS = [24, 48, 96]
HS = [0.5, 1.0]


def _study(tmp_path: Path):
    doc = {"name": "report_test",
           "volume": {"source": str(REPO / "data" / "embryo" / "embryo.slc")},
           "display": {"preset": "small"},
           "sweep": {"projectors.count": COUNTS, "observer.h": HS},
           "observers": {"kind": "grid", "x": [-0.2, 0.0, 0.2], "z": [1.8, 2.2]},
           "metrics": ["psnr", "ssim", "breakdown"],
           "checks": [{"metric": "psnr", "min": 21.0}]}
    study_file = tmp_path / "report_test.toml"
    study_file.write_text("# a study for the report test\nname = \"report_test\"\n")
    return parse_study(doc, study_file)


def _dataset(angular_falls: bool = True) -> xr.Dataset:
    """Results of a 3 x 2 sweep over a 3 x 2 observer grid, one eye, from a known model."""
    rng = np.random.default_rng(0)
    n_obs = 6
    px = np.tile([-0.2, 0.0, 0.2], 2)
    pz = np.repeat([1.8, 2.2], 3)
    count = np.array(COUNTS, float)[:, None, None, None]
    h = np.array(HS)[None, :, None, None]
    x = px[None, None, :, None]
    shape = (len(COUNTS), len(HS), n_obs, 1)
    psnr = 18 + 0.05 * count + 2 * h - 10 * x ** 2 + rng.normal(0, 0.1, shape)
    ang = (0.02 - 0.0001 * count if angular_falls else 0.005 + 0.0001 * count) * np.ones(shape)
    geo = 0.004 * (1.1 - h) * np.ones(shape)
    spa = 0.003 * np.ones(shape)
    cov = -0.0002 * np.ones(shape)                 # a negative share (a part cancelling another)
    dims = ("projectors_count", "observer_h", "observer", "eye")
    cfg = ("projectors_count", "observer_h")
    ds = xr.Dataset(
        {"psnr": (dims, psnr), "ssim": (dims, np.clip(psnr / 40, 0, 1)),
         "mse": (dims, ang + geo + spa + cov), "share_geometric": (dims, geo),
         "share_spatial": (dims, spa), "share_angular": (dims, ang), "share_coverage": (dims, cov),
         "done": (cfg, np.ones(shape[:2], bool)), "frames": (cfg, np.full(shape[:2], 3.0)),
         "render_seconds": (cfg, np.full(shape[:2], 1.5)),
         "task_seconds": (cfg, np.full(shape[:2], 2.0))},
        coords={"projectors_count": COUNTS, "observer_h": HS, "observer": np.arange(n_obs),
                "eye": ["centre"], "position_x": ("observer", px),
                "position_y": ("observer", np.zeros(n_obs)), "position_z": ("observer", pz),
                "ipd": ("observer", np.full(n_obs, 0.063)),
                "pupil": ("observer", np.zeros(n_obs))},
        attrs={"config_dims": list(cfg), "store_digest": "ab" * 32, "lfsim_version": "test",
               "backend": "llvm", "metrics": ["psnr", "ssim", "breakdown"]})
    return ds


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """One report of the synthetic Dataset (plots are the slow part): its folder."""
    out = tmp_path_factory.mktemp("report")
    report.write_report(_dataset(), _study(out), out)
    return out


# -- plots and findings ---------------------------------------------------------------------
@pytest.mark.slow                   # ten figures, PNG and SVG: ~15 s on a busy 2-core CPU
def test_plots_written_as_png_and_svg(written):
    page = written / "report.html"
    stems = {p.stem for p in (written / "plots").glob("*.png")}
    assert stems == {p.stem for p in (written / "plots").glob("*.svg")}
    assert {"psnr_vs_projectors_count", "psnr_vs_observer_h", "ssim_vs_projectors_count",
            "zone_psnr", "breakdown"} <= stems
    assert not (written / ".plots.tmp").exists()
    text = page.read_text()
    assert "http://" not in text and "https://" not in text and "<script" not in text
    assert text.count("data:image/png;base64,") == len(stems)
    assert "ab" * 32 in text                                   # the store digest
    assert "a study for the report test" in text               # the study file's text
    rows = report.check_rows(_dataset(), _study(written))
    assert f"{sum(r[2] == 'pass' for r in rows)} of {len(rows)} passed" in text
    for pkg in ("numpy", "drjit", "mitsuba", "dask", "xarray"):
        assert f"<td>{pkg}</td>" in text


def test_findings_follow_the_numbers(tmp_path):
    ds = _dataset(angular_falls=True)
    text = " ".join(report.findings(ds, _study(tmp_path)))
    # the model: psnr = 18 + 0.05 N + 2 h: mean over h = 19.5 + 0.05 N - 10 mean(x^2) ...
    expect = ds["psnr"].mean(["observer_h", "observer", "eye"]).values
    assert f"Mean psnr rises from {expect[0]:.4g} to {expect[-1]:.4g} as projectors_count goes " \
           "24 → 96" in text
    assert "The angular part falls from 0.0176 to 0.0104 as projectors_count goes 24 → 96" in text
    assert re.search(r"The angular part is the largest share of the error in \d of 6", text)
    flipped = " ".join(report.findings(_dataset(angular_falls=False), None))
    assert "The angular part grows from 0.0074 to 0.0146" in flipped


def test_tradeoff_sentences_from_an_interaction():
    """A model where the best Phi depends on N (wide lobes help few projectors, hurt many): the
    report names the best Phi per N and ranks the axes by how far they move the metric."""
    counts, phis = [24, 72, 144], [0.4, 1.2, 2.4]
    n, phi = np.meshgrid(counts, phis, indexing="ij")
    best = np.interp(n, [24, 144], [2.4, 0.4])                    # the model's best Phi
    psnr = 25 + 0.02 * n - 2.0 * (phi - best) ** 2
    dims = ("projectors_count", "screen_angular_accuracy_deg", "observer", "eye")
    ds = xr.Dataset({"psnr": (dims, psnr[:, :, None, None].repeat(2, 2))},
                    coords={"projectors_count": counts, "screen_angular_accuracy_deg": phis,
                            "observer": [0, 1], "eye": ["centre"],
                            "position_x": ("observer", [0.0, 0.1]),
                            "position_z": ("observer", [2.0, 2.0])},
                    attrs={"config_dims": list(dims[:2])})
    text = " ".join(report.findings(ds))
    assert ("The best screen_angular_accuracy_deg for mean psnr depends on projectors_count: "
            f"2.4 at projectors_count = 24 ({psnr[0, 2]:.4g}), 1.2 at projectors_count = 72 "
            f"({psnr[1, 1]:.4g}), 0.4 at projectors_count = 144 ({psnr[2, 0]:.4g})") in text
    span_n = np.ptp(psnr.mean(axis=1))
    span_phi = np.ptp(psnr.mean(axis=0))
    first, second = (("projectors_count", span_n), ("screen_angular_accuracy_deg", span_phi))[
        ::1 if span_n > span_phi else -1]
    assert (f"Of the swept axes, {first[0]} moves mean psnr most (by {first[1]:.4g} over its "
            f"range), then {second[0]} ({second[1]:.4g})") in text


def test_checks_table_holds_each_check(tmp_path):
    rows = report.check_rows(_dataset(), _study(tmp_path))
    psnr = _dataset()["psnr"]
    expect = [bool((psnr.isel(projectors_count=i, observer_h=j) >= 21).all())
              for i in range(len(COUNTS)) for j in range(len(HS))]
    assert [r[2] == "pass" for r in rows] == expect
    assert not all(expect) and any(expect)                  # the model's N = 24 rows fail


# -- the page in a real browser -------------------------------------------------------------
def _browser():
    sync_api = pytest.importorskip("playwright.sync_api")
    if not CHROMIUM.exists() and shutil.which("chromium") is None:
        pytest.skip("Debian's chromium is not installed (scripts/bootstrap.sh installs it)")
    return sync_api


@pytest.mark.slow
def test_report_renders_in_headless_chromium(written, tmp_path):
    sync_api = _browser()
    page_path = written / "report.html"
    errors, failed = [], []
    with sync_api.sync_playwright() as pw:
        try:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM if CHROMIUM.exists()
                                                             else shutil.which("chromium")),
                                         args=["--no-sandbox"])
        except Exception as e:                      # noqa: BLE001 - any launch failure
            pytest.skip(f"headless Chromium cannot start here: {str(e).splitlines()[0]}")
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("requestfailed", lambda r: failed.append(r.url[:80]))
            page.goto(page_path.as_uri(), wait_until="load")
            widths = page.eval_on_selector_all("img", "els => els.map(e => e.complete ? "
                                                      "e.naturalWidth : 0)")
            figure = page.locator("img").first
            figure.scroll_into_view_if_needed()
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot))
        finally:
            browser.close()
    assert errors == [] and failed == []
    assert len(widths) >= 5 and min(widths) > 0
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("RGB"), float)
    # a page of plots: many distinct colours and real contrast, not a blank (white) screen
    assert pixels.std() > 20
    assert len(np.unique(pixels.reshape(-1, 3) // 16, axis=0)) > 20
