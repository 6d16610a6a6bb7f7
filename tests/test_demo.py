"""The README's main job (experiments/demo.py) end to end at ``--quick`` sizes (~60 s on 2 busy
cores)."""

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
    assert "manifest" in json.loads((demo / "embryo.lfs" / "lfsim" / "zarr.json").read_text())["attributes"]["lfsim"]
    text = (demo / "summary.txt").read_text()
    assert "holovizio72: 72 projectors rendered at 32x24" in text and str(demo) in text


@pytest.mark.slow
def test_light_field_is_the_default_display(demo):
    from lfsim.display_model.exr import read_lightfield, read_render_record
    from lfsim.renderer.tf.transfer_function import TransferFunction
    from lfsim.store.reader import BrickStore

    images, display, views, headers = read_lightfield(demo / "lightfield.exr")
    assert display == Display.preset("holovizio72") and views == list(range(72))
    rec = read_render_record(demo / "lightfield.exr", headers)      # what observe reproduces
    assert rec.store_digest == BrickStore(demo / "embryo.lfs").manifest["content_digest"]
    assert rec.tf == TransferFunction.preset("moderately_opaque")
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
        # 32x24 projector images seen at 48x27 (64 deg FOV) are blurred, but the predicted and
        # ideal views agree in place and level. Measured (holovizio72, split, by
        # experiments/demo_broken.py): nominal 24.7-26.5 dB, SSIM 0.884-0.932. The thresholds guard
        # the registration of light field and ideal view: a light field rendered with the model
        # shifted 5 cm scores 20.0-20.9 dB, SSIM 0.63-0.66 (fails both), shifted 2 cm 23.6-24.6 dB,
        # SSIM 0.82-0.86 (fails SSIM on 4 of 5 eyes). They do not guard h: at V's distance a
        # light field rendered with h = 0 scores like the nominal one (24.5-26.3 dB, 0.88-0.92);
        # tests/observer/test_zones.py checks the distance dependence h = 1 gives.
        assert e["psnr"] > 22, e                  # > 22 dB: a 5 cm shift scores <= 20.9 dB
        assert e["ssim"] > 0.85, e                # > 0.85: 5 cm shift <= 0.66, 2 cm mostly < 0.85
        assert 0 < e["flip"] < 0.2, e
        assert e["resolution"] == [48, 27] and e["flip_ppd"] < 2      # the eye's ppd, not 67
    zone = rec["zone"]
    assert np.array(zone["ssim"]).shape == (2, 7)        # 2 distances x (2 FOV edges + 5 eyes)
    assert zone["settings"]["resolution"] == rec["eye_resolution"] == [48, 27]
    assert rec["mode"] == "quick" and set(rec["stage_seconds"]) == {"store", "light field",
                                                                   "eyes", "zone", "video"}


def test_writes_the_walking_observer_video(demo):
    """walk.mp4 decodes with the frames the sequence rendered (2 s at 8 fps)."""
    import json

    from lfsim.sequence import read_video

    rec = json.loads((demo / "summary.json").read_text())
    frames = read_video(demo / "walk.mp4")
    assert rec["walk"]["video"] == "walk.mp4" and len(frames) == 16
    assert frames[0].ndim == 3 and frames[0].std() > 0


@pytest.mark.slow
def test_zone_map_and_eyes_agree_for_the_same_eye(demo):
    """Every eye of eyes.png is a cell of zone.png with the same resolution and field of view:
    the same numbers; the eyes are inside the zone, the FOV edges at V_z outside."""
    rec = json.loads((demo / "summary.json").read_text())
    zone = rec["zone"]
    xs, zs = np.array(zone["x"]), np.array(zone["z"])
    for e in rec["eyes"]:
        i, j = int(np.flatnonzero(zs == e["eye"][2])[0]), int(np.flatnonzero(xs == e["eye"][0])[0])
        assert zone["inside_zone"][i][j]
        for key in ("psnr", "ssim", "flip"):
            assert zone[key][i][j] == pytest.approx(e[key], abs=1e-9), key
    i = int(np.flatnonzero(zs == rec["eyes"][0]["eye"][2])[0])
    assert not zone["inside_zone"][i][0] and not zone["inside_zone"][i][-1]
    assert zone["best_ssim"]["x"] in [e["eye"][0] for e in rec["eyes"]]
    text = (demo / "summary.txt").read_text()
    assert "48x27 px" in text and "best SSIM inside the viewing zone" in text


def test_bad_volume_is_a_one_line_error(tmp_path, capsys):
    from experiments.demo import main

    assert main(["--quick", "--volume", str(tmp_path / "missing.slc"),
                 "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("demo: error:") and "\n" not in err
