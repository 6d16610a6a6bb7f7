"""``lfsim observe``: bad eyes and mismatched displays exit 2; every output is written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.display_model.exr import write_lightfield

from .conftest import gradient_images


@pytest.fixture(scope="module")
def views_exr(small, tmp_path_factory):
    """A light field of the ``small`` display: gradient images, alpha 1."""
    rgb = gradient_images(small, (32, 18))
    rgba = np.concatenate([rgb, np.ones(rgb.shape[:-1] + (1,), np.float32)], axis=-1)
    return write_lightfield(tmp_path_factory.mktemp("lf") / "views.exr", rgba, small)


@pytest.fixture(scope="module")
def store(backend_name, volumes_dir, tmp_path_factory):
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    out = tmp_path_factory.mktemp("store") / "hydrogen"
    preprocess(NpySource(volumes_dir / "hydrogen" / "hydrogen.npy"), out,
               BuildParams(brick=16, empty_below=None), progress=False)
    return out


@pytest.mark.parametrize("eye, message", [("0,0.1,-1", "behind the screen"),
                                          ("nan,0.1,1.5", "finite"),
                                          ("0,0.1,0", "behind the screen")])
def test_bad_eye_positions_exit_2(backend_name, views_exr, tmp_path, capsys, eye, message):
    rc = main(["observe", str(views_exr), "--eye", "0,0.1,1.5", "--eye", eye,
               "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()              # nothing written before the check


def test_display_mismatch_and_missing_inputs_exit_2(backend_name, views_exr, tmp_path, capsys):
    assert main(["observe", str(views_exr), "--display", "holovizio72", "--eye", "0,0,2",
                 "-o", str(tmp_path / "a")]) == 2
    assert "differs from the display" in capsys.readouterr().err
    assert main(["observe", "--display", "small", "--eye", "0,0,2", "-o", str(tmp_path / "b")]) == 2
    assert "--store" in capsys.readouterr().err
    assert main(["observe", str(views_exr), "--zone", "--eye", "0,0,2",
                 "-o", str(tmp_path / "c")]) == 2
    assert "needs the volume" in capsys.readouterr().err


def test_exr_alone_writes_predicted_views_and_metrics(backend_name, views_exr, small, tmp_path):
    out = tmp_path / "out"
    assert main(["observe", str(views_exr), "--display", "small", "--eye", "0,0.1,1.5",
                 "--eye", "0.2,0.1,1.5", "--size", "40x24", "-o", str(out)]) == 0
    rec = json.loads((out / "metrics.json").read_text())
    assert [e["eye"] for e in rec["eyes"]] == [[0.0, 0.1, 1.5], [0.2, 0.1, 1.5]]
    assert rec["display"] == small.to_dict() and rec["method"] == "analytic"
    for k in (0, 1):
        assert (out / f"eye_0{k}_predicted.png").is_file()
        assert (out / f"eye_0{k}_predicted.exr").is_file()
        assert "psnr" not in rec["eyes"][k]                 # no volume, no ideal view


@pytest.mark.slow
def test_store_writes_every_output(store, tmp_path):
    out = tmp_path / "out"
    assert main(["observe", "--store", str(store), "--display", "small",
                 "--tf", "moderately_opaque", "--eye", "0,0.1,1.5", "--size", "48x27", "--projector-size", "48x27",
                 "--zone", "--zone-x=-0.3:0.3:2", "--zone-z", "1.2:1.8:2", "--zone-size", "32x18",
                 "-o", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"lightfield.exr", "metrics.json", "zone.png", "zone.json", "eye_00_predicted.png",
            "eye_00_predicted.exr", "eye_00_ideal.png", "eye_00_ideal.exr", "eye_00_diff.png",
            "eye_00_flip.png"} <= names
    rec = json.loads((out / "metrics.json").read_text())
    e = rec["eyes"][0]
    assert np.isfinite(e["psnr"]) and -1 <= e["ssim"] <= 1 and e["flip"] >= 0
    zone = json.loads((out / "zone.json").read_text())
    assert np.shape(zone["ssim"]) == (2, 2) and zone["x"] == [-0.3, 0.3]
    # the EXR it wrote reads back as the first form's input, placement included
    again = tmp_path / "again"
    assert main(["observe", str(out / "lightfield.exr"), "--store", str(store), "--eye",
                 "0,0.1,1.5", "--size", "48x27", "--no-flip", "-o", str(again)]) == 0
    e2 = json.loads((again / "metrics.json").read_text())["eyes"][0]
    assert e2["psnr"] == pytest.approx(e["psnr"], abs=0.05) and "flip" not in e2
