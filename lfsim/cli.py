"""lfsim — light-field display simulation: one command, one subcommand per pipeline stage.

Bad input ends in a one-line ``lfsim: error: ...`` on stderr and exit status 2, never a traceback.
This module is the shell only: the parser, the error handling and the registration of the
subcommands, each of which lives in :mod:`lfsim.commands` (``add_parser(sub)`` and a run function);
shared argument types are in :mod:`lfsim.commands._args`.

Conventions every subcommand follows (issue 14): ``-q`` (no progress bars, no report on stdout;
``--json`` output stays), ``-v`` (lfsim's log, an error's traceback), ``--backend`` before or after
the subcommand, defaults and units in ``--help``, coordinate lists that may start with a minus
(``--eye -0.5,0,2``: the argv is rewritten to ``--eye=-0.5,0,2`` before argparse sees it), output
paths checked before any work. A deprecated flag spelling prints one warning line after the run,
not before it, so an error stays the single line a script reads.
"""

from __future__ import annotations

import argparse
import sys

from .commands import cluster, display, lightfield, observe, sequence, study
from .commands import _args, info, preprocess, render
from .commands._args import size as _size, triple as _triple  # noqa: F401  (old names)
from .commands.preprocess import open_source  # noqa: F401  (old name: lfsim.cli.open_source)
from .errors import LfsimError


def load_tf(spec: str):
    """Deprecated alias of :meth:`lfsim.renderer.tf.transfer_function.TransferFunction.load` (kept
    for one release)."""
    import warnings

    from .renderer.tf.transfer_function import TransferFunction

    warnings.warn("lfsim.cli.load_tf is deprecated; use "
                  "lfsim.renderer.tf.transfer_function.TransferFunction.load", DeprecationWarning,
                  stacklevel=2)
    return TransferFunction.load(spec)


# -- entry point ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(prog="lfsim", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"lfsim {__version__}")
    parser.add_argument("--backend", choices=("auto", "llvm", "cuda"), default=None,
                        help="Dr.Jit backend (default: $LFSIM_BACKEND or auto: CUDA if usable); "
                        "also accepted after the subcommand")
    sub = parser.add_subparsers(dest="command", required=True)
    preprocess.add_parser(sub)
    info.add_parser(sub)
    render.add_parser(sub)
    lightfield.add_parser(sub)
    observe.add_parser(sub)
    study.add_parser(sub)
    sequence.add_parser(sub)
    display.add_parser(sub)
    cluster.add_parser(sub)
    _args.finish(parser)             # help defaults, metavars, -q/-v/--backend on every command
    return parser


def _quiet_warnings() -> None:
    """One line per lfsim warning; no asyncio noise. zarr-python reads on an asyncio loop: after a
    failed chunk read its other tasks are destroyed pending at exit, and asyncio logs each with its
    stack (40-100 lines) after lfsim's one-line error."""
    import logging
    import warnings

    from .renderer.octree.loader import BrickReadWarning

    logging.getLogger("asyncio").setLevel(logging.CRITICAL)
    unraisable = sys.unraisablehook

    def drop_zarr_coroutines(u):          # "Exception ignored in: <coroutine ...zarr...>"
        code = getattr(u.object, "cr_code", None)
        if code is None or "zarr" not in code.co_filename:
            unraisable(u)
    sys.unraisablehook = drop_zarr_coroutines
    warnings.filterwarnings("ignore", r"coroutine 'concurrent_map\.", RuntimeWarning)   # zarr's
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, BrickReadWarning):
            print(f"lfsim: warning: {message}", file=sys.stderr)
        else:
            default(message, category, filename, lineno, file, line)
    warnings.showwarning = show


def _verbosity(args) -> None:
    """-q: no progress bars (``--no-progress`` of the commands that have it); -v: lfsim's log."""
    import logging

    if args.quiet and hasattr(args, "no_progress"):
        args.no_progress = True
    if args.verbose:
        logging.basicConfig(stream=sys.stderr, format="lfsim: %(name)s: %(message)s")
        logging.getLogger("lfsim").setLevel(logging.DEBUG if args.verbose > 1 else logging.INFO)


def _run(args):
    """The command, its stdout dropped with -q (unless it prints --json)."""
    import contextlib
    import os

    if not args.quiet or getattr(args, "json", False):
        return args.run(args)
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        return args.run(args)


def main(argv=None) -> int:
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    args = parser.parse_args(_args.join_negative_values(argv, _args.coordinate_options(parser)))
    args.quiet, args.verbose = getattr(args, "quiet", False), getattr(args, "verbose", 0)
    _quiet_warnings()
    _verbosity(args)
    try:
        if args.backend:
            from . import backend

            backend.select(args.backend)
        status = _run(args)  # a command may return 1 (a failed check)
    except (LfsimError, OSError) as e:  # bad input, unreadable input, full disk: one line
        if args.verbose:
            import traceback

            traceback.print_exc()
        print(f"lfsim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lfsim: interrupted", file=sys.stderr)
        return 130
    for notice in getattr(args, "_deprecations", []):   # after the run: an error stays one line
        print(notice, file=sys.stderr)
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
