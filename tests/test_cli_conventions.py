"""Command-line conventions of issue 14, on every subcommand: --version, -q/-v, --backend after the
subcommand, --json, renamed flags with deprecated spellings, negative coordinate lists, -D
overrides of TOML keys, defaults and units in --help, output paths checked before any work, a
laptop-sized CPU default for light fields, and steady-frame timing (render --benchmark)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from lfsim._overrides import apply_overrides, parse_assignment
from lfsim.cli import build_parser, main
from lfsim.commands import _args
from lfsim.commands.lightfield import projector_size
from lfsim.display_model import Display
from lfsim.errors import LfsimError
from lfsim.renderer.tf.transfer_function import TransferFunction


def leaf_parsers(parser=None, path=()):
    """``(command path, parser)`` of every subcommand that takes arguments itself."""
    parser = parser or build_parser()
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs and path:
        yield path, parser
    for sub in subs:
        for name, child in sub.choices.items():
            yield from leaf_parsers(child, path + (name,))


LEAVES = dict(leaf_parsers())


def one_error_line(capsys, argv, *parts) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfsim: error: ") and "\n" not in err, err
    for p in parts:
        assert p in err, (p, err)
    return err


# -- --version, -q/-v, --backend ------------------------------------------------------------------
def test_version(capsys):
    from lfsim import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"lfsim {__version__}"


@pytest.mark.parametrize("path", sorted(LEAVES), ids=" ".join)
def test_every_subcommand_takes_quiet_verbose_and_backend(path):
    options = {s for a in LEAVES[path]._actions for s in a.option_strings}
    assert {"-q", "--quiet", "-v", "--verbose", "--backend"} <= options, path


def test_backend_before_or_after_the_subcommand():
    parse = build_parser().parse_args
    assert parse(["info", "s"]).backend is None
    assert parse(["--backend", "llvm", "info", "s"]).backend == "llvm"
    assert parse(["info", "s", "--backend", "llvm"]).backend == "llvm"
    assert parse(["--backend", "cuda", "info", "s", "--backend", "llvm"]).backend == "llvm"


def test_quiet_drops_the_report_but_not_json_and_verbose_adds_the_traceback(neghip_store, capsys,
                                                                            tmp_path):
    assert main(["info", str(neghip_store.path), "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["info", str(neghip_store.path), "-q", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["content_digest"]
    assert main(["info", str(tmp_path), "-v"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1].startswith("lfsim: error:")


def test_quiet_turns_off_progress_of_commands_with_no_progress():
    from lfsim.cli import _verbosity

    args = argparse.Namespace(quiet=True, verbose=0, no_progress=False)
    _verbosity(args)
    assert args.no_progress is True


# -- one meaning per flag; renamed flags -----------------------------------------------------------
RENAMED = [  # (command, new, old)
    (("render",), "--camera-fov", "--fov"),
    (("lightfield",), "--display-fov", "--fov"), (("lightfield",), "--projector-size", "--size"),
    (("lightfield",), "--model-size", "--scale"), (("observe",), "--eye-fov", "--fov"),
    (("observe",), "--eye-size", "--size"), (("observe",), "--model-size", "--scale"),
    (("display", "show"), "--model-size", "--scale"),
]


@pytest.mark.parametrize("path, new, old", RENAMED)
def test_old_spellings_are_deprecated_aliases(path, new, old):
    action = next(a for a in LEAVES[path]._actions if new in a.option_strings)
    assert isinstance(action, _args.Renamed) and old in action.deprecated
    value = "40" if "fov" in new else "0.5" if "model" in new else "32x24"
    ns = argparse.Namespace()
    action(LEAVES[path], ns, action.type(value), old)
    assert getattr(ns, action.dest) == action.type(value)
    assert ns._deprecations == [f"lfsim: warning: {old} is deprecated and will be removed; "
                                f"use {new}"]
    ns = argparse.Namespace()
    action(LEAVES[path], ns, action.type(value), new)
    assert not getattr(ns, "_deprecations", [])


def test_the_deprecation_warning_is_printed_once_after_a_run(neghip_store, tmp_path, capsys):
    out = tmp_path / "a.png"
    assert main(["render", str(neghip_store.path), "-o", str(out), "--size", "16x12", "--fov",
                 "30", "--frames", "1"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["lfsim: warning: --fov is deprecated and will be removed; use --camera-fov"]
    assert main(["render", str(neghip_store.path), "-o", str(out), "--size", "16x12",
                 "--camera-fov", "30", "--frames", "1"]) == 0
    assert "deprecated" not in capsys.readouterr().err


def test_an_error_names_the_spelling_typed_and_stays_one_line(capsys, tmp_path):
    one_error_line(capsys, ["lightfield", tmp_path, "--display", "small", "-o", tmp_path / "v.exr",
                            "--size", "0x4"], "--size 0x4")
    one_error_line(capsys, ["lightfield", tmp_path, "--display", "small", "-o", tmp_path / "v.exr",
                            "--projector-size", "0x4"], "--projector-size 0x4")


# study, sequence and cluster are being written elsewhere; their flags follow when they settle
RENAMING_DONE = [p for p in LEAVES if p[0] not in ("study", "sequence", "cluster")]


def test_no_flag_name_has_two_meanings():
    """The old ambiguous names exist only as deprecated aliases; every FOV flag names its axis."""
    for path in RENAMING_DONE:
        parser = LEAVES[path]
        for a in parser._actions:
            for name in ("--fov", "--scale"):
                if name in a.option_strings:
                    assert name in getattr(a, "deprecated", ()), (path, name)
            if "--size" in a.option_strings and "--size" not in getattr(a, "deprecated", ()):
                assert "of the image written" in a.help or "picture written" in a.help, path
            if any("fov" in s for s in a.option_strings):
                assert "horizontal" in a.help or "vertical" in a.help, (path, a.option_strings)


# -- --help ----------------------------------------------------------------------------------------
def test_help_shows_defaults_units_metavars_and_tf_presets():
    text = LEAVES[("render",)].format_help()
    for part in ("(default: 1024x576)", "(default: 0,0,2.2)", "--eye X,Y,Z", "--size WxH",
                 "degrees", "(default: 30)", "MiB", "ct_bone", "mri_head"):
        assert part in " ".join(text.split()), part
    text = " ".join(LEAVES[("lightfield",)].format_help().split())
    assert "holovizio72" in text and "--position X,Y,Z" in text and "on the CPU" in text
    assert "None" not in LEAVES[("observe",)].format_help()       # no "(default: None)"
    assert "START:STOP:N" in LEAVES[("observe",)].format_help()


# -- negative coordinate lists ---------------------------------------------------------------------
def _minimal_argv(path, parser, skip):
    """Every required argument of ``parser`` with a value its type accepts."""
    argv = list(path)
    for a in parser._actions:
        if a.option_strings and not a.required or skip in a.option_strings:
            continue
        value = "1,2,3" if getattr(a.type, "coordinates", False) else "x"
        argv += [a.option_strings[0], value] if a.option_strings else [value]
    return argv


COORDINATE_OPTIONS = [(path, a.option_strings[0], a.type)
                      for path, parser in LEAVES.items() for a in parser._actions
                      if a.option_strings and getattr(a.type, "coordinates", False)]


def test_every_coordinate_option_is_found():
    found = {(p, o) for p, o, _ in COORDINATE_OPTIONS}
    assert {(("observe",), "--eye"), (("render",), "--eye"), (("lightfield",), "--position"),
            (("display", "show"), "--rotation"), (("observe",), "--zone-x")} <= found


@pytest.mark.parametrize("path, option, kind", COORDINATE_OPTIONS,
                         ids=[" ".join(p) + " " + o for p, o, _ in COORDINATE_OPTIONS])
def test_negative_coordinates_as_a_separate_value(path, option, kind):
    parser = build_parser()
    text = "-5:-1:3" if kind is _args.span else "-1,0,-2"      # ints: --shape too
    argv = _minimal_argv(path, LEAVES[path], option) + [option, text]
    args = parser.parse_args(_args.join_negative_values(argv, _args.coordinate_options(parser)))
    value = getattr(args, next(a.dest for a in LEAVES[path]._actions if option in a.option_strings))
    value = value[-1] if isinstance(value, list) else value          # append actions (--eye)
    np.testing.assert_array_equal(value, kind(text))


def test_join_negative_values_leaves_everything_else():
    opts = {"--eye"}
    assert _args.join_negative_values(["--eye", "-1,0,2", "--h", "-0.5", "--", "--eye", "-1"],
                                      opts) == ["--eye=-1,0,2", "--h", "-0.5", "--", "--eye", "-1"]
    assert _args.join_negative_values(["--eye", "--tf", "x"], opts) == ["--eye", "--tf", "x"]


# -- -D overrides ----------------------------------------------------------------------------------
def test_parse_assignment_reads_toml_literals():
    assert parse_assignment("display.projectors.count=48") == ("display.projectors.count", 48)
    assert parse_assignment("a.b=1.5") == ("a.b", 1.5)
    assert parse_assignment("a.b=true") == ("a.b", True)
    assert parse_assignment("a.b=[96, 72]") == ("a.b", [96, 72])
    assert parse_assignment('a.b="arc"') == ("a.b", "arc") == parse_assignment("a.b=arc")
    for bad in ("a.b", "=1", "a..b=1", "a.b=[1,", "a.b="):
        with pytest.raises(LfsimError, match="-D"):
            parse_assignment(bad)
    table = {"x": {"y": 1}}
    assert apply_overrides(table, {"x.y": 2, "z.w": 3}, "t") == {"x": {"y": 2}, "z": {"w": 3}}
    assert table == {"x": {"y": 1}}                                  # a copy
    with pytest.raises(LfsimError, match="x.y is a value"):
        apply_overrides(table, {"x.y.z": 1}, "t")


def test_display_and_tf_load_with_overrides():
    small = Display.load("small")
    four = Display.load("small", {"projectors.count": 4, "projectors.spacing": 0.8})
    assert (four.projector_count, four.projector_spacing) == (4, 0.8)
    assert small.projector_count == 8 and Display.load("small", {}) == small
    with pytest.raises(LfsimError, match="projectors.cuont"):
        Display.load("small", {"projectors.cuont": 4})                # the stage's own validation
    tf = TransferFunction.load("moderately_opaque", {"extinction": [[0.0, 0.0], [1.0, 7.0]]})
    assert tf.evaluate("extinction", 0.5) == pytest.approx(3.5)
    with pytest.raises(LfsimError, match="nosuch"):
        TransferFunction.load("moderately_opaque", {"nosuch": 1})


def test_cli_overrides_reach_the_display_and_the_tf(neghip_store, tmp_path, capsys):
    out = tmp_path / "v.exr"
    assert main(["lightfield", str(neghip_store.path), "--display", "small", "-o", str(out),
                 "--projector-size", "8x6", "--frames", "1", "--json",
                 "-D", "display.projectors.count=4", "--set", "display.projectors.spacing=0.8"]) == 0
    assert json.loads(capsys.readouterr().out)["views"] == [0, 1, 2, 3]
    # a transparent transfer function (no extinction) renders an empty image
    png = tmp_path / "a.png"
    for extinction, empty in (("[[0.0, 0.0]]", True), ("[[0.0, 0.0], [0.3, 80.0]]", False)):
        assert main(["render", str(neghip_store.path), "-o", str(png), "--size", "16x12",
                     "--frames", "1", "-D", f"tf.extinction={extinction}"]) == 0
        from PIL import Image

        assert np.all(np.asarray(Image.open(png)) == 0) == empty, extinction
    one_error_line(capsys, ["render", neghip_store.path, "-o", png, "-D", "tf.nosuch=1"], "nosuch")
    one_error_line(capsys, ["render", neghip_store.path, "-o", png, "-D", "display.x=1"], "tf.")
    one_error_line(capsys, ["observe", "x.exr", "--eye", "0,0,2", "-o", tmp_path / "o",
                            "-D", "display.projectors.count=4"], "--display")


# -- output paths before any work ------------------------------------------------------------------
@pytest.mark.parametrize("argv, message", [
    (["render", "{nostore}", "-o", "{tmp}/a.jpg"], ".png or .exr"),
    (["render", "{nostore}", "-o", "{tmp}/no/a.png"], "does not exist"),
    (["render", "{nostore}", "-o", "{tmp}/a.png", "--stats", "{tmp}/s.txt"], ".json"),
    (["lightfield", "{nostore}", "--display", "small", "-o", "{tmp}/v.png"], ".exr"),
    (["lightfield", "{nostore}", "--display", "small", "-o", "{tmp}/no/v.exr"], "does not exist"),
    (["lightfield", "{nostore}", "--display", "small", "-o", "{tmp}/v.exr", "--sheet",
      "{tmp}/s.jpg"], ".png"),
    (["observe", "{nostore}", "--eye", "0,0,2", "-o", "{tmp}/no/o"], "does not exist"),
    (["display", "show", "small", "-o", "{tmp}/r.jpg"], ".png"),
    (["preprocess", "{nostore}", "-o", "{tmp}/no/s.lfs"], "does not exist"),
])
def test_output_paths_are_checked_before_reading_anything(capsys, tmp_path, argv, message):
    argv = [a.format(nostore=tmp_path / "missing_input", tmp=tmp_path) for a in argv]
    err = one_error_line(capsys, argv, message)
    assert "missing_input" not in err                          # failed on the output, not input
    assert list(tmp_path.iterdir()) == []


# -- CPU default of light fields -------------------------------------------------------------------
def test_cpu_light_fields_default_to_a_laptop_size(capsys):
    h72 = Display.preset("holovizio72")
    assert h72.projector_resolution == (800, 600)
    assert projector_size(None, h72, "cuda") == (800, 600)
    w, h = projector_size(None, h72, "llvm")
    assert (w, h) == (200, 150) and w * h <= 200 * 150
    assert "--projector-size 800x600" in capsys.readouterr().err
    small = Display.preset("small")
    assert projector_size(None, small, "llvm") == small.projector_resolution
    assert projector_size((9, 7), h72, "llvm") == (9, 7)
    assert capsys.readouterr().err == ""


# -- --json and a steady frame ---------------------------------------------------------------------
def test_render_benchmark_reports_the_median_steady_frame(neghip_store, tmp_path, capsys):
    assert main(["render", str(neghip_store.path), "-o", str(tmp_path / "a.png"),
                 "--size", "16x12", "--benchmark", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    bench = result["benchmark"]
    assert bench["frames"] == 3 and len(bench["frame_ms"]) == 3
    assert bench["median_ms"] == pytest.approx(float(np.median(bench["frame_ms"])))
    assert result["frames"] >= 1 and result["output"].endswith("a.png")
    one_error_line(capsys, ["render", neghip_store.path, "-o", tmp_path / "b.png",
                            "--benchmark", "-1"], "--benchmark")


def test_display_show_json(tmp_path, capsys):
    pytest.importorskip("pyvista")
    assert main(["display", "show", "small", "-o", str(tmp_path / "r.png"), "--size",
                 "64x48", "--frusta", "0", "--json", "-D", "display.projectors.count=4",
                 "-D", "display.projectors.spacing=0.8"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["display"]["projectors"]["count"] == 4 and (tmp_path / "r.png").is_file()


# -- progress bars ---------------------------------------------------------------------------------
def test_progress_bars_are_off_without_a_tty_and_with_quiet(monkeypatch, capsys):
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    monkeypatch.setattr("sys.stderr", tty)
    with _args.progress(argparse.Namespace(quiet=False), "converge", 3) as bar:
        bar.update()
        assert not bar.disable
    assert "converge" in tty.getvalue()                     # drawn on a terminal
    with _args.progress(argparse.Namespace(quiet=True), "converge", 3) as bar:
        assert bar.disable                                   # -q
    monkeypatch.setattr("sys.stderr", io.StringIO())        # a pipe or a log file
    with _args.progress(argparse.Namespace(quiet=False), "converge", 3) as bar:
        assert bar.disable


def test_render_convergence_ticks_the_bar_once_per_frame(neghip_store, tmp_path, monkeypatch,
                                                         capsys):
    ticks = []
    real = _args.progress

    def counting(args, desc, *a, **kw):
        bar = real(args, desc, *a, **kw)
        update = bar.update
        bar.update = lambda n=1: (ticks.append(desc), update(n))
        return bar
    monkeypatch.setattr("lfsim.commands.render.progress", counting)
    assert main(["render", str(neghip_store.path), "-o", str(tmp_path / "a.png"), "--size",
                 "16x12", "--json", "--benchmark", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert ticks.count("render") == result["frames"] and ticks.count("benchmark") == 2


def test_observe_json_is_the_metrics_record(neghip_store, tmp_path, capsys):
    exr = tmp_path / "v.exr"
    assert main(["lightfield", str(neghip_store.path), "--display", "small", "-o", str(exr),
                 "--projector-size", "8x6", "--frames", "1", "-q"]) == 0
    assert capsys.readouterr().out == ""
    assert main(["observe", str(exr), "--eye", "-0.1,0.1,2", "--eye-size", "16x9", "-o",
                 str(tmp_path / "o"), "--no-flip", "--json"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert [e["eye"] for e in record["eyes"]] == [[-0.1, 0.1, 2.0]]
    assert record == json.loads((tmp_path / "o" / "metrics.json").read_text())


# -- deprecated Python names -----------------------------------------------------------------------
def test_old_loader_names_still_work_and_warn():
    from lfsim import cli
    from lfsim.commands import lightfield

    with pytest.warns(DeprecationWarning, match="TransferFunction.load"):
        tf = cli.load_tf("ct_bone")
    assert tf == TransferFunction.load("ct_bone") == TransferFunction.preset("ct_bone")
    with pytest.warns(DeprecationWarning, match="Display.load"):
        d = lightfield.load_display("small", h=0.5)
    assert d.h == 0.5 and d.projector_count == Display.load("small").projector_count
    assert cli.open_source and cli._size("4x3") == (4, 3) and cli._triple(float)("1,2,3")
