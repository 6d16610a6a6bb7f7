"""The README's main job: preprocess the bundled real volume and show what the store holds.

Reads ``data/embryo/embryo.slc`` (VTK's 256³ embryo scan), builds the bricked multiresolution store
``demo_out/embryo.lfs`` and writes:

- ``demo_out/store_summary.txt`` / ``.json`` — levels, bricks, empty fraction, size, 8-bit error;
- ``demo_out/store_levels.png`` — the middle slice of every level, rebuilt from the stored 8-bit
  bricks, with the brick grid and empty bricks marked.

Later stages (renderer, light field, observer) extend this demo.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def plot_levels(store, path: Path) -> None:
    """Middle z-slice of each level from the decoded bricks; empty bricks shown hatched."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from lfsim.store.bricking import EMPTY

    levels = store.layout.levels
    fig, axes = plt.subplots(1, levels, figsize=(3.2 * levels, 3.6), squeeze=False)
    B = store.layout.brick
    for level, ax in enumerate(axes[0]):
        vol = store.assemble_level(level)
        z = vol.shape[0] // 2
        ax.imshow(np.nan_to_num(vol[z], nan=0.0), cmap="gray", vmin=store.value_range[0],
                  vmax=store.value_range[1], interpolation="nearest")
        flags = store.index[level].flags[z // B]
        for (by, bx), f in np.ndenumerate(flags):
            ax.add_patch(plt.Rectangle((bx * B - 0.5, by * B - 0.5), B, B, fill=False, lw=0.4,
                                       ec="tab:red" if f == EMPTY else "tab:cyan",
                                       hatch="///" if f == EMPTY else None, alpha=0.6))
        zs, ys, xs = store.layout.level_shape(level)
        ax.set_title(f"level {level}: {xs}x{ys}x{zs}", fontsize=9)
        ax.set_axis_off()
    fig.suptitle(f"{store.manifest['source']['name']}: bricks {B}³ (+{store.layout.apron} apron); "
                 "red hatched = empty, not stored", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    from lfsim.errors import LfsimError
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.store.info import format_summary, store_summary
    from lfsim.store.reader import BrickStore
    from lfsim.volume.open import open_volume

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default=str(REPO / "data" / "embryo" / "embryo.slc"))
    ap.add_argument("--out", default=str(REPO / "demo_out"))
    ap.add_argument("--empty-below", type=float, default=12.0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        src = open_volume(args.volume)
        store_path = out / (Path(args.volume).stem + ".lfs")
        print(f"preprocessing {src}")
        preprocess(src, store_path, BuildParams(empty_below=args.empty_below), force=True)
        summary = store_summary(store_path)
        text = format_summary(summary)
        print(text)
        (out / "store_summary.txt").write_text(text + "\n")
        (out / "store_summary.json").write_text(json.dumps(summary, indent=1))
        plot_levels(BrickStore(store_path), out / "store_levels.png")
    except LfsimError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    print(f"\nwrote {store_path}/, {out / 'store_summary.txt'}, {out / 'store_levels.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
