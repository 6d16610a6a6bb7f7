"""``lfsim display show``: writes the rig picture; bad paths are one-line errors (exit 2) before
any work, and nothing is written."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.cli import main

pytest.importorskip("pyvista")


def test_show_writes_a_png(tmp_path, capsys):
    out = tmp_path / "rig.png"
    assert main(["display", "show", "small", "-o", str(out), "--eye", "0.1,0,2",
                 "--size", "240x160", "--frusta", "2"]) == 0
    from PIL import Image
    assert Image.open(out).size == (240, 160)
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize("name, message", [
    ("rig.jpg", "must be a .png"),
    ("missing/rig.png", "does not exist"),
])
def test_bad_output_is_a_one_line_error(tmp_path, capsys, name, message):
    assert main(["display", "show", "small", "-o", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_unknown_display_and_model_flags_without_store(tmp_path, capsys):
    assert main(["display", "show", "nosuch", "-o", str(tmp_path / "r.png")]) == 2
    assert "unknown display preset" in capsys.readouterr().err
    assert main(["display", "show", "small", "-o", str(tmp_path / "r.png"), "--scale", "0.3"]) == 2
    assert "--store" in capsys.readouterr().err
    assert not np.any([p.exists() for p in tmp_path.iterdir()])
