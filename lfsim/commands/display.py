"""``lfsim display show DISPLAY -o rig.png``: a 3-D picture of the display rig.

Screen, side mirrors, physical and mirrored projectors, a few frusta, the viewing zone, the
virtual observer ``V`` and the given eyes (:mod:`lfsim.display_model.rig`), drawn off-screen; with
``--store`` also the box of the model where ``lfsim lightfield`` would place it (fitted to the
workspace, or at ``--position`` / ``--rotation`` / ``--scale``). The output path is checked
before any work; the PNG appears whole or not at all.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import LfsimError
from ._args import add_overrides, display_from_args, display_help, renamed, size, spelled, triple


def add_parser(sub) -> None:
    p = sub.add_parser("display", help="look at a display configuration",
                       description="Tools for a display preset or TOML file.")
    actions = p.add_subparsers(dest="display_command", required=True)
    show = actions.add_parser("show", help="draw the rig in 3-D into a PNG (off-screen)",
                              description=__doc__.splitlines()[0])
    show.add_argument("display", help=display_help())
    add_overrides(show, "display")
    show.add_argument("--json", action="store_true", help="print what was drawn as JSON")
    show.add_argument("-o", "--output", required=True, help="PNG to write (its folder must exist)")
    show.add_argument("--store", help="brick store whose placed box to draw")
    show.add_argument("--position", type=triple(float), help="X,Y,Z model centre, metres")
    show.add_argument("--rotation", type=triple(float), help="RX,RY,RZ model rotation, degrees")
    renamed(show, "--model-size", "--scale", type=float, metavar="M",
            help="model's longest edge, metres")
    show.add_argument("--eye", type=triple(float), action="append", default=[],
                      help="X,Y,Z eye position in metres; repeatable")
    show.add_argument("--frusta", type=int, default=4,
                      help="centres of projection whose frustum to draw (default 4)")
    show.add_argument("--size", type=size, default=(1600, 1000),
                      help="width x height of the picture written, pixels")
    show.set_defaults(run=run)


def check_output(path) -> Path:
    """``path`` must be a ``.png`` in an existing folder (checked before any work)."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise LfsimError(f"-o {path}: the picture must be a .png file "
                         f"(got {path.suffix or 'no suffix'!r})")
    if not path.resolve().parent.is_dir():
        raise LfsimError(f"-o {path}: folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise LfsimError(f"-o {path} is a folder; name a .png file")
    return path


def run(args) -> None:
    out = check_output(args.output)
    if args.frusta < 0:
        raise LfsimError(f"--frusta {args.frusta} must be >= 0")
    w, h = args.size
    if min(w, h) < 16:
        raise LfsimError(f"{'--size'} {w}x{h} must be at least 16x16 pixels")
    model = spelled(args, "--model-size")
    if args.model_size is not None and not args.model_size > 0:
        raise LfsimError(f"{model} {args.model_size:g} must be > 0 m")
    if args.store is None and any(v is not None for v in (args.position, args.rotation,
                                                          args.model_size)):
        raise LfsimError(f"--position/--rotation/{model} place a model: add --store STORE")
    from ..display_model.rig import rig_picture

    display = display_from_args(args)
    placement, shape, spacing = None, (1, 1, 1), (1.0, 1.0, 1.0)
    if args.store is not None:
        from ..store.reader import BrickStore
        from .lightfield import resolve_placement

        store = BrickStore(args.store)
        placement = resolve_placement(store, display, args.position, args.rotation,
                                      args.model_size)
        shape = tuple(store.layout.shape)
        spacing = tuple(store.manifest["source"]["spacing_xyz"])
    rig_picture(display, out, placement=placement, model_shape=shape, model_spacing=spacing,
                eyes=args.eye, frusta=args.frusta, size=args.size)
    if args.json:
        import json

        print(json.dumps({"output": str(out), "display": display.to_dict(),
                          "placement": None if placement is None else placement.to_dict(),
                          "eyes": [list(e) for e in args.eye], "frusta": args.frusta,
                          "size": list(args.size)}, indent=1))
    else:
        print(f"wrote {out}")
