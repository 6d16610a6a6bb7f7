"""The load-balance Dataset and summary from per-frame records (no MPI)."""

from __future__ import annotations

import pytest

from lfsim.cluster import balance


def _node(rank, bricks, busy, cpu=1.0):
    return {"rank": rank, "views": [rank], "bricks": bricks, "loaded": 0, "samples": 1,
            "leaves": 1, "work": 2, "render_ms": busy, "busy_ms": busy, "cpu_ms": cpu,
            "idle_ms": 0.0, "renderer_frames": 1}


def test_dataset_dims_and_max_over_avg():
    runs = {"block": [{"wall_ms": 10, "nodes": [_node(1, 30, 4.0, 3.0), _node(2, 10, 12.0)]},
                      {"wall_ms": 12, "nodes": [_node(1, 20, 6.0), _node(2, 20, 6.0)]}],
            "dynamic": [{"wall_ms": 9, "nodes": [_node(1, 25, 8.0), _node(2, 15, 8.0)]},
                        {"wall_ms": 9, "nodes": [_node(1, 25, 8.0), _node(2, 15, 8.0)]}]}
    ds = balance.dataset(runs)
    assert dict(ds.sizes) == {"strategy": 2, "frame": 2, "rank": 2}
    s = balance.summary(ds)["strategies"]
    assert s["block"]["bricks_max_over_avg"] == {"mean": pytest.approx((1.5 + 1.0) / 2),
                                                 "worst": 1.5, "settled": 1.0}   # frame 1
    assert s["block"]["time_max_over_avg"]["worst"] == 1.5            # 12 / mean(4, 12)
    assert s["dynamic"]["time_max_over_avg"]["mean"] == 1.0
    assert s["block"]["cpu_time_max_over_avg"] == {"mean": pytest.approx((1.5 + 1.0) / 2),
                                                   "worst": 1.5, "settled": 1.0}  # 3/mean(3, 1)
    assert s["dynamic"]["bricks_max_over_avg"]["mean"] == pytest.approx(25 / 20)
    assert balance.summary(ds)["seed_bricks_max_over_avg"] == round(2087 / 1549, 3)
