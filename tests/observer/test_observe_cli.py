"""``lfsim observe`` / ``lfsim lightfield``: bad input exits 2 before any work and leaves nothing;
the EXR header makes the lightfield -> observe chain lossless; contradicting flags are errors
naming both values (or ``--override``); every output is written."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.display_model.exr import write_lightfield
from lfsim.errors import LfsimError

from ._patterns import gradient_images


@pytest.fixture(scope="module")
def views_exr(small, tmp_path_factory):
    """A light field of the ``small`` display: gradient images, alpha 1."""
    rgb = gradient_images(small, (32, 18))
    rgba = np.concatenate([rgb, np.ones(rgb.shape[:-1] + (1,), np.float32)], axis=-1)
    return write_lightfield(tmp_path_factory.mktemp("lf") / "views.exr", rgba, small)


def _store(volumes_dir, tmp_path_factory, name):
    """A 16³-brick store of the real volume ``name``."""
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    out = tmp_path_factory.mktemp("store") / name
    preprocess(NpySource(volumes_dir / name / f"{name}.npy"), out,
               BuildParams(brick=16, empty_below=None), progress=False)
    return out


@pytest.fixture(scope="module")
def store(backend_name, volumes_dir, tmp_path_factory):
    return _store(volumes_dir, tmp_path_factory, "hydrogen")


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
    err = capsys.readouterr().err
    assert "contradicts" in err and "'holovizio72'" in err and "'small'" in err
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


# -- the lossless chain -------------------------------------------------------------------------
CHAIN = ["--position", "0.1,0,0", "--tf", "ct_bone"]
EYE = ["--eye", "0.05,0.1,2", "--size", "48x27", "--fov", "40"]


@pytest.fixture(scope="module")
def chain(store, tmp_path_factory):
    """The one-step run (observe --store) and the two-step one (lightfield, then observe EXR);
    ~12 s on 2 idle cores (three renders), hence the slow mark of its tests."""
    d = tmp_path_factory.mktemp("chain")
    assert main(["observe", "--store", str(store), "--display", "small", *CHAIN,
                 "--projector-size", "32x24", *EYE, "-o", str(d / "one")]) == 0
    assert main(["lightfield", str(store), "--display", "small", *CHAIN, "--size", "32x24",
                 "-o", str(d / "lf.exr")]) == 0
    assert main(["observe", str(d / "lf.exr"), "--store", str(store), *EYE,
                 "-o", str(d / "two")]) == 0
    return d


def _eye0(folder):
    return json.loads((folder / "metrics.json").read_text())["eyes"][0]


@pytest.mark.slow
def test_one_and_two_step_chains_give_identical_metrics(chain):
    one, two = _eye0(chain / "one"), _eye0(chain / "two")
    for key in ("psnr", "ssim", "flip", "flip_ppd"):
        assert one[key] == two[key], key
    rec = json.loads((chain / "two" / "metrics.json").read_text())
    assert rec["placement"]["position"] == [0.1, 0.0, 0.0] and rec["tf"]["name"] == "ct_bone"
    assert rec["overrides"] == []


@pytest.mark.slow
def test_flip_runs_at_the_eyes_pixels_per_degree(chain):
    """48 px across a 40 deg field of view: f = 24 / tan(20 deg) px, one degree ~ f pi / 180 px."""
    want = 24 / np.tan(np.radians(20)) * np.pi / 180                     # ~1.15, not 67
    assert _eye0(chain / "one")["flip_ppd"] == pytest.approx(want, rel=1e-12)
    assert _eye0(chain / "one")["resolution"] == [48, 27]


def _exr_rgb(path):
    import OpenEXR
    return OpenEXR.File(str(path)).channels()["RGBA"].pixels[..., :3]


@pytest.mark.slow
def test_quality_check_and_the_cli_agree(chain, small):
    """The same pair of views scores the same in quality_check (given the eye) and in observe:
    one screen mask, one ppd."""
    from lfsim.observer import EyeCamera, quality_check

    out = chain / "one"
    cam = EyeCamera((0.05, 0.1, 2.0), resolution=(48, 27), fov_x_deg=40.0)
    report = quality_check(_exr_rgb(out / "eye_00_predicted.exr"), _exr_rgb(out / "eye_00_ideal.exr"),
                           camera=cam, screen_size=small.screen_size, with_flip=True)
    e = _eye0(out)
    assert (report.psnr, report.ssim, report.flip) == (e["psnr"], e["ssim"], e["flip"])


@pytest.fixture(scope="module")
def recorded_exr(store, small, tmp_path_factory):
    """A light field of gradient images whose header says: hydrogen store, ct_bone, x = 0.1 m."""
    from lfsim.commands.lightfield import resolve_placement
    from lfsim.display_model.provenance import RenderRecord
    from lfsim.renderer.kernel.raycaster import RenderSettings
    from lfsim.renderer.tf.transfer_function import TransferFunction
    from lfsim.renderer.octree.working_set import WorkingSetSettings
    from lfsim.store.reader import BrickStore

    s = BrickStore(store)
    rec = RenderRecord.of(s, resolve_placement(s, small, (0.1, 0.0, 0.0)),
                          TransferFunction.preset("ct_bone"), RenderSettings(),
                          WorkingSetSettings())
    rgb = gradient_images(small, (16, 12))
    rgba = np.concatenate([rgb, np.ones(rgb.shape[:-1] + (1,), np.float32)], axis=-1)
    d = tmp_path_factory.mktemp("rec")
    return (write_lightfield(d / "rec.exr", rgba, small, render=rec),
            write_lightfield(d / "bare.exr", rgba, small))


@pytest.fixture(scope="module")
def other_store(backend_name, volumes_dir, tmp_path_factory):
    return _store(volumes_dir, tmp_path_factory, "neghip")


def _left_behind(parent):
    return sorted(p.name for p in parent.iterdir())


@pytest.mark.parametrize("flags, named", [
    (["--tf", "moderately_opaque"], ["'moderately_opaque'", "'ct_bone'"]),
    (["--position", "0,0,0"], ["--position 0,0,0", "position 0.1,0,0"]),
    (["--scale", "0.2"], ["--scale 0.2", "placement scale 0."]),
    (["--display", "holovizio72"], ["'holovizio72'", "'small'"]),
])
def test_a_contradicting_flag_is_an_error_naming_both_values(store, recorded_exr, tmp_path,
                                                             capsys, flags, named):
    rc = main(["observe", str(recorded_exr[0]), "--store", str(store), *flags, *EYE,
               "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "--override" in err, err
    for value in named:
        assert value in err, (value, err)
    assert _left_behind(tmp_path) == []                 # no output folder, no staging folder


def test_another_store_is_an_error_naming_both_digests(recorded_exr, other_store, tmp_path,
                                                       capsys):
    from lfsim.store.reader import BrickStore

    rc = main(["observe", str(recorded_exr[0]), "--store", str(other_store), *EYE,
               "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and BrickStore(other_store).manifest["content_digest"][:12] in err
    assert _left_behind(tmp_path) == []


def test_override_takes_the_flag_and_says_so(store, recorded_exr, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["observe", str(recorded_exr[0]), "--store", str(store), "--tf",
                 "moderately_opaque", "--override", *EYE, "--no-flip", "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "'moderately_opaque'" in err and "'ct_bone'" in err
    rec = json.loads((out / "metrics.json").read_text())
    assert rec["tf"]["name"] == "moderately_opaque" and len(rec["overrides"]) == 1
    assert rec["placement"]["position"] == [0.1, 0.0, 0.0]       # the rest still the header's


def test_an_exr_without_the_record_cannot_give_ideal_views(store, recorded_exr, tmp_path,
                                                            capsys):
    rc = main(["observe", str(recorded_exr[1]), "--store", str(store), *EYE,
               "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and "no lfsim.render header" in err and err.count("\n") == 1
    assert _left_behind(tmp_path) == []


def test_outputs_are_checked_first_and_an_error_leaves_nothing(views_exr, tmp_path, capsys,
                                                               monkeypatch):
    (tmp_path / "file").write_text("x")
    for out, message in ((tmp_path / "missing" / "out", "does not exist"),
                         (tmp_path / "file", "is a file")):
        assert main(["observe", str(views_exr), *EYE, "-o", str(out)]) == 2
        assert message in capsys.readouterr().err
    # an error in the middle of the work: the staged files go, no folder is left
    import lfsim.observer.quality as quality

    def broken(*a, **k):
        raise LfsimError("simulated failure")
    monkeypatch.setattr(quality, "perceived_views", broken)
    assert main(["observe", str(views_exr), *EYE, "-o", str(tmp_path / "out")]) == 2
    assert "simulated failure" in capsys.readouterr().err
    assert _left_behind(tmp_path) == ["file"]


@pytest.mark.parametrize("flags, message", [
    (["-o", "lf.jpg"], "must end in .exr"),
    (["-o", "missing/lf.exr"], "does not exist"),
    (["-o", "lf.exr", "--sheet", "sheet.jpg"], "must end in .png"),
    (["-o", "lf.exr", "--stats", "missing/s.json"], "does not exist"),
])
def test_lightfield_checks_outputs_before_opening_the_store(tmp_path, capsys, monkeypatch,
                                                            flags, message):
    import lfsim.store.reader as reader

    def no_store(*a, **k):
        raise AssertionError("the store was opened before the outputs were checked")
    monkeypatch.setattr(reader, "BrickStore", no_store)
    monkeypatch.chdir(tmp_path)
    rc = main(["lightfield", "any.lfs", "--display", "small", *flags])
    assert rc == 2 and message in capsys.readouterr().err
    assert _left_behind(tmp_path) == []
