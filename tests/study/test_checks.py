"""Checks on a hand-made result Dataset: bounds per configuration over every eye or the mean, a
NaN fails, golden references compare per eye within atol, JUnit XML counts the failures."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from lfsim.study.checks import evaluate_checks, write_junit
from lfsim.study.spec import Check, Golden


@pytest.fixture
def ds():
    psnr = np.array([[[30.0], [31.0]], [[30.0], [19.0]], [[np.nan], [35.0]]])  # (h, observer, eye)
    return xr.Dataset({"psnr": (("observer_h", "observer", "eye"), psnr)},
                      coords={"observer_h": [0.0, 0.5, 1.0], "observer": [0, 1], "eye": ["centre"]},
                      attrs={"config_dims": ["observer_h"]})


def _spec(checks=(), golden=None):
    return SimpleNamespace(checks=tuple(checks), golden=golden)


def test_every_eye_and_mean(ds):
    r = evaluate_checks(ds, _spec([Check("psnr", min=20.0)]))
    assert [x.passed for x in r] == [True, False, False]
    assert "worst observer 1 eye centre: 19" in r[1].message
    assert "nothing measured" in r[2].message                       # NaN fails
    r = evaluate_checks(ds, _spec([Check("psnr", min=20.0, over="mean")]))
    assert [x.passed for x in r] == [True, True, True]              # 24.5 and 35 (NaN skipped)
    r = evaluate_checks(ds, _spec([Check("psnr", min=25.0, max=34.0, over="mean")]))
    assert [x.passed for x in r] == [True, False, False]


def test_golden_within_atol(ds, tmp_path):
    ref = ds.copy(deep=True)
    ref["psnr"][0, 1, 0] = 31.4                                      # 0.4 dB off: passes 0.5
    ref["psnr"][1, 0, 0] = 29.0                                      # 1 dB off: fails
    path = tmp_path / "golden.csv"
    ref.to_dataframe().reset_index().to_csv(path, index=False)
    g = Golden(path, "", ("psnr",), {"psnr": 0.5})
    r = evaluate_checks(ds, _spec(golden=g))
    assert [x.passed for x in r] == [True, False, False]             # NaN vs NaN fails too
    assert "observer 0 eye centre: 1" in r[1].message


def test_junit_counts_failures(ds, tmp_path):
    r = evaluate_checks(ds, _spec([Check("psnr", min=20.0)]))
    path = write_junit(tmp_path / "j.xml", "demo", r)
    suite = ET.parse(path).getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures")) == ("3", "2")
    cases = list(suite.iter("testcase"))
    assert [c.get("name") for c in cases] == ["observer_h=0.0", "observer_h=0.5", "observer_h=1.0"]
    assert cases[0].find("failure") is None and cases[1].find("failure") is not None
