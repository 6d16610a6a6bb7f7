"""Smoke test of experiments/error_breakdown.py at ``--quick`` sizes (about a minute on 2 busy
cores: three light fields of the embryo)."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_error_breakdown_experiment_runs(backend_name, tmp_path, capsys):
    from experiments.error_breakdown import main

    assert main(["--quick", "--out", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "error_breakdown.json").read_text())
    assert [r["label"] for r in rec["results"]] == ["24", "72", "72*"]
    for r in rec["results"]:
        for eye in r["eyes"]:
            shares = sum(p["share"] for p in eye["parts"].values())
            assert shares == pytest.approx(eye["total_mse"], rel=1e-9) and eye["total_mse"] > 0
    assert "scores" in rec["explanation"] and "part moves most" in capsys.readouterr().out
