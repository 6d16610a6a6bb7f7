"""Run a study on Dask distributed and gather its results into an xarray Dataset on Zarr.

The run, as a list of stages::

    DIR/volume.zarr: built from the study's source volume first (a store study skips this)
    a Dask client: a LocalCluster of processes (one thread each) or --scheduler ADDRESS,
        started in a thread while the parent writes the template
    DIR/results.zarr: the whole Dataset written once as a template (NaN, done = False), or,
        with resume, opened and checked (same study digest) and its done mask read
    one task per unfinished configuration (tasks.run_task) ──► as tasks finish, in the parent:
        their values written into their chunks (zarr, no xarray round trip), then their done
        flags (the tasks that finished together in one write)
    the final Dataset ──► DIR/results.csv, and the report (if lfsim.study.report imports)

Resume: only the parent writes, one task's region at a time, and a task's ``done`` flag is
written after its values, so a run killed at any moment leaves every configuration either done
(values complete) or not done (redone by ``--resume``). A task's results depend only on its
configuration (a re-targeted renderer converges to the same images as a fresh one: checked by
``tests/study/test_tasks.py``), so a resumed run ends with the dataset an uninterrupted run
writes, the timing variables (``TIMINGS``) aside.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..errors import LfsimError
from . import axes as ax

RESULTS = "results.zarr"
#: Zarr v2: its string and consolidated-metadata encodings are settled (v3's are not yet)
ZARR_FORMAT = 2
CSV = "results.csv"
#: per-configuration variables that measure the run, not the display (differ between runs:
#: ``frames`` is fewer when the worker's renderer was already converged for a similar display)
TIMINGS = ("frames", "render_seconds", "task_seconds")


# -- the template ------------------------------------------------------------------------------
def config_dims(spec) -> tuple[str, ...]:
    return tuple(d.name for d in spec.dims)


def template(spec, backend_name: str, store_digest: str):
    """The study's Dataset before any task: coordinates, NaN values, ``done`` False."""
    import xarray as xr

    from .. import __version__
    from .tasks import empty_values

    cdims, shape = config_dims(spec), spec.shape
    obs = spec.observers
    n_obs, labels = len(obs), obs.eye_labels
    coords = {}
    for d in spec.dims:
        if len(d.axes) == 1:
            coords[d.name] = (d.name, ax.coordinate(d.axes[0].values))
        else:
            coords[d.name] = (d.name, np.arange(len(d)))
            coords.update({a.name: (d.name, ax.coordinate(a.values)) for a in d.axes})
    eye_pos = obs.eye_positions()
    coords.update(observer=("observer", np.arange(n_obs)), eye=("eye", np.array(labels)),
                  position_x=("observer", obs.positions[:, 0]),
                  position_y=("observer", obs.positions[:, 1]),
                  position_z=("observer", obs.positions[:, 2]),
                  ipd=("observer", obs.ipd), pupil=("observer", obs.pupil),
                  eye_x=(("observer", "eye"), eye_pos[..., 0]),
                  eye_y=(("observer", "eye"), eye_pos[..., 1]),
                  eye_z=(("observer", "eye"), eye_pos[..., 2]))
    per_dims = {"eye": cdims + ("observer", "eye"), "observer": cdims + ("observer",),
                "config": cdims}
    data = {}
    for name, v in empty_values(spec).items():
        per = spec.outputs()[name]
        data[name] = (per_dims[per], np.broadcast_to(v, shape + v.shape).copy())
    data["done"] = (cdims, np.zeros(shape, bool))
    data["frames"] = (cdims, np.zeros(shape, np.int64))
    for t in TIMINGS[1:]:
        data[t] = (cdims, np.full(shape, np.nan))
    attrs = {"study": json.dumps(spec.document, sort_keys=True), "study_digest": spec.digest,
             "name": spec.name, "config_dims": list(cdims),
             "metrics": list(spec.metrics), "store_digest": store_digest,
             "lfsim_version": __version__, "backend": backend_name}
    return xr.Dataset(data, coords=coords, attrs=attrs)


def _encoding(ds, cdims) -> dict:
    """One chunk per configuration along the configuration dimensions: a task's region write
    touches only its own chunks."""
    out = {}
    for name, v in ds.data_vars.items():
        out[name] = {"chunks": tuple(1 if d in cdims else ds.sizes[d] for d in v.dims)}
    return out


# -- the region write --------------------------------------------------------------------------
def result_arrays(path: Path, spec) -> dict:
    """The store's arrays a task writes, by name, opened for writing (once per run: each open
    reads the array's metadata, which never changes after the template)."""
    import zarr

    group = zarr.open_group(str(path), mode="r+", zarr_format=ZARR_FORMAT)
    return {n: group[n] for n in (*spec.outputs(), *TIMINGS, "done")}


def write_results(path: Path, spec, results, arrays: dict | None = None) -> None:
    """Write finished tasks' values into their regions of the store, then their done flags.

    Written straight into the Zarr arrays the template laid out (one chunk per configuration,
    :func:`_encoding`), so a task's write touches only its own chunks and needs no xarray
    round trip; every array keeps its shape, so the consolidated metadata stays right. An
    output's array spans ``(*config, observer, eye)``, ``(*config, observer)`` or ``config``
    alone (its ``per``): the task's value fills everything after the configuration index, which
    is ``()`` in a study without a sweep. Several results are written in one call (what
    finished together): all values first, then all done flags, so a kill in between leaves
    those configurations not done. ``arrays``: :func:`result_arrays` of ``path``, when open.
    """
    group = result_arrays(path, spec) if arrays is None else arrays
    shape = spec.shape
    index = {r.index: (np.unravel_index(r.index, shape) if shape else ()) for r in results}
    for r in results:
        idx = tuple(int(i) for i in index[r.index])
        for name in spec.outputs():
            group[name][idx] = np.asarray(r.values[name], np.float64)
        group["frames"][idx] = r.frames
        group["render_seconds"][idx] = r.render_seconds
        group["task_seconds"][idx] = r.task_seconds
    done = group["done"]
    for r in results:
        done[tuple(int(i) for i in index[r.index])] = True


def write_result(path: Path, spec, result) -> None:
    """One task's values, then its done flag (:func:`write_results` of one result)."""
    write_results(path, spec, [result])


def read_done(path: Path) -> np.ndarray:
    """The done mask, flat (C order). A chunk that cannot be read (a kill during its write
    tore it) counts as not done: that configuration runs again and rewrites it."""
    import zarr

    arr = zarr.open_array(str(path / "done"), mode="r")
    flat = np.zeros(int(np.prod(arr.shape, dtype=np.int64)), bool)
    for k, idx in enumerate(np.ndindex(*arr.shape)):
        try:
            flat[k] = bool(arr[idx])
        except Exception:                       # torn chunk: redo (its values are rewritten)
            flat[k] = False
    return flat


# -- the run -----------------------------------------------------------------------------------
def run_study(spec, out_dir, *, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, max_tasks: int | None = None, progress: bool = True,
              report: bool = True):
    """Run ``spec`` into ``out_dir`` (module docstring) and return the final Dataset (loaded).

    ``scheduler``: a Dask scheduler address (default: a LocalCluster of ``workers`` processes,
    default the CPU count on LLVM, 1 on CUDA). ``resume``: continue the run in ``out_dir``.
    ``max_tasks``: stop after this many tasks of this run (the rest stay not done, as after a
    kill). ``progress``: a tqdm bar and the dashboard address on stderr. ``report``: call the
    report hook at the end.
    """
    import xarray as xr

    from .. import backend

    out = Path(out_dir)
    path = out / RESULTS
    backend_name = backend.current()
    _check_client_args(scheduler, workers)
    _check_output(out, path, spec, resume)
    out.mkdir(exist_ok=True)
    _copy_study(spec, out)
    spec = _ensure_store(spec, out)
    starting = None                 # the Dask client, started in a thread (_start_client)
    try:
        if not path.exists():
            if max_tasks is None or max_tasks > 0:
                starting = _start_client(scheduler, workers, backend_name)
            _write_template(path, spec, backend_name)
        done = read_done(path)
        pending = [int(k) for k in np.flatnonzero(~done)]
        if max_tasks is not None:
            pending = pending[:max(0, int(max_tasks))]
        if pending:
            if starting is None:
                starting = _start_client(scheduler, workers, backend_name)
            client, _ = starting.result()
            _schedule(spec, path, pending, int(done.sum()), done.size, backend_name, client,
                      progress)
    finally:
        if starting is not None and starting.exception() is None:
            client, cluster = starting.result()
            client.close()
            if cluster is not None:
                cluster.close()
    with xr.open_zarr(path) as stored:
        ds = stored.load()
    if bool(ds["done"].all()):
        _write_csv(ds, out / CSV)
        if report:
            _report(ds, spec, out)
    return ds


def _check_output(out: Path, path: Path, spec, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise LfsimError(f"-o {out} is a file; give a folder")
    if not out.resolve().parent.is_dir():
        raise LfsimError(f"-o {out}: folder {out.parent} does not exist; create it first")
    if resume:
        if not path.exists():
            raise LfsimError(f"--resume: {path} does not exist; run without --resume first")
        import xarray as xr

        with xr.open_zarr(path) as ds:
            if ds.attrs.get("study_digest") != spec.digest:
                raise LfsimError(f"--resume: {path} holds another study (digest "
                                 f"{str(ds.attrs.get('study_digest'))[:12]}..., this one "
                                 f"{spec.digest[:12]}...); use a new -o folder")
    elif path.exists():
        raise LfsimError(f"{path} exists; pass --resume to continue that run, or give a new -o")


def _copy_study(spec, out: Path) -> None:
    from .._atomic import atomic_write

    if spec.path is not None and not (out / "study.toml").exists():
        text = spec.path.read_bytes()
        atomic_write(out / "study.toml", lambda tmp: tmp.write_bytes(text))


def _ensure_store(spec, out: Path):
    """The study with a built store: a source volume is preprocessed into DIR/volume.zarr once
    (an interrupted build resumes)."""
    if spec.store is not None:
        return spec
    from ..store.build import BuildParams, preprocess
    from ..volume.open import open_volume

    target = out / "volume.zarr"
    if not _complete_store(target):
        preprocess(open_volume(str(spec.source)), target, BuildParams(brick=spec.brick),
                   resume=target.exists(), progress=False)
    return replace(spec, store=target)


def _complete_store(path: Path) -> bool:
    """Whether ``path`` is a whole store (it opens and verifies its sealed manifest)."""
    from ..store.reader import BrickStore

    if not path.exists():
        return False
    try:
        BrickStore(path)
    except LfsimError:
        return False
    return True


def _write_template(path: Path, spec, backend_name: str) -> None:
    """The empty store (:func:`template`), whole or absent: a kill here leaves no store."""
    from .._atomic import temp_sibling
    from ..store.reader import BrickStore

    digest = BrickStore(spec.store).manifest["content_digest"]
    ds = template(spec, backend_name, digest)
    tmp = temp_sibling(path)
    try:
        ds.to_zarr(tmp, mode="w", encoding=_encoding(ds, config_dims(spec)),
                   zarr_format=ZARR_FORMAT)
        os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _schedule(spec, path, pending, n_done, n_total, backend_name, client, progress) -> None:
    """Submit ``pending`` (flat configuration indices) to ``client``; write results as they
    come, those that finished together in one write."""
    from distributed import as_completed
    from tqdm import tqdm

    from .tasks import close_renderers, run_task

    if progress:
        _print_dashboard(client)
    spec_f = client.scatter(spec, broadcast=True)
    tag = spec.digest[:10]
    futures = [client.submit(run_task, spec_f, k, backend_name, key=f"lfsim-study-{tag}-{k}",
                             pure=False) for k in pending]
    bar = tqdm(total=n_total, initial=n_done, unit="config", file=sys.stderr,
               disable=not progress, desc=spec.name)
    arrays = result_arrays(path, spec)
    try:
        for batch in as_completed(futures).batches():   # what finished together
            results = [f.result() for f in batch]   # a task's error stops the run (done stays)
            write_results(path, spec, results, arrays)
            bar.update(len(results))
    finally:
        bar.close()
        for f in futures:
            f.cancel()
    client.run(close_renderers)                     # end the workers' loader threads


def _start_client(scheduler, workers, backend_name):
    """:func:`_client` started in a thread: a LocalCluster takes a second or more to spawn and
    import its workers, time the parent spends writing the empty store. Returns a
    ``concurrent.futures.Future`` of ``(client, cluster)``."""
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(1, thread_name_prefix="lfsim-study-client")
    try:
        return pool.submit(_client, scheduler, workers, backend_name)
    finally:
        pool.shutdown(wait=False)


def _print_dashboard(client) -> None:
    """The Dask dashboard's address on stderr (its pages need bokeh where the scheduler runs)."""
    import importlib.util

    link = client.dashboard_link
    local_bokeh = importlib.util.find_spec("bokeh") is not None
    note = "" if local_bokeh else " (its pages need bokeh: pip install bokeh)"
    print(f"lfsim: Dask dashboard at {link}{note}" if link else "lfsim: no Dask dashboard",
          file=sys.stderr)


def _check_client_args(scheduler, workers) -> None:
    """The cluster options, checked before DIR is touched."""
    if scheduler is not None and workers is not None:
        raise LfsimError("--workers sizes a local cluster; with --scheduler the cluster "
                         "has its own workers (drop --workers)")
    if workers is not None and workers < 0:
        raise LfsimError(f"--workers {workers} must be >= 0 (0: one worker thread in this "
                         "process)")


_LOCALHOST = "127.0.0.1"    # the local scheduler, its workers and its dashboard serve this machine only


def _client(scheduler, workers, backend_name):
    """A Dask client: to ``scheduler``, or to a new LocalCluster of ``workers`` processes."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError) as e:
            raise LfsimError(f"--scheduler {scheduler}: cannot connect ({e})") from None
    n = workers if workers is not None else (1 if backend_name == "cuda" else os.cpu_count() or 1)
    if n == 0:              # in-process: tests and debugging (kernels compiled once, here)
        cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                               dashboard_address=f"{_LOCALHOST}:0", silence_logs=logging.CRITICAL)
        return Client(cluster), cluster
    # the workers are fresh processes: same backend as here, the cores shared between them
    import dask

    threads = max(1, (os.cpu_count() or 1) // n)
    os.environ["LFSIM_BACKEND"] = backend_name
    os.environ["LFSIM_STUDY_THREADS"] = str(threads)
    # Dask starts workers with BLAS pinned to one thread and glibc told to return freed memory
    # at once (MALLOC_TRIM_THRESHOLD_); the observer's NumPy work then ran 35 % and 10 % slower
    # per task (1 worker, 2 cores). Give BLAS the worker's share of the cores, malloc its default.
    spawn_env = {name: threads for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS",
                                             "OPENBLAS_NUM_THREADS")}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": spawn_env}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               host=_LOCALHOST, dashboard_address=f"{_LOCALHOST}:0",
                               silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


def _write_csv(ds, path: Path) -> None:
    """One row per (configuration, observer, eye): every coordinate and variable."""
    from .._atomic import atomic_write

    frame = ds.to_dataframe().reset_index()
    atomic_write(path, lambda tmp: frame.to_csv(tmp, index=False))


def _report(ds, spec, out: Path) -> None:
    """The report engineer's hook: ``lfsim.study.report.write_report`` if it imports."""
    try:
        from .report import write_report
    except ImportError:
        return
    write_report(ds, spec, out)
