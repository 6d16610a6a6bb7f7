"""``lfsim sequence SEQ.toml -o DIR``: render keyframes or a tracker log frame by frame.

The sequence file (schema: :mod:`lfsim.sequence.spec`) is read and validated, and the output
paths checked, before anything is rendered: bad input is a one-line error, exit status 2, and
nothing is written. DIR then holds ``frames.jsonl`` (one line of stats per frame), ``stats.json``
(the summary) and with ``--frames`` the PNGs; ``--video OUT.mp4`` writes H.264 of the displayed
frames (desktop image, or the middle view of a light field).
"""

from __future__ import annotations

from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("sequence", help="render a keyframed or tracked sequence, with stats",
                       description="Render a sequence frame by frame (one working-set update per "
                       "frame, the loader asynchronous), optionally with quincunx reconstruction;"
                       " write per-frame stats, PNGs and a video.")
    p.add_argument("sequence", help="sequence TOML file (see lfsim.sequence.spec for the schema)")
    p.add_argument("-o", "--output", required=True,
                   help="folder to write (must not exist; its parent must)")
    p.add_argument("--store", default=None, help="brick store (overrides the file's store)")
    p.add_argument("--scene", default=None, metavar="SCENE.toml",
                   help="scene file (TF, renderer switches, enhancer chain; experiments/scenes/); "
                   "replaces the sequence file's scene key, its own tf, [render] and keyframe "
                   "tools still win")
    p.add_argument("--video", default=None, help="H.264 video of the frames (.mp4/.mkv/.mov)")
    p.add_argument("--frames", action="store_true", default=None,
                   help="also write DIR/frames/NNNNN.png (as save_frames = true)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true",
                   help="print the summary (DIR/stats.json, with the output paths) as JSON")
    p.set_defaults(run=run)


def run(args) -> int:
    from ..sequence.runner import run_sequence
    from ..sequence.spec import load_sequence
    from ._args import key_notices

    with key_notices(args):                     # an old key: one warning line after the run
        spec = load_sequence(args.sequence, store=args.store, scene=args.scene)
    summary = run_sequence(spec, Path(args.output), video=args.video, save_frames=args.frames,
                           progress=not args.no_progress)
    if args.json:
        import json

        print(json.dumps({"output": str(args.output), "video": args.video, **summary}, indent=1))
        return 0
    fps = summary["fps_frame_to_frame"]
    print(f"{args.output}: {summary['frames']} frames, {fps} fps frame to frame "
          f"(median {summary['median_frame_ms']} ms){', ' + args.video if args.video else ''}")
    return 0
