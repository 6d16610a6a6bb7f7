"""``lfsim preprocess SOURCE -o STORE``: stream a volume into a bricked multiresolution store."""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import LfsimError
from ._args import triple


def add_parser(sub) -> None:
    p = sub.add_parser("preprocess", help="build a bricked multiresolution store from a volume",
                       description="Stream a volume (raw, .npy, NRRD, NIfTI, TIFF, VTK, SLC, Zarr) "
                       "into an octree of bricks in a Zarr v3 / OME-Zarr store.")
    p.add_argument("source", help="volume file or Zarr array/group")
    p.add_argument("-o", "--output", required=True, help="store directory to create")
    g = p.add_argument_group("raw input")
    g.add_argument("--shape", type=triple(int), help="Z,Y,X voxels of a raw file")
    g.add_argument("--dtype", help="voxel type of a raw file (uint8, int16, uint16, float32, ...)")
    g.add_argument("--byte-order", choices=("little", "big"), help="byte order of multi-byte raw data")
    g.add_argument("--spacing", type=triple(float), help="X,Y,Z voxel spacing (overrides the header)")
    g.add_argument("--unit", help="length unit of the spacing, e.g. mm or micrometer (overrides "
                   "the header's; recorded in the store)")
    g.add_argument("--nonfinite", choices=("reject", "zero", "clamp"), default="reject",
                   help="what to do with NaN/Inf voxels (default: reject)")
    g = p.add_argument_group("procedural zoom")
    g.add_argument("--zoom", type=int, default=1, help="upsample k times (tricubic + detail)")
    g.add_argument("--detail", type=float, default=None, help="amplitude of the procedural detail")
    g.add_argument("--seed", type=int, default=0, help="seed of the procedural detail")
    g = p.add_argument_group("bricks")
    g.add_argument("--brick", type=int, default=32, help="brick edge in voxels (power of two)")
    g.add_argument("--apron", type=int, default=2, help="overlap voxels on each side")
    g.add_argument("--empty-below", type=float, default=None,
                   help="bricks entirely below this value are empty and not stored")
    g.add_argument("--no-level0", action="store_true",
                   help="don't keep the full-resolution lossless level (huge procedural sources)")
    g.add_argument("--workers", type=int, default=0,
                   help="parallel workers (default: one per core; processes beyond 2)")
    g = p.add_argument_group("output")
    g.add_argument("--resume", action="store_true",
                   help="finish an interrupted build (refused if the source's data changed)")
    g.add_argument("--force", action="store_true",
                   help="replace an existing store (the old one stays until the new is complete)")
    g.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(run=run)


def open_source(args):
    """The volume source described by the command line (shared with the demo and benchmarks)."""
    from ..volume.open import open_volume

    src = open_volume(args.source, shape=args.shape, dtype=args.dtype, byte_order=args.byte_order,
                      spacing=args.spacing, nonfinite=args.nonfinite,
                      unit=getattr(args, "unit", None))
    if args.zoom != 1:
        from ..volume.zoom import ZoomedSource

        if args.zoom < 1:
            raise LfsimError(f"--zoom {args.zoom} must be a positive integer")
        kw = {} if args.detail is None else {"detail": args.detail}
        src = ZoomedSource(src, args.zoom, seed=args.seed, **kw)
    return src


def run(args) -> None:
    from ..store.build import BuildParams, preprocess
    from ..store.info import format_summary, store_summary

    params = BuildParams(brick=args.brick, apron=args.apron, empty_below=args.empty_below,
                         keep_level0=not args.no_level0, workers=args.workers)
    out = Path(args.output)
    if not out.resolve().parent.is_dir():                  # before reading the source
        raise LfsimError(f"-o {out}: folder {out.parent} does not exist; create it first")
    src = open_source(args)
    preprocess(src, args.output, params, resume=args.resume, force=args.force)
    summary = store_summary(args.output)
    print(json.dumps(summary, indent=1) if args.json else format_summary(summary))
