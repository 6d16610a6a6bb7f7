"""Per-node load balance of a cluster run as an xarray Dataset (dims ``strategy, frame, rank``)
and its max/avg summary, beside the seed's bricks per node: max 2,087 over average 1,549 ≈ 1.35.

Per frame, ``max/avg`` over the render ranks of a quantity (1 is a perfect balance; the frame
waits for the slowest node, so time max/avg is the frame's slowdown over a perfect split).
The summary gives its mean and worst over the frames, for working-set bricks and busy time.
"""

from __future__ import annotations

import numpy as np

SEED_BRICKS_MAX_OVER_AVG = 2087 / 1549          # SPEC §6 / the seed's per-node report
QUANTITIES = ("bricks", "loaded", "samples", "leaves", "render_ms", "busy_ms", "idle_ms")


def dataset(runs: dict):
    """``runs``: strategy -> the records of :func:`lfsim.cluster.run.sequence`. Returns an
    ``xarray.Dataset`` with one variable per :data:`QUANTITIES` entry, dims
    ``(strategy, frame, rank)``, plus ``views`` (views per rank) and ``wall_ms`` (strategy, frame)."""
    import xarray as xr

    strategies = list(runs)
    n_frames = min(len(r) for r in runs.values())
    ranks = [s["rank"] for s in runs[strategies[0]][0]["nodes"]]
    data = {q: np.zeros((len(strategies), n_frames, len(ranks))) for q in (*QUANTITIES, "views")}
    wall = np.zeros((len(strategies), n_frames))
    for i, name in enumerate(strategies):
        for f, rec in enumerate(runs[name][:n_frames]):
            wall[i, f] = rec["wall_ms"]
            for j, node in enumerate(rec["nodes"]):
                for q in QUANTITIES:
                    data[q][i, f, j] = node[q]
                data["views"][i, f, j] = len(node["views"])
    dims = ("strategy", "frame", "rank")
    return xr.Dataset({**{q: (dims, v) for q, v in data.items()},
                       "wall_ms": (("strategy", "frame"), wall)},
                      coords={"strategy": strategies, "frame": np.arange(n_frames), "rank": ranks},
                      attrs={"seed_bricks_max_over_avg": SEED_BRICKS_MAX_OVER_AVG})


def max_over_avg(da):
    """Per-frame ``max / mean`` over ranks (``rank`` reduced)."""
    return da.max("rank") / da.mean("rank")


def summary(ds) -> dict:
    """Per strategy: mean and worst per-frame max/avg of bricks, work (samples + leaf visits)
    and busy time; mean frame and idle time."""
    out = {}
    for name in ds.strategy.values.tolist():
        d = ds.sel(strategy=name)
        b, t = max_over_avg(d.bricks), max_over_avg(d.busy_ms)
        w = max_over_avg(d.samples + d.leaves)
        out[name] = {"bricks_max_over_avg": {"mean": round(float(b.mean()), 3),
                                             "worst": round(float(b.max()), 3)},
                     "work_max_over_avg": {"mean": round(float(w.mean()), 3),
                                           "worst": round(float(w.max()), 3)},
                     "time_max_over_avg": {"mean": round(float(t.mean()), 3),
                                           "worst": round(float(t.max()), 3)},
                     "frame_ms_mean": round(float(d.wall_ms.mean()), 2),
                     "idle_ms_mean": round(float(d.idle_ms.mean()), 2),
                     "bricks_per_rank_mean": round(float(d.bricks.mean()), 1)}
    return {"seed_bricks_max_over_avg": round(SEED_BRICKS_MAX_OVER_AVG, 3), "strategies": out}


def plot(ds, path) -> None:
    """Per-frame max/avg of bricks and busy time per strategy (PNG), the seed's 1.35 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharex=True)
    for ax, q, title in ((axes[0], "bricks", "working-set bricks"), (axes[1], "busy_ms", "time")):
        for name in ds.strategy.values.tolist():
            ax.plot(ds.frame, max_over_avg(ds[q].sel(strategy=name)), label=name)
        ax.axhline(SEED_BRICKS_MAX_OVER_AVG, color="k", ls=":", label="seed (bricks) 1.35")
        ax.set(title=f"{title}: max/avg over ranks", xlabel="frame", ylabel="max / avg")
    axes[1].axhline(1.10, color="r", ls="--", lw=0.8, label="target 1.10")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
