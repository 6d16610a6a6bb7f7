"""The README's main job (experiments/demo.py) end to end at ``--quick`` sizes (~30 s on 2 cores)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.display_model import Display

PICTURES = ["store_levels.png", "projectors.png", "eyes.png", "zone.png"] + [
    f"eye_{k:02d}_{m}.png" for k in range(5) for m in ("diff", "flip")]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from experiments.demo import main

    out = tmp_path_factory.mktemp("demo")
    assert main(["--quick", "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_writes_every_picture_and_record(demo):
    for name in PICTURES:
        assert (demo / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    for name in ("store_summary.txt", "store_summary.json", "summary.txt", "zone.json"):
        assert (demo / name).stat().st_size > 0, name
    assert (demo / "embryo.lfs" / "lfsim" / "COMPLETE.json").is_file()
    text = (demo / "summary.txt").read_text()
    assert "holovizio72: 72 projectors rendered at 32x24" in text and str(demo) in text


@pytest.mark.slow
def test_light_field_is_the_default_display(demo):
    from lfsim.display_model.exr import read_lightfield

    images, display, views, _ = read_lightfield(demo / "lightfield.exr")
    assert display == Display.preset("holovizio72") and views == list(range(72))
    assert images.shape == (72, 24, 32, 4)
    assert (images[..., 3] > 0.1).mean() > 0.05            # the embryo is in every view's light


@pytest.mark.slow
def test_eyes_span_the_viewing_zone_and_see_the_volume(demo):
    d = Display.preset("holovizio72")
    rec = json.loads((demo / "summary.json").read_text())
    eyes = np.array([e["eye"] for e in rec["eyes"]])
    lo, hi = d.viewing_zone(d.observer_distance)
    np.testing.assert_allclose(eyes[:, 0], np.linspace(lo, hi, 5))
    assert np.all(eyes[:, 1:] == [d.observer_height, d.observer_distance])
    for e in rec["eyes"]:
        # 32x24 projector images seen at 48x27 are blurred, but the predicted and ideal views
        # agree in place and level (a mis-aligned or dark prediction scores < 15 dB, SSIM < 0.5)
        assert e["psnr"] > 22 and e["ssim"] > 0.85 and 0 < e["flip"] < 0.2, e
    zone = rec["zone"]
    assert np.array(zone["ssim"]).shape == (2, 3)
    assert rec["mode"] == "quick" and set(rec["stage_seconds"]) == {"store", "light field",
                                                                   "eyes", "zone"}


def test_bad_volume_is_a_one_line_error(tmp_path, capsys):
    from experiments.demo import main

    assert main(["--quick", "--volume", str(tmp_path / "missing.slc"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("demo: error:") and "\n" not in err
