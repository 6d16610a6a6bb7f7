"""The preprocessor: stream a volume source into a bricked multiresolution store (SPEC §5).

Levels are built finest first. Each level is cut into work units (``unit``³ bricks, one shard of the
brick arrays); a unit reads its voxels plus apron (from the source for level 0, from the lossless
pyramid for coarser levels), encodes its bricks, writes its shard, down-samples its interior into
the next level of the pyramid and records its per-brick summary in a small progress file. Units run
on a thread pool (NumPy and TensorStore release the GIL), so memory is bounded by the number of
workers times one unit (about 80 MB each for 32³ bricks of uint8), whatever the size of the volume.

Crash safety: the completion manifest (an attribute of the ``lfsim`` group) is written last; ``resume=True`` skips the units whose progress
file exists and redoes the rest (a unit's writes are idempotent).

Write safety (:mod:`lfsim._atomic`):

* one writer per output: an exclusive lock on ``.NAME.lock`` beside it, held for the whole build;
* the output may not be, contain or lie inside an input (symlinks resolved);
* a new store's metadata is written in a temporary sibling that is renamed into place, so a store
  that exists can always be resumed, whenever the writer was killed;
* ``force`` builds the new store in a temporary sibling and swaps it in at the end
  (``renameat2(RENAME_EXCHANGE)``): the old store stays readable until the new one is complete;
* the build record (``attributes.lfsim.build`` of the ``lfsim`` group) holds the source's identity (:meth:`VolumeSource.identity`: a digest of the
  voxels, all of them for small volumes, and the files' sizes and mtimes); a resume against other
  data is refused, and a build whose source files change under it is not completed;
* worker processes die with their parent; a full disk is one error naming the space needed.
"""

from __future__ import annotations

import ctypes
import glob
import hashlib
import io
import os
import shutil
import signal
import threading
import time
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from itertools import product
from pathlib import Path

import numpy as np
import tensorstore as ts

from .._atomic import OutputLock, check_apart, disk_full_error, exchange, is_space_error, \
    temp_sibling
from ..errors import LfsimError
from ..volume.source import VolumeSource, file_stats, same_identity
from . import format as fmt, integrity
from .bricking import CONSTANT, EMPTY, STORED, children_summary, encode_unit, downsample2, \
    read_padded
from .layout import OctreeLayout


@dataclass(frozen=True)
class BuildParams:
    """Preprocessing parameters.

    brick : interior brick size (power of two). apron : overlap voxels per side.
    empty_below : bricks whose every voxel (apron included) is below this value are empty and not
        stored; ``None`` keeps every brick.
    keep_level0 : store the full-resolution level of the lossless pyramid (coarser levels are always
        stored: they are the input of the next level). Off for very large procedural sources.
    zstd_level : compression level of every chunk. workers : parallel workers (0: one per core).
    parallel : ``'threads'``, ``'processes'`` or ``'auto'`` (processes beyond 2 workers: the
        per-brick Python work holds the GIL, which caps threads at a few cores).
    """

    brick: int = 32
    apron: int = 2
    empty_below: float | None = None
    keep_level0: bool = True
    zstd_level: int = 1
    workers: int = 0
    parallel: str = "auto"

    def __post_init__(self):
        if self.empty_below is not None and not np.isfinite(self.empty_below):
            raise LfsimError(f"empty_below must be a finite value, got {self.empty_below}")
        if not 1 <= self.zstd_level <= 22:
            raise LfsimError(f"zstd level {self.zstd_level} must be in 1..22")
        if self.workers < 0:
            raise LfsimError(f"workers {self.workers} must be >= 0 (0: one per core)")
        if self.parallel not in ("auto", "threads", "processes"):
            raise LfsimError(f"parallel {self.parallel!r} must be 'auto', 'threads' or 'processes'")

    def content(self) -> dict:
        """The parameters that determine the store's content (not how it is parallelised)."""
        d = asdict(self)
        d.pop("workers")
        d.pop("parallel")
        return d


# ---------------------------------------------------------------------------------------------
def preprocess(source: VolumeSource, out, params: BuildParams = BuildParams(), *,
               resume: bool = False, force: bool = False, progress: bool | None = None) -> dict:
    """Build the store for ``source`` at ``out`` and return its manifest (see :mod:`.format`).

    Safety (module docstring): one writer per output (a lock beside it), an output apart from
    every input, a new store made visible only once its metadata is whole, a replaced store
    (``force``) kept readable until the new one is complete, and a resume refused when the
    source's data differ from the interrupted build's.
    """
    out = Path(out)
    if out.name in ("", ".."):  # "." or "..": the lock and temporary builds need a name
        out = Path(os.path.abspath(out))
    if resume and force:
        raise LfsimError("--resume and --force exclude each other")
    check_apart(out, source.inputs(), "store")
    layout = OctreeLayout(tuple(source.shape), params.brick, params.apron)
    _check_size(layout, source, params)
    t0 = time.perf_counter()
    out.parent.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):
        mode = _check_output(out, resume, force)
        _remove_leftovers(out)
        stats = source.stats()
        if stats.nonfinite_count:
            raise LfsimError(
                f"{source.name}: {stats.nonfinite_count} NaN/Inf voxels, the first at (z, y, x) = "
                f"{stats.first_nonfinite}; replace them (e.g. --nonfinite zero) or fix the data")
        build = {"format": fmt.FORMAT_VERSION, "source": source.describe(),
                 "params": params.content(), "layout": layout.describe(),
                 "value_range": [stats.vmin, stats.vmax], "source_bytes": source.nbytes,
                 "source_identity": source.identity()}
        if mode == "complete":
            _check_resumable(out, build)
            shutil.rmtree(out / fmt.PROGRESS, ignore_errors=True)
            return integrity.load_manifest(out)
        target = out if mode == "resume" else temp_sibling(out, "build")
        try:
            if mode == "resume":
                _check_resumable(out, build)
            _write_metadata(target, layout, source, params, build)
            if mode == "new":  # visible, hence resumable, only once its metadata is whole
                os.rename(target, out)
                target = out
            builder = _Builder(target, layout, source, params, (stats.vmin, stats.vmax))
            builder.run(progress)
            _check_unchanged(source, build)
            manifest = _finish(target, layout, source, params, build, builder,
                               time.perf_counter() - t0)
            if mode == "replace":  # one atomic swap; the old store goes only now
                exchange(target, out)
                shutil.rmtree(target, ignore_errors=True)
            return manifest
        except BaseException as e:
            # Leave nothing half-written: a failed new build is removed (a kill or Ctrl-C keeps
            # its progress for --resume), a failed replacement too (the old store is untouched),
            # an interrupted --resume keeps what was there.
            if target != out or (mode == "new" and not isinstance(e, KeyboardInterrupt)):
                shutil.rmtree(target, ignore_errors=True)
            if isinstance(e, Exception) and is_space_error(e):
                raise disk_full_error(out, _store_bytes_bound(layout, source, params)) from None
            raise


def _check_output(out: Path, resume: bool, force: bool) -> str:
    """``'new'``, ``'replace'`` (``force``), ``'resume'`` or ``'complete'`` (a resume of a
    finished store): what is to be done at ``out``."""
    if not out.exists():
        if resume:
            raise LfsimError(f"{out}: nothing to resume (no such store); drop --resume")
        return "new"
    is_store = (out / fmt.GROUP).is_file() or (out / "zarr.json").is_file() \
        or (out / fmt.OLD_MANIFEST).is_file()
    if resume:
        fmt.refuse_old_format(out)
        if fmt.build_record(out) is None:
            raise LfsimError(f"{out}: not an lfsim store build (no build record in {fmt.GROUP}); "
                             "cannot resume")
        # killed after its manifest was written: complete; resuming only tidies up
        return "complete" if fmt.is_complete(out) else "resume"
    if not force:
        raise LfsimError(f"{out} already exists; pass --resume to finish an interrupted build "
                         "or --force to replace it")
    if not is_store and (not out.is_dir() or any(out.iterdir())):
        raise LfsimError(f"{out} exists and is not an lfsim store; refusing to delete it with --force")
    if out.is_symlink():  # the swap would move the link, not the store it points to
        raise LfsimError(f"{out} is a symbolic link; give the store's real path "
                         f"({out.resolve()}) to replace it with --force")
    return "replace"


def _remove_leftovers(out: Path) -> None:
    """Remove the temporary builds of writers that were killed (we hold the lock: none runs)."""
    for p in out.parent.glob(f".{glob.escape(out.name)}.*.build"):
        shutil.rmtree(p, ignore_errors=True)


def _check_size(layout: OctreeLayout, source: VolumeSource, params: BuildParams) -> None:
    """Refuse a brick larger than the volume needs, and a build that cannot fit in memory.

    A brick may exceed the volume up to the default 32 (tiny test volumes), never beyond the
    smallest power of two that holds the whole volume: a larger one only pads with copies.
    Memory: each worker holds one unit, its ``side³`` voxels of region (source dtype) and working
    copies; the estimate is ``itemsize + 13`` bytes per voxel, about three times the tracemalloc
    peak of one unit measured on embryo (uint8, brick 32: 80 MB for 260³ voxels, 4.7 B/voxel).
    """
    whole = 1 << max(2, int(np.ceil(np.log2(max(source.shape)))))
    if params.brick > max(whole, BuildParams.brick):
        z, y, x = source.shape
        raise LfsimError(f"brick {params.brick} is larger than the volume ({x}x{y}x{z}); one brick "
                         f"of {whole} already holds it (use --brick {min(whole, 32)})")
    nb = [s.stop - s.start for s in layout.unit_bricks(0, (0, 0, 0))]
    voxels = int(np.prod([n * layout.brick + 2 * layout.apron for n in nb], dtype=np.int64))
    workers = params.workers or len(os.sched_getaffinity(0))
    need = workers * voxels * (source.dtype.itemsize + 13)
    avail = _available_memory()
    if avail is not None and need > avail:
        raise LfsimError(f"{workers} workers of --brick {params.brick} need about "
                         f"{need / 2**30:.1f} GiB, {avail / 2**30:.1f} GiB is available; use a "
                         "smaller --brick or fewer --workers")


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _store_bytes_bound(layout: OctreeLayout, source: VolumeSource, params: BuildParams) -> int:
    """Uncompressed size of the store: the lossless pyramid plus every brick stored (bytes)."""
    item = source.dtype.itemsize
    levels = range(0 if params.keep_level0 else 1, layout.levels)
    pyramid = sum(int(np.prod(layout.level_shape(lv), dtype=np.int64)) * item for lv in levels)
    atlas = sum(layout.brick_count(lv) * layout.padded ** 3 for lv in range(layout.levels))
    return pyramid + atlas


def _check_resumable(out: Path, build: dict) -> None:
    old = fmt.build_record(out) or {}
    for key in ("format", "source", "params", "layout"):
        if old.get(key) != build[key]:
            raise LfsimError(f"{out}: cannot resume, its build {key} differs from this one "
                             f"({old.get(key)} vs {build[key]}); use --force to rebuild")
    why = same_identity(old.get("source_identity") or {}, build["source_identity"])
    if why:
        raise LfsimError(f"{out}: cannot resume, the source is not the one the build started "
                         f"from ({why}); use --force to rebuild")


def _check_unchanged(source: VolumeSource, build: dict) -> None:
    """Refuse to complete a store whose source files changed while it was built."""
    if file_stats(source.inputs()) != build["source_identity"]["files"]:
        raise LfsimError(f"{source.name}: the source files changed during the build (size or "
                         "modification time); the store was not completed: run it again once "
                         "they are final")


def _write_metadata(out: Path, layout: OctreeLayout, source: VolumeSource, params: BuildParams,
                    build: dict) -> None:
    """Write the build record (attributes of the lfsim group) and every array's metadata, each
    saying what it holds (idempotent: a resume rewrites them)."""
    out.mkdir(parents=True, exist_ok=True)
    fmt.write_json_atomic(out / fmt.GROUP, fmt.group_metadata(
        {"lfsim": {"format": fmt.FORMAT_VERSION, "build": build}}))
    fmt.write_json_atomic(out / "lfsim" / "levels" / "zarr.json", fmt.group_metadata())
    P, U = layout.padded, layout.unit
    vr = build["value_range"]
    for level in range(layout.levels):
        if level > 0 or params.keep_level0:
            c = fmt.PYRAMID_CHUNK
            fmt.write_json_atomic(out / str(level) / "zarr.json", fmt.array_metadata(
                layout.level_shape(level), source.dtype, (c, c, c), zstd_level=params.zstd_level,
                shard=fmt.pyramid_shard(level, layout.brick, layout.unit),
                attributes=fmt.pyramid_array_attributes(level)))
        ldir = out / "lfsim" / "levels" / str(level)
        fmt.write_json_atomic(ldir / "zarr.json", fmt.group_metadata({"lfsim": {"level": level}}))
        grid = layout.grid(level)
        fmt.write_json_atomic(ldir / "bricks" / "zarr.json", fmt.array_metadata(
            [g * P for g in grid], np.uint8, (P, P, P), shard=(U * P,) * 3,
            zstd_level=params.zstd_level,
            attributes=fmt.level_array_attributes("bricks", level, layout.brick, layout.apron, vr)))
        for name, dt in _field_dtypes().items():
            fmt.write_json_atomic(ldir / name / "zarr.json", fmt.array_metadata(
                grid, dt, [min(g, 128) for g in grid], zstd_level=params.zstd_level,
                attributes=fmt.level_array_attributes(name, level, layout.brick, layout.apron, vr)))


def _field_dtypes() -> dict[str, np.dtype]:
    return {"offset": np.float32, "scale": np.float32, "vmin": np.float32, "vmax": np.float32,
            "flags": np.uint8, "occupancy": np.uint64}


# ---------------------------------------------------------------------------------------------
class _Builder:
    """Runs the work units of every level, skipping those already done."""

    def __init__(self, out, layout, source, params, value_range):
        self.out, self.layout, self.source, self.params = out, layout, source, params
        self.value_range = value_range
        self.integer = source.dtype.kind in "iu"
        self.progress_dir = out / fmt.PROGRESS
        self.progress_dir.mkdir(parents=True, exist_ok=True)
        self._arrays: dict[str, ts.TensorStore] = {}

    def array(self, path: str) -> ts.TensorStore:
        if path not in self._arrays:
            self._arrays[path] = ts.open(fmt.tensorstore_spec(self.out, path)).result()
        return self._arrays[path]

    def progress_file(self, level, unit) -> Path:
        return self.progress_dir / f"{level}_{unit[0]}_{unit[1]}_{unit[2]}.npz"

    def run(self, progress: bool | None) -> None:
        from tqdm import tqdm

        total = sum(len(self.layout.units(lv)) for lv in range(self.layout.levels))
        workers = self.params.workers or len(os.sched_getaffinity(0))
        processes = self.params.parallel == "processes" or (
            self.params.parallel == "auto" and workers > 2)
        pool = (ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                    initializer=_init_worker, initargs=(self, os.getpid()))
                if processes else ThreadPoolExecutor(workers))
        with tqdm(total=total, unit="unit", desc="preprocess", disable=None if progress is None
                  else not progress, leave=False) as bar, pool:
            for level in range(self.layout.levels):
                todo = [u for u in self.layout.units(level) if not self.progress_file(level, u).exists()]
                bar.update(len(self.layout.units(level)) - len(todo))
                run = _run_unit if processes else self.unit
                try:
                    for _ in pool.map(run, [level] * len(todo), todo):
                        bar.update(1)
                except BaseException:
                    # stop at the first failure: drop the queued units, wait for the running ones
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_arrays"] = {}            # TensorStore handles are reopened in each worker
        return state

    # -- one work unit ---------------------------------------------------------------------
    def unit(self, level: int, unit: tuple[int, int, int]) -> None:
        lay = self.layout
        vox = lay.unit_voxels(level, unit)
        bricks = lay.unit_bricks(level, unit)
        nb = [s.stop - s.start for s in bricks]
        start = [s.start - lay.apron for s in vox]
        size = [n * lay.brick + 2 * lay.apron for n in nb]
        region = read_padded(self._reader(level), lay.level_shape(level), start, size)
        valid = tuple(s.stop - s.start for s in vox)
        enc = encode_unit(region, lay, valid, self.value_range, self.params.empty_below, self.integer,
                          self._children(level, bricks) if level else None)

        writes = []
        P = lay.padded
        atlas = tuple(slice(s.start * P, s.stop * P) for s in bricks)
        writes.append(self.array(f"lfsim/levels/{level}/bricks")[atlas].write(enc.q))
        a = lay.apron
        interior = region[a:a + valid[0], a:a + valid[1], a:a + valid[2]]
        if level == 0 and self.params.keep_level0:
            writes.append(self.array("0")[vox].write(np.ascontiguousarray(interior)))
        if level + 1 < lay.levels:
            down = downsample2(interior)
            target = tuple(slice(s.start // 2, s.start // 2 + n) for s, n in zip(vox, down.shape))
            writes.append(self.array(str(level + 1))[target].write(self._as_source_dtype(down)))
        failed = []
        for w in writes:  # wait for every write, even after one failed: none may land later,
            try:          # in a store that was removed meanwhile
                w.result()
            except Exception as e:  # noqa: BLE001 -- re-raised below
                failed.append(e)
        if failed:
            raise failed[0]
        self._record(level, unit, enc)

    def _children(self, level: int, bricks) -> tuple[np.ndarray, np.ndarray]:
        """:func:`children_summary` of the bricks ``bricks`` of ``level`` (>= 1), from the progress
        files of ``level - 1``: every unit of the finer level is done before this level starts
        (:meth:`run`), and its files stay until the store is finished, also across ``--resume``.
        A parent's children ``2 * bricks`` lie in whole units of the finer level (``unit`` is a
        power of two) and never past ``2 * bricks.stop``."""
        lay, U = self.layout, self.layout.unit
        lo = [2 * s.start for s in bricks]
        occupancy = np.zeros([2 * (s.stop - s.start) for s in bricks], np.uint64)
        flags = np.full(occupancy.shape, EMPTY, np.uint8)  # absent children: empty
        ugrid = lay.unit_grid(level - 1)
        for unit in product(*(range(a // U, min(-(-(a + n) // U), g))
                              for a, n, g in zip(lo, occupancy.shape, ugrid))):
            dst = tuple(slice(s.start - a, s.stop - a)
                        for s, a in zip(lay.unit_bricks(level - 1, unit), lo))
            with np.load(self.progress_file(level - 1, unit)) as f:
                occupancy[dst], flags[dst] = f["occupancy"], f["flags"]
        return children_summary(occupancy, flags)

    def _reader(self, level: int):
        if level == 0:
            return self.source.read
        arr = self.array(str(level))
        return lambda z, y, x: arr[z, y, x].read().result()

    def _as_source_dtype(self, data: np.ndarray) -> np.ndarray:
        dt = self.source.dtype
        if dt.kind in "iu":
            info = np.iinfo(dt)
            return np.clip(np.rint(data), info.min, info.max).astype(dt)
        return data.astype(dt, copy=False)

    def _record(self, level, unit, enc) -> None:
        fields = enc.fields()
        h = hashlib.sha256()
        for name in fmt.LEVEL_FIELDS:
            h.update(np.ascontiguousarray(fields[name]))
        if (enc.flags == STORED).any():  # otherwise q is all zeros, implied by the flags
            h.update(enc.q)
        buf = io.BytesIO()
        np.savez(buf, **fields, err=np.array([enc.err_sq_sum, enc.err_count, enc.err_max]),
                 digest=np.frombuffer(h.digest(), np.uint8))
        path = self.progress_file(level, unit)
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, path)  # the unit counts as done only once its file is whole

    # -- gathering ---------------------------------------------------------------------------
    def gather(self, level: int) -> tuple[dict[str, np.ndarray], dict, bytes]:
        """Per-brick arrays of a level, its error statistics and its content digest."""
        grid = self.layout.grid(level)
        fields = {n: np.zeros(grid, dt) for n, dt in _field_dtypes().items()}
        sq = count = emax = 0.0
        h = hashlib.sha256()
        for unit in self.layout.units(level):
            with np.load(self.progress_file(level, unit)) as f:
                sl = self.layout.unit_bricks(level, unit)
                for n in fmt.LEVEL_FIELDS:
                    fields[n][sl] = f[n]
                s, c, m = f["err"]
                sq, count, emax = sq + s, count + c, max(emax, m)
                h.update(f["digest"].tobytes())
        err = {"rms": float(np.sqrt(sq / count)) if count else 0.0, "max_abs": float(emax),
               "voxels": int(count)}
        return fields, err, h.digest()


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return "lfsim " + version("lfsim")
    except PackageNotFoundError:
        return "lfsim"


_WORKER: "_Builder | None" = None


def _init_worker(builder: _Builder, parent: int) -> None:
    global _WORKER
    _WORKER = builder
    _die_with_parent(parent)


def _die_with_parent(parent: int) -> None:
    """End this worker process when the ``parent`` process dies (even of SIGKILL).

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; elsewhere (and for a parent already gone) a
    daemon thread polls the parent pid once a second. A worker holds nothing that needs cleaning
    up: its writes are idempotent and the unit is redone on ``--resume``.
    """
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=watch, name="lfsim-parent-watch", daemon=True).start()


def _run_unit(level: int, unit) -> None:
    _WORKER.unit(level, unit)


def _finish(out, layout, source, params, build, builder: _Builder, seconds: float) -> dict:
    digest = hashlib.sha256()
    levels = []
    for level in range(layout.levels):
        fields, err, d = builder.gather(level)
        for name, data in fields.items():
            builder.array(f"lfsim/levels/{level}/{name}").write(data).result()
        digest.update(d)
        flags = fields["flags"]
        levels.append({"level": level, "shape_zyx": list(layout.level_shape(level)),
                       "grid_zyx": list(layout.grid(level)), "bricks": int(flags.size),
                       "stored": int((flags == STORED).sum()), "empty": int((flags == EMPTY).sum()),
                       "constant": int((flags == CONSTANT).sum()), "quantization_error": err})
    lossless = list(range(0 if params.keep_level0 else 1, layout.levels))
    attrs = {"ome": fmt.ome_multiscales(source.name, source.spacing, lossless,
                                        getattr(source, "unit", None), version=_version()),
             "lfsim": {"format": fmt.FORMAT_VERSION, "brick": layout.brick, "apron": layout.apron,
                       "levels": layout.levels, "spacing_xyz": list(source.spacing),
                       "unit": getattr(source, "unit", None),
                       "orientation": fmt.orientation_attributes(build["source"]),
                       "manifest": "attributes.lfsim.manifest of lfsim/zarr.json",
                       "specification": "FORMAT.md of the lfsim repository"}}
    fmt.write_json_atomic(out / "zarr.json", fmt.group_metadata(attrs))
    manifest = {**build, "levels": levels, "lossless_levels": lossless,
                "content_digest": digest.hexdigest(), "build_seconds": seconds,
                "completed": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    manifest = integrity.seal(out, manifest)  # last: the store is now complete
    shutil.rmtree(out / fmt.PROGRESS, ignore_errors=True)
    return manifest
