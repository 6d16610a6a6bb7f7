"""Argument types and checks shared by the subcommands (one definition of ``WxH``, ``X,Y,Z``,
``--tf``, ``--display`` and "an output path that can be written"), so every subcommand reads and
rejects them the same way."""

from __future__ import annotations

import argparse
import contextlib
import warnings
from pathlib import Path

from ..errors import LfsimError


def size(text: str) -> tuple[int, int]:
    """``'WxH'`` -> ``(W, H)`` pixels."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT") from None
    return w, h


def triple(kind):
    """A type for ``X,Y,Z`` (also ``XxYxZ``): three values of ``kind``."""
    def parse(text: str):
        parts = text.replace("x", ",").split(",")
        try:
            values = tuple(kind(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not three comma-separated numbers") from None
        if len(values) != 3:
            raise argparse.ArgumentTypeError(f"{text!r} must have three values")
        return values
    parse.coordinates = True          # marks a coordinate list (see lfsim.cli's argv rewrite)
    return parse


def check_output(flag: str, path, suffixes: tuple[str, ...]) -> None:
    """Fail before any work when ``path`` has the wrong type or its folder does not exist."""
    if path is None:
        return
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        raise LfsimError(f"{flag} {path}: the file must end in {' or '.join(suffixes)} "
                         f"(got {path.suffix or 'no suffix'!r})")
    if not path.resolve().parent.is_dir():
        raise LfsimError(f"{flag} {path}: folder {path.parent} does not exist; create it first")


def span(text: str):
    """``'START:STOP:N'`` -> ``numpy.linspace(START, STOP, N)`` (``N >= 1``)."""
    import numpy as np

    try:
        a, b, n = text.split(":")
        a, b, n = float(a), float(b), int(n)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not START:STOP:N") from None
    if n < 1 or not (np.isfinite(a) and np.isfinite(b)):
        raise argparse.ArgumentTypeError(f"{text!r}: START, STOP finite and N >= 1")
    return np.linspace(a, b, n)


span.coordinates = True


def add_mesh_option(group, where: str) -> None:
    """``--mesh FILE[:KEY=VALUE...]``, repeatable (:func:`lfsim.display_model.meshes.parse_mesh_spec`)."""
    group.add_argument("--mesh", action="append", default=[], metavar="FILE[:KEY=VALUE...]",
                       help=f"surface mesh (OBJ, PLY, STL, GLB, glTF) drawn {where}, repeatable; "
                       "options frame=display|model, color=R,G,B, opacity=A, occludes=yes|no, "
                       "scale=S, translate=X,Y,Z (lfsim.display_model.meshes)")


def add_renderer_options(parser, lod_help: str = "level-of-detail target"):
    """The ``renderer`` group shared by render and lightfield (RenderSettings and
    WorkingSetSettings); returns the group for command-specific additions."""
    g = parser.add_argument_group("renderer")
    g.add_argument("--frames", type=int, default=0, help="frames to render (0: until converged)")
    g.add_argument("--voxels-per-pixel", type=float, default=1.0, help=lod_help)
    g.add_argument("--cache-mb", type=float, default=600.0,
                   help="brick cache budget, MiB of device memory (on the CPU the gradient atlas "
                   "stores 5 bytes per voxel: a fifth of the bricks of the GPU's 8-bit texture)")
    g.add_argument("--no-culling", action="store_true", help="ignore visibility feedback")
    g.add_argument("--traversal", choices=("stackless", "kd_restart"), default="stackless",
                   help="how rays walk the brick tree (RenderSettings.traversal)")
    g.add_argument("--step", type=float, default=1.0,
                   help="sample step in voxels of the level (RenderSettings.step)")
    return g


def add_scene_option(parser) -> None:
    """``--scene SCENE.toml`` (:mod:`lfsim.display_model.scene`): the illustrative tools."""
    parser.add_argument(
        "--scene", default=None, metavar="SCENE.toml",
        help="scene file: transfer function, compositor (dvr, or mimda with gamma), refraction, "
        "multilevel, shading, the enhancer chain in order (clip_plane, probe, band_picker, "
        "view_layer, multilevel_shading; poses in display metres) and overlays (cursor, meshes); "
        "examples in experiments/scenes/. Precedence: defaults < scene < flags and -D")


def scene_from_args(args):
    """The ``--scene`` file (an empty scene without one) with its ``-D scene.*`` overrides, then
    the flags replacing its keys."""
    from ..display_model.scene import Scene

    path, extra = getattr(args, "scene", None), overrides(args, "scene")
    scene = (Scene.from_dict({}, "-D scene.*").with_overrides(extra) if path is None
             else Scene.load(path, extra))
    return scene.apply_flags(args)


# -- renamed flags -------------------------------------------------------------------------------
class Renamed(argparse.Action):
    """``store`` under the new name; an old spelling (``deprecated=``) still works for one release
    and leaves a one-line notice in ``namespace._deprecations``, which :func:`lfsim.cli.main`
    prints on stderr after the run (so an error stays the one line a script reads)."""

    def __init__(self, option_strings, dest, *, deprecated=(), **kwargs):
        self.deprecated = tuple(deprecated)
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        spelled = dict(getattr(namespace, "_spelled", {}))
        spelled[self.dest] = option_string
        namespace._spelled = spelled
        if option_string in self.deprecated:
            notices = list(getattr(namespace, "_deprecations", []))
            notices.append(f"lfsim: warning: {option_string} is deprecated and will be removed; "
                           f"use {self.option_strings[0]}")
            namespace._deprecations = notices
        setattr(namespace, self.dest, values)


@contextlib.contextmanager
def key_notices(args):
    """Inside: an input file's old key (:class:`lfsim._params.DeprecatedKey`, e.g. a sequence's
    ``[camera] fov_deg``) becomes a one-line notice in ``args._deprecations``, printed after the
    run as a renamed flag's is (Python hides a DeprecationWarning raised outside ``__main__``);
    other warnings show as usual."""
    from .._params import DeprecatedKey

    caught: list = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", DeprecatedKey)
            yield
    finally:                      # outside the recording: shown warnings go where they went
        notices = list(getattr(args, "_deprecations", []))
        for w in caught:
            if issubclass(w.category, DeprecatedKey):
                notices.append(f"lfsim: warning: {w.message}")
            else:
                warnings.showwarning(w.message, w.category, w.filename, w.lineno, w.file, w.line)
        args._deprecations = notices


def spelled(args, name: str) -> str:
    """The option string the user typed for the renamed flag ``name`` (e.g. ``--projector-size``
    or its old ``--size``), so an error names what is on the command line."""
    dest = name.lstrip("-").replace("-", "_")
    return getattr(args, "_spelled", {}).get(dest, name)


def renamed(group, name: str, *old: str, **kwargs) -> argparse.Action:
    """``group.add_argument(name, ...)`` that also accepts the deprecated spellings ``old``."""
    kwargs.setdefault("dest", name.lstrip("-").replace("-", "_"))
    return group.add_argument(name, *old, action=Renamed, deprecated=old, **kwargs)


# -- loaders with -D overrides -------------------------------------------------------------------
def add_placement_options(parser) -> None:
    """``--position``, ``--rotation``, ``--model-size`` (old ``--scale``): where the model sits in
    the display (metres, degrees), shared by ``lightfield`` and ``cluster lightfield``."""
    g = parser.add_argument_group("placement (display metres: screen centred at 0, z towards viewers)")
    g.add_argument("--position", type=triple(float), default=(0.0, 0.0, 0.0),
                   help="X,Y,Z of the model's centre (default 0,0,0)")
    g.add_argument("--rotation", type=triple(float), default=(0.0, 0.0, 0.0),
                   help="RX,RY,RZ degrees about the display's x, then y, then z axes")
    renamed(g, "--model-size", "--scale", type=float, default=None, metavar="M",
            help="length of the model's longest side in metres (default: fit the workspace)")


def check_light_field_numbers(args, positive: dict) -> None:
    """The numbers ``lightfield`` and ``cluster lightfield`` share: ``--frames`` >= 0, the
    projector size, the model size, and every flag of ``positive`` (flag -> value) > 0."""
    if args.frames < 0:
        raise LfsimError(f"--frames {args.frames} must be >= 0 (0: until converged)")
    if args.projector_size is not None and min(args.projector_size) < 1:
        raise LfsimError(f"{spelled(args, '--projector-size')} {args.projector_size[0]}x"
                         f"{args.projector_size[1]} must be at least 1x1 pixels")
    if args.model_size is not None and not args.model_size > 0:
        raise LfsimError(f"{spelled(args, '--model-size')} {args.model_size:g} must be > 0 m")
    for flag, v in positive.items():
        if not v > 0:
            raise LfsimError(f"{flag} {v:g} must be > 0")


def add_overrides(parser, *targets: str) -> None:
    """``-D KEY=VALUE`` / ``--set KEY=VALUE`` (repeatable) for the TOML tables ``targets``."""
    examples = {"display": "display.projectors.count=48", "tf": "tf.extinction=[[0,0],[1,20]]",
                "scene": "scene.gamma=0.3"}
    parser.add_argument("-D", "--set", action="append", default=[], dest="overrides",
                        metavar="KEY=VALUE",
                        help="override a key of the " + " or ".join(
                            {"display": "display", "tf": "transfer function",
                             "scene": "scene"}[t] for t in targets)
                        + " TOML, the value a TOML literal, e.g. "
                        + ", ".join(examples[t] for t in targets) + "; repeatable")
    parser.set_defaults(override_targets=targets)


def overrides(args, target: str) -> dict:
    """The ``-D`` overrides of ``target`` (``'display'``, ``'tf'`` or ``'scene'``), keys without
    the prefix (``{}`` for a target the command does not take)."""
    from .._overrides import split_overrides

    targets = getattr(args, "override_targets", ())
    if target not in targets:
        return {}
    return split_overrides(getattr(args, "overrides", []), targets)[target]


def tf_from_args(args, spec: str | None = None):
    """``--tf`` (or ``spec``) with the ``-D tf.*`` overrides; None when neither names one."""
    from ..renderer.tf.transfer_function import TransferFunction

    spec = args.tf if spec is None else spec
    extra = overrides(args, "tf")
    if spec is None:
        if extra:
            raise LfsimError("-D tf.* overrides a transfer function: add --tf NAME_OR_FILE")
        return None
    return TransferFunction.load(spec, extra)


def display_from_args(args):
    """``--display`` with the ``-D display.*`` overrides; None when no display is named."""
    from ..display_model import Display

    extra = overrides(args, "display")
    if args.display is None:
        if extra:
            raise LfsimError("-D display.* overrides a display: add --display NAME_OR_FILE")
        return None
    return Display.load(args.display, extra)


def tf_help(default: str | None) -> str:
    """Help of ``--tf``: what it takes and the presets shipped."""
    from ..renderer.tf.transfer_function import TransferFunction

    return ("transfer function: a preset name or a TOML file; presets: "
            + ", ".join(TransferFunction.presets())
            + (f" (default: {default})" if default else ""))


def display_help(what: str = "display") -> str:
    """Help of ``--display``: a preset or a TOML file, the presets listed."""
    from ..display_model.display import available_presets

    return f"{what}: a preset name or a TOML file; presets: {', '.join(available_presets())}"


# -- common options and help ---------------------------------------------------------------------
def add_common(parser) -> None:
    """-q/-v, and --backend after the subcommand (default SUPPRESS: the global one stays)."""
    g = parser.add_argument_group("common options")
    g.add_argument("-q", "--quiet", action="store_true", default=False,
                   help="no progress bars and no report on stdout (--json output stays)")
    g.add_argument("-v", "--verbose", action="count", default=0,
                   help="more detail on stderr: lfsim's log (-v info, -vv debug) and the "
                   "traceback of an error")
    g.add_argument("--backend", choices=("auto", "llvm", "cuda"), default=argparse.SUPPRESS,
                   help="Dr.Jit backend, as before the subcommand")


class HelpFormatter(argparse.HelpFormatter):
    """Every option's default in its help (unless the help says it, or there is none), written
    the way the option is typed: ``1024x576``, ``0,0,2.2``."""

    def _get_help_string(self, action):
        help = action.help or ""
        d = action.default
        if ("default" in help or d is None or d is False or d == [] or d is argparse.SUPPRESS
                or not action.option_strings or isinstance(action, argparse._VersionAction)
                or action.nargs == 0):
            return help
        if action.type is size:
            text = f"{d[0]}x{d[1]}"
        elif isinstance(d, (tuple, list)):
            text = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in d)
        else:
            text = f"{d:g}" if isinstance(d, float) else str(d)
        return f"{help} (default: {text})".replace("%", "%%")


def finish(parser) -> None:
    """Conventions every subcommand shares, applied after it has added its arguments: the help
    formatter, ``WxH`` / ``X,Y,Z`` metavars, -q/-v/--backend (leaf parsers)."""
    parser.formatter_class = HelpFormatter
    nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for action in parser._actions:
        if action.metavar is None and action.option_strings:
            if action.type is size:
                action.metavar = "WxH"
            elif getattr(action.type, "coordinates", False) and action.type is not span:
                action.metavar = "X,Y,Z"
            elif action.type is span:
                action.metavar = "START:STOP:N"
    for sub in nested:
        for child in sub.choices.values():
            finish(child)
    if not nested and not any("--quiet" in a.option_strings for a in parser._actions):
        add_common(parser)


def coordinate_options(parser) -> set[str]:
    """Option strings whose value is a coordinate list (may start with '-') in any parser; an
    option string that takes something else anywhere is left out."""
    coords, other = set(), set()

    def walk(p):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for child in a.choices.values():
                    walk(child)
            elif a.option_strings:
                (coords if getattr(a.type, "coordinates", False) else other).update(a.option_strings)
    walk(parser)
    return coords - other


def join_negative_values(argv: list[str], options: set[str]) -> list[str]:
    """``['--eye', '-0.5,0,2']`` -> ``['--eye=-0.5,0,2']`` for the coordinate ``options``.

    argparse takes a token that starts with '-' for an option unless it is a plain negative
    number, so ``--eye -0.5,0,2`` fails with "expected one argument"; the ``=`` form is
    unambiguous. Only a value that starts like a number (``-0``, ``-.5``) is joined."""
    import re

    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok == "--":                                   # positionals only from here
            return out + argv[i:]
        if tok in options and i + 1 < len(argv) and re.match(r"-\.?\d", argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


# -- progress ------------------------------------------------------------------------------------
def progress(args, desc: str, total: int | None = None, unit: str = "frame", iterable=None):
    """A tqdm bar on stderr for a long step: off with -q, and off without a TTY (``disable=None``)
    so logs and pipes get no carriage-return noise. A context manager with ``bar.update()``, or
    an iterator over ``iterable``."""
    import sys

    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr, leave=False,
                disable=True if getattr(args, "quiet", False) else None)
