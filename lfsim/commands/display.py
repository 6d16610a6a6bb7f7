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
from ._args import size, triple


def add_parser(sub) -> None:
    p = sub.add_parser("display", help="look at a display configuration",
                       description="Tools for a display preset or TOML file.")
    actions = p.add_subparsers(dest="display_command", required=True)
    show = actions.add_parser("show", help="draw the rig in 3-D into a PNG (off-screen)",
                              description=__doc__.splitlines()[0])
    show.add_argument("display", help="display preset (holovizio72, small, ...) or TOML file")
    show.add_argument("-o", "--output", required=True, help="PNG to write (its folder must exist)")
    show.add_argument("--store", help="brick store whose placed box to draw")
    show.add_argument("--position", type=triple(float), help="X,Y,Z model centre, metres")
    show.add_argument("--rotation", type=triple(float), help="RX,RY,RZ model rotation, degrees")
    show.add_argument("--scale", type=float, help="model's longest edge, metres")
    show.add_argument("--eye", type=triple(float), action="append", default=[],
                      help="X,Y,Z eye position in metres; repeatable")
    show.add_argument("--frusta", type=int, default=4,
                      help="centres of projection whose frustum to draw (default 4)")
    show.add_argument("--size", type=size, default=(1600, 1000), help="WIDTHxHEIGHT pixels")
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
    if min(args.size) < 16:
        raise LfsimError(f"--size {args.size[0]}x{args.size[1]} must be at least 16x16 pixels")
    if args.scale is not None and not args.scale > 0:
        raise LfsimError(f"--scale {args.scale:g} must be > 0 m")
    if args.store is None and any(v is not None for v in (args.position, args.rotation,
                                                          args.scale)):
        raise LfsimError("--position/--rotation/--scale place a model: add --store STORE")
    from ..display_model import Display
    from ..display_model.rig import rig_picture

    display = Display.load(args.display)
    placement, shape, spacing = None, (1, 1, 1), (1.0, 1.0, 1.0)
    if args.store is not None:
        from ..store.reader import BrickStore
        from .lightfield import resolve_placement

        store = BrickStore(args.store)
        placement = resolve_placement(store, display, args.position, args.rotation, args.scale)
        shape = tuple(store.layout.shape)
        spacing = tuple(store.manifest["source"]["spacing_xyz"])
    rig_picture(display, out, placement=placement, model_shape=shape, model_spacing=spacing,
                eyes=args.eye, frusta=args.frusta, size=args.size)
    print(f"wrote {out}")
