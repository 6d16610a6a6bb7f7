"""``lfsim observe --min-psnr/--min-ssim/--max-flip --junit``: exit 1 and a JUnit failure when an
eye misses a threshold, 0 when all pass; the flags without ideal views are a one-line error."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import pytest

from lfsim.cli import main


@pytest.fixture(scope="module")
def store(hydrogen_store):
    return hydrogen_store


def test_gate_without_store_is_an_error(tmp_path, capsys):
    assert main(["observe", "--display", "small", "--eye", "0,0.1,2", "--min-psnr", "30",
                 "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--store" in err and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_gate_exit_status_and_junit(store, tmp_path, capsys):
    base = ["observe", "--store", str(store), "--display", "small", "--projector-size", "32x24",
            "--eye", "0,0.1,2", "--eye", "0.2,0.1,2", "--size", "32x18"]
    junit = tmp_path / "pass.xml"
    assert main(base + ["-o", str(tmp_path / "a"), "--min-psnr", "5", "--max-flip", "0.9",
                        "--junit", str(junit)]) == 0
    suite = ET.parse(junit).getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures")) == ("4", "0")
    measured = [e["psnr"] for e in json.loads((tmp_path / "a" / "metrics.json").read_text())["eyes"]]
    # a threshold just above the better eye's PSNR: both eyes fail
    junit = tmp_path / "fail.xml"
    capsys.readouterr()
    assert main(base + ["-o", str(tmp_path / "b"), "--min-psnr", f"{max(measured) + 0.01}",
                        "--junit", str(junit)]) == 1
    assert "FAIL" in capsys.readouterr().err
    suite = ET.parse(junit).getroot().find("testsuite")
    assert (suite.get("tests"), suite.get("failures")) == ("2", "2")
