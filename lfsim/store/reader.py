"""Opening a store and reading its bricks (the renderer's hot path) with TensorStore."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import tensorstore as ts

from ..errors import LfsimError
from . import format as fmt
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


class BrickStore:
    """A complete lfsim store, opened read-only.

    ``read_bricks(level, indices)`` returns the 8-bit bricks (with apron) of the given nodes;
    ``decode`` maps them to source units. A chunk that fails its checksum raises
    :class:`LfsimError` naming the level and brick.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not (self.path / "zarr.json").is_file() and not (self.path / fmt.BUILD).is_file():
            raise LfsimError(f"{self.path}: not an lfsim store (no zarr.json); build one with "
                             "'lfsim preprocess SRC -o STORE'")
        if not (self.path / fmt.MANIFEST).is_file():
            raise LfsimError(f"{self.path}: store is incomplete (interrupted build?); finish it with "
                             "'lfsim preprocess SRC -o STORE --resume'")
        try:
            self.manifest = json.loads((self.path / fmt.MANIFEST).read_text())
        except (OSError, ValueError) as e:
            raise LfsimError(f"{self.path}: unreadable manifest {fmt.MANIFEST} ({e})") from None
        if self.manifest.get("format") != fmt.FORMAT_VERSION:
            raise LfsimError(f"{self.path}: store format {self.manifest.get('format')} is not "
                             f"{fmt.FORMAT_VERSION}; rebuild it with this lfsim")
        lay = self.manifest["layout"]
        self.layout = OctreeLayout(tuple(lay["shape_zyx"]), lay["brick"], lay["apron"], lay["unit"])
        self.value_range = tuple(self.manifest["value_range"])
        self.dtype = np.dtype(self.manifest["source"]["dtype"])
        self._bricks: dict[int, ts.TensorStore] = {}

    def __repr__(self) -> str:
        z, y, x = self.layout.shape
        return (f"BrickStore[{self.path}, {x}x{y}x{z} {self.dtype.name}, "
                f"{self.layout.levels} levels, brick {self.layout.brick}+{self.layout.apron}]")

    # -- metadata -------------------------------------------------------------------------------
    @cached_property
    def index(self) -> list[LevelIndex]:
        """Per-level brick summaries (small: read once)."""
        out = []
        for level in range(self.layout.levels):
            fields = {}
            for name in fmt.LEVEL_FIELDS:
                arr = ts.open(fmt.tensorstore_spec(self.path, f"lfsim/levels/{level}/{name}")).result()
                fields[name] = self._guard(lambda: arr.read().result(), f"level {level} {name} array")
            out.append(LevelIndex(**fields))
        return out

    # -- bricks ------------------------------------------------------------------------------
    def _brick_array(self, level: int) -> ts.TensorStore:
        if level not in self._bricks:
            self._bricks[level] = ts.open(fmt.tensorstore_spec(
                self.path, f"lfsim/levels/{level}/bricks"), context=_CONTEXT).result()
        return self._bricks[level]

    def read_bricks(self, level: int, indices) -> np.ndarray:
        """uint8 bricks ``(n, P, P, P)`` for the nodes ``indices`` (n × (z, y, x)) of ``level``.

        Reads are issued concurrently. Empty and constant bricks come back as zeros.
        """
        arr, P = self._brick_array(level), self.layout.padded
        indices = np.asarray(indices, dtype=np.int64).reshape(-1, 3)
        out = np.empty((len(indices), P, P, P), np.uint8)
        futures = [arr[z * P:(z + 1) * P, y * P:(y + 1) * P, x * P:(x + 1) * P].read()
                   for z, y, x in indices]
        for i, (f, idx) in enumerate(zip(futures, indices)):
            out[i] = self._guard(f.result, f"level {level} brick (z, y, x) = {tuple(int(v) for v in idx)}")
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
        if level not in self.manifest["lossless_levels"]:
            raise LfsimError(f"{self.path}: level {level} of the lossless pyramid was not stored")
        arr = ts.open(fmt.tensorstore_spec(self.path, str(level))).result()
        return self._guard(lambda: arr.read().result(), f"lossless level {level}")

    # -- integrity ------------------------------------------------------------------------
    def content_digest(self) -> str:
        """Digest recomputed from everything stored, in the order the builder hashed it."""
        lay, total = self.layout, hashlib.sha256()
        for level in range(lay.levels):
            lv = self.index[level]
            level_hash = hashlib.sha256()
            for unit in lay.units(level):
                sl = lay.unit_bricks(level, unit)
                h = hashlib.sha256()
                for name in fmt.LEVEL_FIELDS:
                    h.update(np.ascontiguousarray(getattr(lv, name)[sl]))
                P = lay.padded
                region = tuple(slice(s.start * P, s.stop * P) for s in sl)
                q = self._guard(lambda: self._brick_array(level)[region].read().result(),
                                f"level {level} unit {unit}")
                if (lv.flags[sl] == STORED).any():
                    h.update(q)
                level_hash.update(h.digest())
            total.update(level_hash.digest())
        return total.hexdigest()

    def verify(self) -> None:
        """Read every stored brick, raising :class:`LfsimError` at the first corrupt one."""
        for level in range(self.layout.levels):
            idx = np.argwhere(self.index[level].flags == STORED)
            for start in range(0, len(idx), 4096):
                self.read_bricks(level, idx[start:start + 4096])

    def _guard(self, read, what: str):
        try:
            return read()
        except (ValueError, RuntimeError, OSError) as e:
            msg = str(e).splitlines()[0][:200]
            raise LfsimError(f"{self.path}: corrupt or unreadable chunk at {what}: {msg}") from None


_CONTEXT = ts.Context({"cache_pool": {"total_bytes_limit": 0},
                       "data_copy_concurrency": {"limit": 4}, "file_io_concurrency": {"limit": 16}})
