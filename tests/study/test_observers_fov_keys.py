"""A study's ``[observers] fov_x_deg`` is the horizontal field of view of every eye; the old key
``fov_deg`` (the same, horizontal) still reads, with one warning line; both at once, a bad value
or the other axis is a one-line error (exit 2 on the command line, nothing written)."""

from __future__ import annotations

import math
import tomllib
import types
import warnings
from pathlib import Path

import pytest

from lfsim.cli import main
from lfsim.commands._args import key_notices
from lfsim.errors import LfsimError
from lfsim.study.observers import parse

GRID = {"kind": "grid", "x": [-0.1, 0.1], "y": 0.0, "z": 2.0, "resolution": [48, 27]}
EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments" / "studies"


def test_new_key_gives_the_old_horizontal_fov():
    new = parse({**GRID, "fov_x_deg": 22.0})
    with pytest.deprecated_call() as record:
        old = parse({**GRID, "fov_deg": 22.0})
    messages = [str(w.message) for w in record]
    assert messages == ["observers fov_deg is the horizontal field of view of every eye; write "
                        "fov_x_deg (fov_deg is deprecated)"]
    assert new.fov_x_deg == old.fov_x_deg == 22.0
    eyes_new, eyes_old = new.eyes((0.6, 0.4)), old.eyes((0.6, 0.4))
    for a, b in zip(sum(eyes_new, []), sum(eyes_old, [])):
        assert a.camera == b.camera
        # horizontal: the 48 x 27 image's vertical FOV follows as 2 atan(tan(11°) 27 / 48)
        assert a.camera.fov_x_deg == 22.0
        assert a.camera.fov_y_deg == pytest.approx(
            math.degrees(2 * math.atan(math.tan(math.radians(11.0)) * 27 / 48)))


def test_no_key_is_automatic():
    assert parse(GRID).fov_x_deg is None


def test_observers_field_is_fov_x_deg():
    obs = parse({**GRID, "fov_x_deg": 22.0})
    with pytest.deprecated_call(match="Observers.fov_deg is the horizontal"):
        assert obs.fov_deg == 22.0


@pytest.mark.parametrize("edit, words", [
    ({"fov_deg": 22.0, "fov_x_deg": 22.0}, "gives both fov_deg and fov_x_deg"),
    ({"fov_x_deg": "wide"}, "observers.fov_x_deg must be in (0, 180) degrees (got 'wide')"),
    ({"fov_x_deg": True}, "observers.fov_x_deg must be in (0, 180)"),
    ({"fov_x_deg": 180}, "observers.fov_x_deg must be in (0, 180)"),
    ({"fov_y_deg": 12.0}, "unknown key 'fov_y_deg'"),
    ({"fov": 12.0}, "expected one of binocular, fov_x_deg, ipd, kind, pupil, pupil_samples, "
                    "resolution, x, y, z"),       # the old name is read, not offered
])
def test_bad_keys_are_one_line_errors(edit, words):
    with pytest.raises(LfsimError) as e:
        parse({**GRID, **edit})
    msg = str(e.value)
    assert words in msg and "\n" not in msg, msg


def test_old_key_with_a_bad_value_warns_then_errors():
    with pytest.deprecated_call(), pytest.raises(LfsimError, match=r"observers\.fov_deg must"):
        parse({**GRID, "fov_deg": -5})


@pytest.mark.parametrize("path", sorted(EXPERIMENTS.glob("*.toml")), ids=lambda p: p.name)
def test_shipped_studies_use_the_axis_named_key(path):
    table = tomllib.loads(path.read_text())["observers"]
    assert "fov_deg" not in table
    parse(table)                            # filterwarnings: a deprecation warning fails here


def test_cli_both_keys_exit_2_one_line_nothing_written(tmp_path, capsys, volumes_dir):
    study = tmp_path / "study.toml"
    study.write_text(f'[volume]\nsource = "{volumes_dir / "hydrogen" / "hydrogen.npy"}"\n'
                     '[display]\npreset = "small"\n[observers]\nkind = "grid"\nz = 2.0\n'
                     'fov_deg = 22.0\nfov_x_deg = 22.0\n')
    out = tmp_path / "out"
    assert main(["study", str(study), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lfsim: error: ") and err.count("\n") == 1, err
    assert "gives both fov_deg and fov_x_deg" in err and "keep one" in err
    assert not out.exists()


def test_cli_prints_the_old_key_as_one_warning_line_after_the_run():
    """DeprecationWarnings are hidden outside ``__main__``: the command collects the file's into
    the notices lfsim.cli prints after the run; any other warning shows as usual."""
    args = types.SimpleNamespace()
    with pytest.warns(UserWarning, match="unrelated"), key_notices(args):
        parse({**GRID, "fov_deg": 22.0})
        warnings.warn("unrelated", UserWarning, stacklevel=1)
    assert args._deprecations == ["lfsim: warning: observers fov_deg is the horizontal field of "
                                  "view of every eye; write fov_x_deg (fov_deg is deprecated)"]
