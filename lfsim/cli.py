"""lfsim — light-field display simulation: one command, one subcommand per pipeline stage.

Bad input ends in a one-line ``lfsim: error: ...`` on stderr and exit status 2, never a traceback.
This module is the shell only: the parser, the error handling and the registration of the
subcommands, each of which lives in :mod:`lfsim.commands` (``add_parser(sub)`` and a run function);
shared argument types are in :mod:`lfsim.commands._args`.
"""

from __future__ import annotations

import argparse
import sys

from .commands import cluster, display, lightfield, observe, sequence, study
from .commands import info, preprocess, render
from .commands._args import size as _size, triple as _triple  # noqa: F401  (old names)
from .commands.preprocess import open_source  # noqa: F401  (old name: lfsim.cli.open_source)
from .errors import LfsimError


def load_tf(spec: str):
    """Deprecated alias of :meth:`lfsim.renderer.transfer_function.TransferFunction.load` (kept
    for one release)."""
    import warnings

    from .renderer.transfer_function import TransferFunction

    warnings.warn("lfsim.cli.load_tf is deprecated; use "
                  "lfsim.renderer.transfer_function.TransferFunction.load", DeprecationWarning,
                  stacklevel=2)
    return TransferFunction.load(spec)


# -- entry point ----------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lfsim", description=__doc__.splitlines()[0])
    parser.add_argument("--backend", choices=("auto", "llvm", "cuda"), default=None,
                        help="Dr.Jit backend (default: $LFSIM_BACKEND or auto: CUDA if usable)")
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
    return parser


def _quiet_warnings() -> None:
    """One line per lfsim warning; no asyncio noise. zarr-python reads on an asyncio loop: after a
    failed chunk read its other tasks are destroyed pending at exit, and asyncio logs each with its
    stack (40-100 lines) after lfsim's one-line error."""
    import logging
    import warnings

    from .renderer.loader import BrickReadWarning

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


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _quiet_warnings()
    try:
        if args.backend:
            from . import backend

            backend.select(args.backend)
        status = args.run(args)  # a command may return 1 (a failed check)
    except LfsimError as e:
        print(f"lfsim: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # unreadable input, full disk: say it in one line
        print(f"lfsim: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lfsim: interrupted", file=sys.stderr)
        return 130
    return status if isinstance(status, int) else 0


if __name__ == "__main__":
    sys.exit(main())
