"""Per-node load balance of a cluster run as an xarray Dataset (dims ``strategy, frame, rank``)
and its max/avg summary, beside the seed's bricks per node: max 2,087 over average 1,549 ≈ 1.35.

Per frame, ``max/avg`` over the render ranks of a quantity (1 is a perfect balance; the frame
waits for the slowest node, so time max/avg is the frame's slowdown over a perfect split).
The summary gives its mean and worst over the frames, for working-set bricks, work (samples +
leaf visits over all renderer frames of the frame), busy (wall) time and CPU time. Busy time is
what the frame waits for; where the ranks oversubscribe the cores (4 render ranks and a front
end on 2 cores) it is mostly the scheduler's doing, and a rank's CPU time (``time.process_time``,
all its threads) is the scheduler-independent measure of its load: both are reported, labelled.
"""

from __future__ import annotations

import numpy as np

SEED_BRICKS_MAX_OVER_AVG = 2087 / 1549          # SPEC §6 / the seed's per-node report
QUANTITIES = ("bricks", "loaded", "samples", "leaves", "work", "render_ms", "busy_ms", "cpu_ms",
              "idle_ms", "renderer_frames")


def dataset(runs: dict):
    """``runs``: strategy -> the records of :func:`lfsim.cluster.run.sequence`. Returns an
    ``xarray.Dataset`` with one variable per :data:`QUANTITIES` entry, dims
    ``(strategy, frame, rank)``, plus ``views`` (views per rank), ``wall_ms`` and ``moved`` (views
    that changed node, dynamic) of dims ``(strategy, frame)``."""
    import xarray as xr

    strategies = list(runs)
    n_frames = min(len(r) for r in runs.values())
    ranks = [s["rank"] for s in runs[strategies[0]][0]["nodes"]]
    data = {q: np.zeros((len(strategies), n_frames, len(ranks))) for q in (*QUANTITIES, "views")}
    wall, moved = np.zeros((len(strategies), n_frames)), np.zeros((len(strategies), n_frames))
    for i, name in enumerate(strategies):
        for f, rec in enumerate(runs[name][:n_frames]):
            wall[i, f], moved[i, f] = rec["wall_ms"], rec.get("moved", 0)
            for j, node in enumerate(rec["nodes"]):
                for q in QUANTITIES:
                    data[q][i, f, j] = node[q]
                data["views"][i, f, j] = len(node["views"])
    dims = ("strategy", "frame", "rank")
    return xr.Dataset({**{q: (dims, v) for q, v in data.items()},
                       "wall_ms": (("strategy", "frame"), wall),
                       "moved": (("strategy", "frame"), moved)},
                      coords={"strategy": strategies, "frame": np.arange(n_frames), "rank": ranks},
                      attrs={"seed_bricks_max_over_avg": SEED_BRICKS_MAX_OVER_AVG})


def max_over_avg(da):
    """Per-frame ``max / mean`` over ranks (``rank`` reduced)."""
    return da.max("rank") / da.mean("rank")


def _stat(ratio) -> dict:
    """Mean and worst over the frames, and the mean over the second half (``settled``: after
    the dynamic strategy has learnt the nodes' speeds and paid for its first moves)."""
    late = ratio.isel(frame=slice(ratio.sizes["frame"] // 2, None))
    return {"mean": round(float(ratio.mean()), 3), "worst": round(float(ratio.max()), 3),
            "settled": round(float(late.mean()), 3)}


def summary(ds) -> dict:
    """Per strategy: mean, worst and settled (:func:`_stat`) per-frame max/avg of bricks, work
    (samples + leaf visits, all renderer frames), busy (wall) time and CPU time; mean frame and
    idle time, views moved per frame."""
    out = {}
    for name in ds.strategy.values.tolist():
        d = ds.sel(strategy=name)
        out[name] = {"bricks_max_over_avg": _stat(max_over_avg(d.bricks)),
                     "work_max_over_avg": _stat(max_over_avg(d.work)),
                     "time_max_over_avg": _stat(max_over_avg(d.busy_ms)),
                     "cpu_time_max_over_avg": _stat(max_over_avg(d.cpu_ms)),
                     "frame_ms_mean": round(float(d.wall_ms.mean()), 2),
                     "idle_ms_mean": round(float(d.idle_ms.mean()), 2),
                     "bricks_per_rank_mean": round(float(d.bricks.mean()), 1),
                     "views_moved_per_frame": round(float(d.moved.mean()), 2)}
    return {"seed_bricks_max_over_avg": round(SEED_BRICKS_MAX_OVER_AVG, 3), "strategies": out}


def plot(ds, path) -> None:
    """Per-frame max/avg of bricks and busy time per strategy (PNG), the seed's 1.35 marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 3.5), sharex=True)
    for ax, q, title in ((axes[0], "bricks", "working-set bricks"),
                         (axes[1], "busy_ms", "busy (wall) time"), (axes[2], "cpu_ms", "CPU time")):
        for name in ds.strategy.values.tolist():
            ax.plot(ds.frame, max_over_avg(ds[q].sel(strategy=name)), label=name)
        ax.axhline(SEED_BRICKS_MAX_OVER_AVG, color="k", ls=":", label="seed (bricks) 1.35")
        ax.set(title=f"{title}: max/avg over ranks", xlabel="frame", ylabel="max / avg")
    for ax in axes[1:]:
        ax.axhline(1.10, color="r", ls="--", lw=0.8, label="target 1.10")
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
