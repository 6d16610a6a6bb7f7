"""What the demo's eye thresholds (tests/test_demo.py) catch: the five demo eyes at ``--quick``
sizes against light fields rendered wrongly (h = 0, the model shifted 2 cm or 5 cm) while the
ideal views keep the nominal display and placement. Prints one JSON line per variant.

Needs a demo store first: ``.venv/bin/python -m experiments.demo --quick --out demo_out``, then
``.venv/bin/python -m experiments.demo_broken --store demo_out/embryo.lfs``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

from experiments.demo import SIZES, cameras, common_fov, eye_row, zone_grid


def main(argv=None) -> None:
    from lfsim.cli import load_tf
    from lfsim.display_model import Display, LightFieldRenderer
    from lfsim.observer import eye_metrics, ideal_views, perceived_views
    from lfsim.store import BrickStore

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--store", required=True)
    ap.add_argument("--display", default="holovizio72")
    args = ap.parse_args(argv)
    store, d, tf = BrickStore(args.store), Display.preset(args.display), load_tf("moderately_opaque")
    proj, eye_res, grid = SIZES["quick"]
    row = eye_row(d)
    xs, zs = zone_grid(d, row, grid)                     # the demo's common field of view
    cams = cameras(row, eye_res, common_fov(d, [(x, d.observer_height, z) for x in xs
                                                 for z in zs], eye_res))
    with LightFieldRenderer(store, d, tf, resolution=proj) as good:
        ideal = ideal_views(good.renderer, cams, d.screen_size)
        p0 = good.placement
    shifted = lambda dx: dataclasses.replace(p0, position=(dx, 0.0, 0.0))   # noqa: E731
    variants = {"nominal": (d, p0), "h=0": (dataclasses.replace(d, h=0.0), p0),
                "shift 2 cm": (d, shifted(0.02)), "shift 5 cm": (d, shifted(0.05))}
    for name, (display, placement) in variants.items():
        with LightFieldRenderer(store, display, tf, placement=placement, resolution=proj) as r:
            images = r.converge().images
        ms = [eye_metrics(s, i, c, d.screen_size)
              for s, i, c in zip(perceived_views(d, images, cams), ideal, cams)]
        print(json.dumps({"variant": name, **{k: [round(m[k], 4) for m in ms]
                                              for k in ("psnr", "ssim", "flip")}}), flush=True)


if __name__ == "__main__":
    main()
