"""``lfsim cluster lightfield`` follows the CLI conventions of ``lfsim lightfield`` (issue 14):
renamed flags with deprecated aliases, ``-D`` overrides, output paths checked before any MPI
work, ``--json`` on stdout; the supervised ``--ranks`` launch passes the new spellings on."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lfsim.cli import build_parser, main
from lfsim.commands import _args
from lfsim.commands.cluster import _without_ranks

BIN = Path(sys.executable).parent
MPIEXEC = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")


def _parse(*argv):
    return build_parser().parse_args(["cluster", "lightfield", "STORE", "--display", "small",
                                      "-o", "v.exr", *argv])


def _parser():
    """The ``cluster lightfield`` parser."""
    parser = build_parser()
    for name in ("cluster", "lightfield"):
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    return parser


@pytest.mark.parametrize("new, old, value, parsed", [
    ("--projector-size", "--size", "32x24", (32, 24)),
    ("--model-size", "--scale", "0.5", 0.5)])
def test_old_spellings_warn_and_map_to_the_new_flag(new, old, value, parsed):
    args = _parse(old, value)
    assert getattr(args, new[2:].replace("-", "_")) == parsed
    assert args._deprecations == [f"lfsim: warning: {old} is deprecated and will be removed; "
                                  f"use {new}"]
    args = _parse(new, value)
    assert getattr(args, new[2:].replace("-", "_")) == parsed
    assert not getattr(args, "_deprecations", [])
    action = next(a for a in _parser()._actions if new in a.option_strings)
    assert isinstance(action, _args.Renamed) and old in action.deprecated


def test_help_names_units_defaults_and_metavars():
    text = " ".join(_parser().format_help().split())
    for part in ("--projector-size WxH", "--model-size M", "--position X,Y,Z", "on the CPU",
                 "-D KEY=VALUE", "--json", "moderately_opaque", "holovizio72", "MiB"):
        assert part in text, part
    assert "None" not in text


def test_overrides_reach_the_display_and_tf():
    args = _parse("-D", "display.projectors.count=4", "-D", "tf.extinction=[[0,0],[1,20]]")
    assert _args.display_from_args(args).projector_count == 4
    tf = _args.tf_from_args(args, "moderately_opaque")
    assert tf != _args.tf_from_args(_parse(), "moderately_opaque")


@pytest.mark.parametrize("flag, value, part", [
    ("-o", "{tmp}/views.png", ".exr"), ("-o", "{tmp}/missing/views.exr", "does not exist"),
    ("--stats", "{tmp}/s.txt", ".json"), ("--size", "0x4", "--size 0x4"),
    ("--projector-size", "0x4", "--projector-size 0x4"), ("--scale", "-1", "--scale -1")])
def test_bad_input_is_one_line_before_any_mpi_work(flag, value, part, tmp_path, capsys,
                                                  monkeypatch):
    """With --ranks the supervisor checks before starting mpiexec (which must not run)."""
    import lfsim.cluster.launch as launch

    monkeypatch.setattr(launch, "supervise", lambda *a: pytest.fail("mpiexec was started"))
    argv = ["cluster", "lightfield", str(tmp_path / "nostore"), "--display", "small", "-o",
            str(tmp_path / "v.exr"), "--ranks", "2", flag, value.format(tmp=tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfsim: error: ") and "\n" not in err and part in err, err
    assert list(tmp_path.iterdir()) == []                   # nothing written


def test_the_supervised_ranks_get_the_new_spellings():
    argv = ["cluster", "lightfield", "S", "--size", "8x6", "--ranks", "2", "--scale=0.3",
            "--ranks=3", "-D", "display.h=0.5", "-o", "v.exr"]
    assert _without_ranks(argv) == ["cluster", "lightfield", "S", "--projector-size", "8x6",
                                    "--model-size=0.3", "-D", "display.h=0.5", "-o", "v.exr"]
    parsed = build_parser().parse_args(_without_ranks(argv[:3] + ["--display", "small"]
                                                      + argv[3:]))
    assert parsed.projector_size == (8, 6) and parsed.model_size == 0.3
    assert not getattr(parsed, "_deprecations", [])


@pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (pip install mpich)")
def test_json_prints_the_summary_and_stats_hold_it(neghip_store, tmp_path):
    pytest.importorskip("mpi4py")
    out, stats = tmp_path / "v.exr", tmp_path / "s.json"
    p = subprocess.run([MPIEXEC, "-n", "2", str(BIN / "lfsim"), "cluster", "lightfield",
                        str(neghip_store.path), "--display", "small", "--projector-size", "8x6",
                        "-D", "display.projectors.count=2", "--frames", "1", "-o", str(out),
                        "--stats", str(stats), "--json"],
                       capture_output=True, text=True, timeout=60,
                       env={**os.environ, "LFSIM_BACKEND": "llvm"})
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["views"] == [0, 1] and summary["resolution"] == [8, 6]
    assert summary["ranks"] == 2 and summary["frames"] == 1 and summary["output"] == str(out)
    record = json.loads(stats.read_text())
    assert {k: record[k] for k in summary} == summary and len(record["nodes"]) == 1
    assert out.is_file()
