"""Opening a store and reading its bricks (the renderer's hot path) with TensorStore.

Nothing is read as a fill value by accident. Opening checks the sealed manifest and every metadata
document against their digests (:mod:`.integrity`); the per-brick arrays are read only after their
chunk files are checked against the manifest's chunk bitmaps; a brick is read only if its flags say
it is stored, through a TensorStore handle that refuses a missing chunk
(``fill_missing_data_reads: false``) instead of returning zeros. Every failure is an
:class:`LfsimError` naming the array and chunk or brick.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import tensorstore as ts

from ..errors import LfsimError
from . import format as fmt
from . import integrity
from .bricking import EMPTY, STORED
from .layout import OctreeLayout


@dataclass(frozen=True)
class LevelIndex:
    """Per-brick arrays of one level, shape = brick grid (z, y, x)."""

    offset: np.ndarray
    scale: np.ndarray
    vmin: np.ndarray
    vmax: np.ndarray
    flags: np.ndarray
    occupancy: np.ndarray


@dataclass
class VerifyReport:
    """What :meth:`BrickStore.verify` read and found.

    documents : metadata documents parsed and matched to the manifest's digests (the lfsim group
        document holding the manifest included). chunks : chunk files per kind (``pyramid``, ``index``: the
        per-brick arrays, ``shards``: brick shards) read and checked. bricks : stored bricks read
        (each an inner chunk of a shard). problems : one line per damaged thing (empty: intact).
    """

    documents: int = 0
    chunks: dict = field(default_factory=lambda: {"pyramid": 0, "index": 0, "shards": 0})
    bricks: int = 0
    problems: list = field(default_factory=list)
    damaged: list = field(default_factory=list)
    content_digest: str | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def summary(self) -> str:
        c = self.chunks
        return (f"{self.documents} metadata documents, {sum(c.values())} chunk files "
                f"({c['pyramid']} pyramid, {c['index']} per-brick, {c['shards']} brick shards "
                f"holding {self.bricks} bricks)")


class BrickStore:
    """A complete lfsim store, opened read-only.

    ``read_bricks(level, indices)`` returns the 8-bit bricks (with apron) of the given nodes;
    ``decode`` maps them to source units. A chunk that is corrupt or missing raises
    :class:`LfsimError` naming the level and brick. ``check_documents=False`` skips the digests of
    the metadata documents on open (for :meth:`verify`, which reports each one).
    """

    def __init__(self, path, *, check_documents: bool = True):
        self.path = Path(path)
        if not (self.path / "zarr.json").is_file() and not (self.path / fmt.GROUP).is_file():
            raise LfsimError(f"{self.path}: not an lfsim store (no zarr.json); build one with "
                             "'lfsim preprocess SRC -o STORE'")
        fmt.refuse_old_format(self.path)
        if not fmt.is_complete(self.path):
            raise LfsimError(f"{self.path}: store is incomplete (interrupted build?); finish it with "
                             "'lfsim preprocess SRC -o STORE --resume'")
        self.manifest = m = integrity.load_manifest(self.path, check_documents=check_documents)
        if m.get("format") != fmt.FORMAT_VERSION:
            raise LfsimError(f"{self.path}: store format {m.get('format')} is not "
                             f"{fmt.FORMAT_VERSION}; rebuild it with 'lfsim preprocess SRC -o STORE "
                             "--force'")
        try:
            lay = m["layout"]
            self.layout = OctreeLayout(tuple(lay["shape_zyx"]), lay["brick"], lay["apron"], lay["unit"])
            self.value_range = tuple(float(v) for v in m["value_range"])
            self.dtype = np.dtype(m["source"]["dtype"])
            self.lossless_levels = [int(v) for v in m["lossless_levels"]]
        except (KeyError, TypeError, ValueError) as e:
            raise LfsimError(f"{self.path}: malformed manifest in {fmt.GROUP} ({type(e).__name__}: "
                             f"{e}); rebuild the store") from None
        self._strict: dict[int, ts.TensorStore] = {}
        self._filled: dict[str, ts.TensorStore] = {}

    def __repr__(self) -> str:
        z, y, x = self.layout.shape
        return (f"BrickStore[{self.path}, {x}x{y}x{z} {self.dtype.name}, "
                f"{self.layout.levels} levels, brick {self.layout.brick}+{self.layout.apron}]")

    # -- metadata -------------------------------------------------------------------------------
    @cached_property
    def index(self) -> list[LevelIndex]:
        """Per-level brick summaries (small: read once)."""
        return [self._level_index(level) for level in range(self.layout.levels)]

    def _level_index(self, level: int) -> LevelIndex:
        fields, grid = {}, self.layout.grid(level)
        for name in fmt.LEVEL_FIELDS:
            path = f"lfsim/levels/{level}/{name}"
            integrity.check_chunks(self.path, self.manifest, path)   # no chunk read as fill
            arr = self._array(path)
            if tuple(arr.shape) != tuple(grid):
                raise LfsimError(f"{self.path}: {path} has shape {tuple(arr.shape)}, the brick grid "
                                 f"is {grid}; {integrity.fix(self.path)}")
            fields[name] = self._guard(arr.read().result, f"level {level} {name} array")
        return LevelIndex(**fields)

    def _array(self, path: str, *, strict: bool = False, context=None) -> ts.TensorStore:
        """TensorStore handle of array ``path``; ``strict``: a missing chunk is an error."""
        spec = fmt.tensorstore_spec(self.path, path)
        if strict:
            spec["fill_missing_data_reads"] = False
        kw = {} if context is None else {"context": context}
        return self._guard(lambda: ts.open(spec, **kw).result(), f"array {path} (metadata)")

    # -- bricks ------------------------------------------------------------------------------
    def _brick_array(self, level: int) -> ts.TensorStore:
        if level not in self._strict:
            self._strict[level] = self._array(f"lfsim/levels/{level}/bricks", strict=True,
                                              context=_CONTEXT)
        return self._strict[level]

    def read_bricks(self, level: int, indices, *, failed: list | None = None) -> np.ndarray:
        """uint8 bricks ``(n, P, P, P)`` for the nodes ``indices`` (n × (z, y, x)) of ``level``.

        Only bricks flagged stored are read (concurrently); empty and constant ones are zeros. A
        stored brick that is missing or corrupt raises :class:`LfsimError`, or, if ``failed`` is a
        list, is appended to it as ``(i, message)`` and comes back as zeros.
        """
        P = self.layout.padded
        indices = np.asarray(indices, dtype=np.int64).reshape(-1, 3)
        grid = np.array(self.layout.grid(level)) if 0 <= level < self.layout.levels else None
        if grid is None or (indices < 0).any() or (indices >= grid).any():
            raise LfsimError(f"{self.path}: brick indices out of the grid of level {level}")
        out = np.zeros((len(indices), P, P, P), np.uint8)
        stored = np.flatnonzero(self.index[level].flags[tuple(indices.T)] == STORED)
        if not len(stored):
            return out
        arr = self._brick_array(level)
        futures = [(i, arr[z * P:(z + 1) * P, y * P:(y + 1) * P, x * P:(x + 1) * P].read())
                   for i, (z, y, x) in zip(stored, indices[stored])]
        for i, f in futures:
            try:
                out[i] = self._guard(f.result, f"level {level} brick (z, y, x) = "
                                     f"{tuple(int(v) for v in indices[i])}")
            except LfsimError as e:
                if failed is None:
                    raise
                failed.append((int(i), str(e)))
        return out

    def decode(self, level: int, indices, bricks: np.ndarray) -> np.ndarray:
        """float32 source values of ``bricks`` read for ``indices``: offset + q * scale."""
        idx = tuple(np.asarray(indices).reshape(-1, 3).T)
        lv = self.index[level]
        return (lv.offset[idx][:, None, None, None]
                + bricks.astype(np.float32) * lv.scale[idx][:, None, None, None])

    def assemble_level(self, level: int) -> np.ndarray:
        """The whole level rebuilt from its decoded brick interiors (empty bricks: NaN)."""
        lay, B, a = self.layout, self.layout.brick, self.layout.apron
        grid = lay.grid(level)
        out = np.full([g * B for g in grid], np.nan, np.float32)
        idx = np.argwhere(np.ones(grid, bool))
        bricks = self.decode(level, idx, self.read_bricks(level, idx))
        for (z, y, x), b in zip(idx, bricks):
            if self.index[level].flags[z, y, x] != EMPTY:
                out[z * B:(z + 1) * B, y * B:(y + 1) * B, x * B:(x + 1) * B] = b[a:a + B, a:a + B, a:a + B]
        zs, ys, xs = lay.level_shape(level)
        return out[:zs, :ys, :xs]

    def read_level(self, level: int) -> np.ndarray:
        """The lossless pyramid level, in the source dtype (only for small volumes)."""
        if level not in self.lossless_levels:
            raise LfsimError(f"{self.path}: level {level} of the lossless pyramid was not stored")
        integrity.check_chunks(self.path, self.manifest, str(level))
        arr = self._array(str(level))
        return self._guard(arr.read().result, f"lossless level {level}")

    # -- integrity ------------------------------------------------------------------------
    def content_digest(self) -> str:
        """Digest recomputed from everything stored, in the order the builder hashed it (reads
        the whole store: :meth:`verify`); raises :class:`LfsimError` if anything is damaged."""
        return self.verify().content_digest

    def verify(self, *, raise_on_problem: bool = True) -> VerifyReport:
        """Parse every metadata document, read every chunk file and every stored brick, and
        recompute the content digest. Returns a :class:`VerifyReport` listing every problem;
        if there is one and ``raise_on_problem``, raises :class:`LfsimError` naming the first."""
        from .verify import verify_store

        report = verify_store(self)
        if report.problems and raise_on_problem:
            raise LfsimError(f"{self.path}: corrupt or missing data, {len(report.problems)} "
                             f"problems, the first: {report.problems[0]}; rebuild the store")
        return report

    def _guard(self, read, what: str):
        try:
            return read()
        except (ValueError, RuntimeError, OSError) as e:
            msg = str(e).splitlines()[0][:200] if str(e) else type(e).__name__
            raise LfsimError(f"{self.path}: corrupt, missing or unreadable chunk at {what}: {msg}; "
                             f"{integrity.fix(self.path)}") from None


def unit_hash(fields: dict, q: np.ndarray | None) -> bytes:
    """The builder's digest of one work unit: its per-brick arrays, then its bricks ``q`` if any
    brick of the unit is stored (otherwise ``q`` is all zeros, implied by the flags)."""
    h = hashlib.sha256()
    for name in fmt.LEVEL_FIELDS:
        h.update(np.ascontiguousarray(fields[name]))
    if q is not None and (fields["flags"] == STORED).any():
        h.update(q)
    return h.digest()


_CONTEXT = ts.Context({"cache_pool": {"total_bytes_limit": 0},
                       "data_copy_concurrency": {"limit": 4}, "file_io_concurrency": {"limit": 16}})
