"""The ``lfsim`` command: real runs, and one-line errors with exit status 2 for bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from lfsim.cli import main


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "lfsim.cli", *args], capture_output=True, text=True)


def test_preprocess_info_verify_on_a_real_volume(volumes_dir, tmp_path, capsys):
    src = volumes_dir / "ironprot" / "original" / "ironProt.vtk"
    out = tmp_path / "iron.lfs"
    assert main(["preprocess", str(src), "-o", str(out), "--brick", "16", "--empty-below", "5",
                 "--json"]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["source"]["shape_zyx"] == [68, 68, 68]
    assert main(["info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["content_digest"] == built["content_digest"]
    assert 0 < info["empty_fraction"] < 1 and info["layout"]["levels"] == 4
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "8-bit err" in text and "level" in text
    assert main(["verify", str(out)]) == 0
    assert "intact" in capsys.readouterr().out


def test_zoomed_preprocess(volumes_dir, tmp_path, capsys):
    src = volumes_dir / "neghip" / "neghip.npy"
    assert main(["preprocess", str(src), "-o", str(tmp_path / "z.lfs"), "--zoom", "2",
                 "--brick", "16", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["source"]["shape_zyx"] == [132, 132, 132] and s["source"]["type"] == "ZoomedSource"


@pytest.fixture
def raw16(tmp_path):
    path = tmp_path / "v.raw"
    np.arange(10 * 10 * 10, dtype="<i2").tofile(path)
    return path


@pytest.mark.parametrize("args, message", [
    (["--shape", "10,10,11", "--dtype", "int16", "--byte-order", "little"], "bytes"),
    (["--shape", "10,10,10", "--dtype", "int16"], "byte_order"),
    (["--shape", "10,10,10", "--dtype", "complex64", "--byte-order", "little"], "unsupported dtype"),
    (["--shape", "10,10,10", "--dtype", "int16", "--byte-order", "little", "--brick", "12"],
     "power of two"),
    (["--shape", "10,10,10", "--dtype", "int16", "--byte-order", "little", "--zoom", "0"], "zoom"),
])
def test_bad_input_is_one_line_and_exit_2(raw16, tmp_path, args, message):
    out = tmp_path / "s.lfs"
    r = run_cli("preprocess", str(raw16), "-o", str(out), *args)
    assert r.returncode == 2, r.stderr
    assert r.stderr.count("\n") == 1 and r.stderr.startswith("lfsim: error:") and message in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


def test_missing_and_existing_paths(tmp_path, raw16):
    r = run_cli("preprocess", str(tmp_path / "nope.npy"), "-o", str(tmp_path / "a.lfs"))
    assert r.returncode == 2 and "not found" in r.stderr
    r = run_cli("info", str(tmp_path))
    assert r.returncode == 2 and "not an lfsim store" in r.stderr
    out = tmp_path / "s.lfs"
    ok = ["preprocess", str(raw16), "-o", str(out), "--shape", "10,10,10", "--dtype", "int16",
          "--byte-order", "little", "--brick", "4"]
    assert run_cli(*ok).returncode == 0
    r = run_cli(*ok)
    assert r.returncode == 2 and "--resume" in r.stderr and "--force" in r.stderr
    assert run_cli(*ok, "--force").returncode == 0


def test_nan_volume_is_rejected_or_replaced(tmp_path):
    vol = np.ones((12, 12, 12), np.float32)
    vol[2, 3, 4] = np.nan
    np.save(tmp_path / "nan.npy", vol)
    r = run_cli("preprocess", str(tmp_path / "nan.npy"), "-o", str(tmp_path / "a.lfs"))
    assert r.returncode == 2 and "(2, 3, 4)" in r.stderr and not (tmp_path / "a.lfs").exists()
    r = run_cli("preprocess", str(tmp_path / "nan.npy"), "-o", str(tmp_path / "b.lfs"),
                "--nonfinite", "zero", "--brick", "4", "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["value_range"] == [0.0, 1.0]

