"""The project's own CI study (experiments/studies/ci_small.toml) through ``lfsim study --check``:
it passes; re-checked against a threshold above its measured values it exits 1 and says why in
JUnit XML; a run stopped after one configuration and resumed ends with the uninterrupted run's
dataset (timings aside)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from lfsim.cli import main

pytestmark = pytest.mark.slow
CI = Path(__file__).resolve().parents[2] / "experiments" / "studies" / "ci_small.toml"


@pytest.fixture(scope="module")
def full_run(backend_name, tmp_path_factory):
    out = tmp_path_factory.mktemp("ci") / "full"
    rc = main(["study", str(CI), "-o", str(out), "--check", "--workers", "0", "--no-progress"])
    return rc, out


def _open(out):
    import xarray as xr

    with xr.open_zarr(out / "results.zarr") as ds:
        return ds.load()


def test_ci_study_passes_its_checks(full_run):
    rc, out = full_run
    assert rc == 0
    for name in ("results.zarr", "results.csv", "study.toml", "junit.xml"):
        assert (out / name).exists(), name
    suite = ET.parse(out / "junit.xml").getroot().find("testsuite")
    assert suite.get("failures") == "0" and int(suite.get("tests")) == 3 * 4
    ds = _open(out)
    assert dict(ds.sizes) == {"observer_h": 2, "projectors_count": 2, "observer": 3, "eye": 1}
    assert bool(ds["done"].all()) and np.isfinite(ds["psnr"]).all()
    import pandas as pd

    csv = pd.read_csv(out / "results.csv")
    assert len(csv) == 2 * 2 * 3 and {"observer_h", "projectors_count", "psnr"} <= set(csv)


def test_failed_check_exits_1_with_junit(full_run, tmp_path, capsys):
    """Same study (same digest: checks are not part of it), PSNR held to 40 dB: nothing runs
    again, every configuration fails, the JUnit file names the worst eye."""
    _, out = full_run
    text = CI.read_text().replace("min = 24.0", "min = 40.0").replace(
        '"../../data/embryo/embryo.slc"', f'"{CI.parents[2] / "data" / "embryo" / "embryo.slc"}"')
    strict = tmp_path / "strict.toml"
    strict.write_text(text)
    junit = tmp_path / "j.xml"
    rc = main(["study", str(strict), "-o", str(out), "--resume", "--check", "--junit", str(junit),
               "--no-progress"])
    assert rc == 1
    assert "FAIL" in capsys.readouterr().err
    suite = ET.parse(junit).getroot().find("testsuite")
    fails = [c for c in suite.iter("testcase") if c.find("failure") is not None]
    assert len(fails) == 4 and all(c.get("classname") == "psnr >= 40" for c in fails)
    assert "worst observer" in fails[0].find("failure").get("message")


def test_resume_after_a_stop_equals_the_uninterrupted_run(full_run, tmp_path, capsys):
    from lfsim.study.runner import TIMINGS

    _, full = full_run
    out = tmp_path / "part"
    assert main(["study", str(CI), "-o", str(out), "--workers", "0", "--max-tasks", "1",
                 "--no-progress"]) == 0
    assert "1 of 4 configurations done" in capsys.readouterr().out
    assert int(_open(out)["done"].sum()) == 1 and not (out / "results.csv").exists()
    assert main(["study", str(CI), "-o", str(out)]) == 2               # exists: needs --resume
    assert main(["study", str(CI), "-o", str(out), "--workers", "0", "--resume",
                 "--no-progress"]) == 0
    a, b = _open(full), _open(out)
    import xarray as xr

    xr.testing.assert_identical(a.drop_vars(TIMINGS), b.drop_vars(TIMINGS))


def test_killed_run_resumes_to_the_uninterrupted_dataset(full_run, tmp_path):
    """SIGKILL to the whole process group (the command and its Dask workers) once a
    configuration is done; --resume redoes only the unfinished ones."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from lfsim.study.runner import TIMINGS, read_done

    _, full = full_run
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "lfsim.cli", "study", str(CI), "-o", str(out),
                             "--workers", "1", "--no-progress"], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    done = np.zeros(4, bool)
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "results.zarr" / "done" / ".zarray").exists():
                done = read_done(out / "results.zarr")
                if done.any():
                    break
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)              # the group this test started
        proc.wait()
    done = read_done(out / "results.zarr")
    if done.all():
        pytest.skip("the run finished before the kill landed")
    assert done.any()
    assert main(["study", str(CI), "-o", str(out), "--workers", "0", "--resume",
                 "--no-progress"]) == 0
    import xarray as xr

    xr.testing.assert_identical(_open(full).drop_vars(TIMINGS), _open(out).drop_vars(TIMINGS))
