"""The preprocessor: stream a volume source into a bricked multiresolution store (SPEC §5).

Levels are built finest first. Each level is cut into work units (``unit``³ bricks, one shard of the
brick arrays); a unit reads its voxels plus apron (from the source for level 0, from the lossless
pyramid for coarser levels), encodes its bricks, writes its shard, down-samples its interior into
the next level of the pyramid and records its per-brick summary in a small progress file. Units run
on a thread pool (NumPy and TensorStore release the GIL), so memory is bounded by the number of
workers times one unit (about 0.5 GB each for 32³ bricks), whatever the size of the volume.

Crash safety: the completion manifest is written last; ``resume=True`` skips the units whose progress
file exists and redoes the rest (a unit's writes are idempotent).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import time
import multiprocessing
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import tensorstore as ts

from ..errors import LfsimError
from ..volume.source import VolumeSource
from . import format as fmt
from .bricking import CONSTANT, EMPTY, STORED, encode_unit, downsample2, read_padded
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
    """Build the store for ``source`` at ``out`` and return its manifest (see :mod:`.format`)."""
    out = Path(out)
    layout = OctreeLayout(tuple(source.shape), params.brick, params.apron)
    t0 = time.perf_counter()
    created = _check_output(out, resume, force)
    stats = source.stats()
    if stats.nonfinite_count:
        raise LfsimError(
            f"{source.name}: {stats.nonfinite_count} NaN/Inf voxels, the first at (z, y, x) = "
            f"{stats.first_nonfinite}; replace them (e.g. --nonfinite zero) or fix the data")
    if created and out.exists():  # --force, and the input is good: now replace the old store
        shutil.rmtree(out) if out.is_dir() else out.unlink()
    try:
        build = {"format": fmt.FORMAT_VERSION, "source": source.describe(),
                 "params": params.content(), "layout": layout.describe(),
                 "value_range": [stats.vmin, stats.vmax], "source_bytes": source.nbytes}
        if created:
            _create_arrays(out, layout, source, params, build)
        else:
            _check_resumable(out, build)
        builder = _Builder(out, layout, source, params, (stats.vmin, stats.vmax))
        builder.run(progress)
        return _finish(out, layout, source, params, build, builder, time.perf_counter() - t0)
    except BaseException as e:
        # Bad input or a failed write: leave nothing half-written (a kill still leaves the
        # progress files, and an interrupted --resume keeps what was there).
        if created and not isinstance(e, KeyboardInterrupt):
            shutil.rmtree(out, ignore_errors=True)
        raise


def _check_output(out: Path, resume: bool, force: bool) -> bool:
    """Return True if a new store is to be created at ``out`` (replacing one with ``force``)."""
    if resume and force:
        raise LfsimError("--resume and --force exclude each other")
    if not out.exists():
        if resume:
            raise LfsimError(f"{out}: nothing to resume (no such store); drop --resume")
        return True
    is_store = (out / fmt.BUILD).is_file() or (out / "zarr.json").is_file()
    if resume:
        if not (out / fmt.BUILD).is_file():
            raise LfsimError(f"{out}: not an lfsim store build (no {fmt.BUILD}); cannot resume")
        if (out / fmt.MANIFEST).is_file():
            raise LfsimError(f"{out}: store is already complete; nothing to resume")
        return False
    if not force:
        raise LfsimError(f"{out} already exists; pass --resume to finish an interrupted build "
                         "or --force to replace it")
    if not is_store and (not out.is_dir() or any(out.iterdir())):
        raise LfsimError(f"{out} exists and is not an lfsim store; refusing to delete it with --force")
    return True


def _check_resumable(out: Path, build: dict) -> None:
    old = json.loads((out / fmt.BUILD).read_text())
    for key in ("format", "source", "params", "layout"):
        if old.get(key) != build[key]:
            raise LfsimError(f"{out}: cannot resume, its build {key} differs from this one "
                             f"({old.get(key)} vs {build[key]}); use --force to rebuild")


def _create_arrays(out: Path, layout: OctreeLayout, source: VolumeSource, params: BuildParams,
                   build: dict) -> None:
    out.mkdir(parents=True)
    fmt.write_json_atomic(out / fmt.BUILD, build)
    fmt.write_json_atomic(out / "lfsim" / "zarr.json", fmt.group_metadata())
    fmt.write_json_atomic(out / "lfsim" / "levels" / "zarr.json", fmt.group_metadata())
    P, U = layout.padded, layout.unit
    for level in range(layout.levels):
        if level > 0 or params.keep_level0:
            fmt.write_json_atomic(out / str(level) / "zarr.json", fmt.array_metadata(
                layout.level_shape(level), source.dtype, (64, 64, 64), zstd_level=params.zstd_level))
        ldir = out / "lfsim" / "levels" / str(level)
        fmt.write_json_atomic(ldir / "zarr.json", fmt.group_metadata())
        grid = layout.grid(level)
        fmt.write_json_atomic(ldir / "bricks" / "zarr.json", fmt.array_metadata(
            [g * P for g in grid], np.uint8, (P, P, P), shard=(U * P,) * 3,
            zstd_level=params.zstd_level))
        for name, dt in _field_dtypes().items():
            fmt.write_json_atomic(ldir / name / "zarr.json", fmt.array_metadata(
                grid, dt, [min(g, 128) for g in grid], zstd_level=params.zstd_level))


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
                                    initializer=_init_worker, initargs=(self,))
                if processes else ThreadPoolExecutor(workers))
        with tqdm(total=total, unit="unit", desc="preprocess", disable=None if progress is None
                  else not progress, leave=False) as bar, pool:
            for level in range(self.layout.levels):
                todo = [u for u in self.layout.units(level) if not self.progress_file(level, u).exists()]
                bar.update(len(self.layout.units(level)) - len(todo))
                run = _run_unit if processes else self.unit
                for _ in pool.map(run, [level] * len(todo), todo):
                    bar.update(1)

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
        enc = encode_unit(region, lay, valid, self.value_range, self.params.empty_below, self.integer)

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
        for w in writes:
            w.result()
        self._record(level, unit, enc)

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


_WORKER: "_Builder | None" = None


def _init_worker(builder: _Builder) -> None:
    global _WORKER
    _WORKER = builder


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
    attrs = {"ome": fmt.ome_multiscales(source.name, source.spacing, lossless, None),
             "lfsim": {"format": fmt.FORMAT_VERSION, "brick": layout.brick, "apron": layout.apron,
                       "levels": layout.levels}}
    fmt.write_json_atomic(out / "zarr.json", fmt.group_metadata(attrs))
    manifest = {**build, "levels": levels, "lossless_levels": lossless,
                "content_digest": digest.hexdigest(), "build_seconds": seconds,
                "completed": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    fmt.write_json_atomic(out / fmt.MANIFEST, manifest)  # last: the store is now complete
    shutil.rmtree(out / fmt.PROGRESS, ignore_errors=True)
    return manifest
