"""Runner edge cases: studies whose outputs do not span every dimension of the Dataset.

A per-configuration metric has no ``observer``/``eye`` dimensions, a per-observer one no
``eye``, and a study without swept axes has no configuration dimensions at all. The region
write, the done mask and resume must work for each (they once failed: ``all keys in region are
not in Dataset dimensions``, and ``read_done`` on a 0-d mask).

The plug-in metrics here are simple functions of the predicted views (their mean, per config /
observer), so each value is checked against the same mean computed from a per-eye output of
the same run.
"""

from __future__ import annotations

import os

import sys
import types

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.study import register_metric

pytestmark = pytest.mark.slow

PLUGIN = "lfsim_test_runner_edges_plugin"

STUDY = """
plugins = ["{plugin}"]
metrics = {metrics}
[volume]
store = "{store}"
[display]
preset = "small"
[display.set]
"projectors.resolution" = [16, 12]
{sweep}
[observers]
kind = "list"
positions = [[0.0, 0.1, 2.0], [0.1, 0.1, 2.2]]
resolution = [16, 10]
"""


def _mean_eye(ctx):
    return {"mean_eye": ctx.predicted.mean(axis=(2, 3, 4))}


def _mean_observer(ctx):
    return {"mean_observer": ctx.predicted.mean(axis=(1, 2, 3, 4))}


def _mean_config(ctx):
    return {"mean_config": float(ctx.predicted.mean())}


@pytest.fixture(scope="module", autouse=True)
def plugin():
    """A plug-in module (importable by name, as a study's ``plugins`` needs) with one metric
    per ``per``."""
    mod = types.ModuleType(PLUGIN)
    sys.modules[PLUGIN] = mod
    register_metric("mean_eye", _mean_eye, per="eye")
    register_metric("mean_observer", _mean_observer, per="observer")
    register_metric("mean_config", _mean_config, per="config")
    yield
    del sys.modules[PLUGIN]


def _run(tmp_path, store, metrics, sweep="", *extra):
    study = tmp_path / "study.toml"
    study.write_text(STUDY.format(plugin=PLUGIN, metrics=metrics, store=store, sweep=sweep))
    out = tmp_path / "out"
    rc = main(["study", str(study), "-o", str(out), "--workers", "0", "--no-progress",
               "--no-report", *extra])
    return rc, out


def _open(out):
    import xarray as xr

    with xr.open_zarr(out / "results.zarr") as ds:
        return ds.load()


@pytest.mark.parametrize("metrics", ['["mean_config"]', '["mean_observer"]',
                                     '["mean_config", "mean_observer"]'])
def test_no_sweep_without_per_eye_outputs(hydrogen_store, tmp_path, metrics):
    """No swept axes (a 0-d done mask) and no per-eye output: the run writes and resumes."""
    rc, out = _run(tmp_path, hydrogen_store, metrics)
    assert rc == 0
    ds = _open(out)
    assert ds.attrs["config_dims"] == [] and bool(ds["done"])
    for name in eval(metrics):
        assert np.isfinite(ds[name]).all()
    assert (out / "results.csv").is_file()
    # a resume of a finished run finds nothing to do and leaves the values as they were
    rc, _ = _run(tmp_path, hydrogen_store, metrics, "", "--resume")
    assert rc == 0
    for name in eval(metrics):
        np.testing.assert_array_equal(_open(out)[name].values, ds[name].values)


def test_sweep_with_per_config_and_per_observer_outputs_only(hydrogen_store, tmp_path):
    """A swept axis and no per-eye output: each configuration's values land at its index."""
    sweep = '[sweep]\n"observer.h" = [0.0, 1.0]\n'
    rc, out = _run(tmp_path, hydrogen_store, '["mean_config", "mean_observer"]', sweep)
    assert rc == 0
    ds = _open(out)
    assert ds["mean_config"].dims == ("observer_h",)
    assert ds["mean_observer"].dims == ("observer_h", "observer")
    assert bool(ds["done"].all()) and np.isfinite(ds["mean_observer"]).all()
    # the same study with the per-eye metric beside them: the means agree with it, per index
    rc, out2 = _run(tmp_path / "..", hydrogen_store,
                    '["mean_eye", "mean_config", "mean_observer"]', sweep)
    assert rc == 0
    ref = _open(out2)
    eye = ref["mean_eye"]          # one eye per observer here: the observer mean is the eye's
    np.testing.assert_allclose(ds["mean_observer"], eye.isel(eye=0), rtol=1e-6)
    np.testing.assert_allclose(ds["mean_config"], eye.mean(("observer", "eye")), rtol=1e-6)
    assert not np.allclose(ds["mean_config"].sel(observer_h=0.0),
                           ds["mean_config"].sel(observer_h=1.0))


def test_a_local_cluster_serves_this_machine_only(monkeypatch):
    """Servers bind to localhost by default: the scheduler, its worker and the dashboard."""
    from lfsim.study.runner import _client

    for name in ("LFSIM_BACKEND", "LFSIM_STUDY_THREADS"):     # _client sets them for its workers
        monkeypatch.setenv(name, "llvm" if name == "LFSIM_BACKEND" else "1")
    client, cluster = _client(None, 1, "llvm")
    try:
        assert client.scheduler.address.startswith("tcp://127.0.0.1:")
        assert all(w.startswith("tcp://127.0.0.1:") for w in client.scheduler_info()["workers"])
        assert "127.0.0.1" in (client.dashboard_link or "http://127.0.0.1")
        # the worker's BLAS gets its share of the cores (Dask's default pins it to 1), glibc
        # keeps its default trim threshold
        env = next(iter(client.run(lambda: {k: os.environ.get(k) for k in (
            "OPENBLAS_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")}).values()))
        assert env == {"OPENBLAS_NUM_THREADS": str(max(1, os.cpu_count() or 1)),
                       "MALLOC_TRIM_THRESHOLD_": None}
    finally:
        client.close()
        cluster.close()
