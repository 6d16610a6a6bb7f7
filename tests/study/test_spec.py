"""Study files: every mistake is a one-line error (exit 2) before anything runs or is written;
a valid file expands into the configurations it names, each display built as the SPEC derives it."""

from __future__ import annotations

import math

import pytest

from lfsim.cli import main
from lfsim.errors import LfsimError
from lfsim.study.spec import parse_study

BASE = """
[volume]
source = "{source}"
[display]
preset = "small"
[sweep]
"observer.h" = [0.5, 1.0]
[observers]
kind = "grid"
x = [0.0]
y = 0.1
z = 2.0
"""


@pytest.fixture
def source(volumes_dir):
    return volumes_dir / "hydrogen" / "hydrogen.npy"


def _write(tmp_path, text: str, source) -> str:
    p = tmp_path / "study.toml"
    p.write_text(text.replace("{source}", str(source)))
    return str(p)


@pytest.mark.parametrize("edit, message", [
    (lambda t: t + "\ncolour = 3\n", "unknown key 'colour'"),
    (lambda t: t.replace("[display]", "[display]\nzoom = 2"), "unknown key display.zoom"),
    (lambda t: t.replace('"observer.h" = [0.5, 1.0]', '"observer.hh" = [0.5]'),
     "unknown sweep key 'observer.hh'"),
    (lambda t: t.replace("[0.5, 1.0]", "[]"), "axis is empty"),
    (lambda t: t.replace("[0.5, 1.0]", "{start = 0, stop = 1, num = 0}"), "axis is empty"),
    # h outside [0, 1]: not a display
    (lambda t: t.replace("[0.5, 1.0]", "[0.5, 1.5]"), "observer.h=1.5"),
    # V too close for the FOV: the screen is partly unlit from V
    (lambda t: t.replace('"observer.h" = [0.5, 1.0]', '"observer.distance" = [2.0, 1.0]'),
     "partly unlit"),
    (lambda t: t.replace('preset = "small"', 'preset = "nope"'), "unknown display preset"),
    (lambda t: 'metrics = ["psnr", "sharpness"]\n' + t, "unknown metric 'sharpness'"),
    (lambda t: t + '\n[[checks]]\nmetric = "mse"\nmax = 0.1\n', "no metric of the study fills"),
    (lambda t: t.replace("[volume]", "[volume]\ntf = \"no_such_tf\""), "no_such_tf"),
])
def test_bad_study_is_one_line_exit_2_nothing_written(tmp_path, capsys, source, edit, message):
    path = _write(tmp_path, edit(BASE), source)
    out = tmp_path / "out"
    assert main(["study", path, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lfsim: error: ") and err.count("\n") == 1, err
    assert message in err, err
    assert not out.exists()


def test_flag_errors_exit_2(tmp_path, capsys, source):
    path = _write(tmp_path, BASE, source)
    for flags, message in ((["--workers", "-1"], "--workers"),
                           (["--workers", "2", "--scheduler", "tcp://x:1"], "drop --workers"),
                           (["--check"], "no [[checks]]"),
                           (["--resume"], "does not exist")):
        assert main(["study", path, "-o", str(tmp_path / "o"), *flags]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
        assert not (tmp_path / "o").exists()


def test_projector_count_derives_the_layout(tmp_path, source):
    """A whole-screen row re-spaced to d = (W + 2 D tan(FOV/2)) / N (the small preset's rule,
    computed here from its numbers), Phi from the pitch; a split display derives its own."""
    text = BASE.replace('"observer.h" = [0.5, 1.0]', '"projectors.count" = [4, 8, 16]')
    spec = parse_study(_tomllib(text.replace("{source}", str(source))), tmp_path / "s.toml")
    W, D, fov = 1.60, 2.0, math.radians(50.0)
    for config in spec.configurations():
        n = config["projectors.count"]
        d = spec.display_for(config)
        assert d.projector_count == n
        assert d.projector_spacing == pytest.approx((W + 2 * D * math.tan(fov / 2)) / n)
    # the small preset's own 8-projector spacing is that rule's (0.43315 m in its file)
    assert spec.display_for({"projectors.count": 8}).projector_spacing == pytest.approx(0.43315, abs=1e-5)
    # Phi grows with the pitch: 4 projectors need a wider lobe than 16
    phis = [spec.display_for(c).angular_accuracy_deg for c in spec.configurations()]
    assert phis[0] > phis[1] > phis[2]
    split = parse_study(_tomllib(text.replace('preset = "small"', 'preset = "holovizio72"')
                                 .replace("{source}", str(source))), tmp_path / "s.toml")
    d24, d72 = (split.display_for({"projectors.count": n}) for n in (24, 72))
    assert d24.split and d24.projector_spacing is None or d24.projector_spacing == pytest.approx(1.6 / 24)
    assert d24.angular_accuracy_deg > d72.angular_accuracy_deg


def test_zip_and_nested_keys(tmp_path, source):
    text = BASE.replace('"observer.h" = [0.5, 1.0]', 'observer.h = [0.5, 1.0]') + """
[[sweep.zip]]
name = "design"
"projectors.count" = [4, 8]
"screen.angular_accuracy_deg" = [25.0, 15.0]
"""
    spec = parse_study(_tomllib(text.replace("{source}", str(source))), tmp_path / "s.toml")
    assert [d.name for d in spec.dims] == ["observer_h", "design"] and spec.shape == (2, 2)
    d = spec.display_for(spec.configurations()[1])
    assert (d.h, d.projector_count, d.angular_accuracy_deg) == (0.5, 8, 15.0)
    with pytest.raises(LfsimError, match="one length"):
        parse_study(_tomllib(text.replace("[25.0, 15.0]", "[25.0]").replace("{source}", str(source))),
                    tmp_path / "s.toml")


def _tomllib(text: str) -> dict:
    import tomllib
    return tomllib.loads(text)


def test_golden_reference_is_held_to_its_digest(tmp_path, source):
    import hashlib

    golden = tmp_path / "golden.csv"
    golden.write_text("observer_h,observer,eye,psnr\n0.5,0,centre,30.0\n")
    digest = hashlib.sha256(golden.read_bytes()).hexdigest()
    table = '\n[golden]\nfile = "golden.csv"\nsha256 = "{d}"\nmetrics = ["psnr"]\natol = {{psnr = 0.5}}\n'
    text = BASE.replace("{source}", str(source))
    spec = parse_study(_tomllib(text + table.format(d=digest)), tmp_path / "s.toml")
    assert spec.golden.file == golden and spec.golden.atol == {"psnr": 0.5}
    golden.write_text("observer_h,observer,eye,psnr\n0.5,0,centre,31.0\n")      # edited
    with pytest.raises(LfsimError, match="the reference changed"):
        parse_study(_tomllib(text + table.format(d=digest)), tmp_path / "s.toml")
    # checks and golden are not part of the digest: a run can be re-checked with --resume
    other = parse_study(_tomllib(text + '\n[[checks]]\nmetric = "psnr"\nmin = 1.0\n'),
                        tmp_path / "s.toml")
    assert other.digest == parse_study(_tomllib(text), tmp_path / "s.toml").digest
