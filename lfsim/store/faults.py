"""Fault injection: damage one chunk of a store the way failing disks, copies and people do.

Used by the integrity tests and ``benchmarks/faults_corrupt.py``. A *target* is one chunk as
the reader sees it: a chunk file of the OME-Zarr pyramid or of a per-brick array, or one brick
(an inner chunk of a brick shard, located through the shard index). Damage is a flipped byte, a
deletion (the file; for a brick, its shard-index entry, with the index checksum recomputed so
the shard still opens: the case a plain checksum cannot see) or a truncation.

Shard layout: :mod:`.integrity` (``sharding_indexed``, index at the end, crc32c).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import crc32c
import numpy as np

from . import integrity

ABSENT = integrity.ABSENT
HOW = ("flip", "delete", "truncate")


@dataclass(frozen=True)
class Target:
    """One chunk: ``array`` path in the store, ``index`` as ``verify`` names it (the brick
    index for bricks, else the chunk file's index: a pyramid shard's for its inner chunks), the
    ``file`` holding it and, for an inner chunk of a shard, its ``(offset, nbytes)`` in the shard
    and the number of inner chunks of the shard."""

    array: str
    index: tuple
    file: Path
    span: tuple | None = None
    inner: int = 0

    @property
    def in_shard(self) -> bool:
        return self.span is not None

    @property
    def is_brick(self) -> bool:
        return self.in_shard and self.array.endswith("/bricks")


def shard_index(data: bytes, n: int) -> np.ndarray:
    """``(n, 2)`` uint64 (offset, nbytes) of a shard's inner chunks (unchecked: the shard may
    be damaged already)."""
    return np.frombuffer(data[-(16 * n + 4):-4], "<u8").reshape(n, 2)


def targets(root) -> list[Target]:
    """Every chunk of the store, as :class:`Target`, in a fixed order."""
    root = Path(root)
    manifest = integrity.load_manifest(root, check_documents=False)
    out = []
    for array in sorted(manifest["integrity"]["chunks"]):
        meta = json.loads((root / array / "zarr.json").read_text())
        grid = integrity.chunk_grid(meta)
        for idx in map(tuple, np.argwhere(integrity.chunk_files(root / array, grid))):
            file = root / array / "c" / "/".join(map(str, idx))
            codec = meta["codecs"][0]
            if codec["name"] != "sharding_indexed":
                out.append(Target(array, tuple(int(i) for i in idx), file))
                continue
            inner = [s // c for s, c in zip(meta["chunk_grid"]["configuration"]["chunk_shape"],
                                           codec["configuration"]["chunk_shape"])]
            entries = shard_index(file.read_bytes(), int(np.prod(inner)))
            for cell, (off, nbytes) in zip(np.argwhere(np.ones(inner, bool)), entries):
                if off != ABSENT:
                    brick = tuple(int(i * n + c) for i, n, c in zip(idx, inner, cell))
                    name = brick if array.endswith("/bricks") else tuple(int(i) for i in idx)
                    out.append(Target(array, name, file, (int(off), int(nbytes)), len(entries)))
    return out


def damage(t: Target, how: str, rng: np.random.Generator) -> None:
    """Damage target ``t``: ``'flip'`` one bit of one byte, ``'delete'`` it, ``'truncate'`` it
    (an inner chunk of a shard: the entry in the shard index, with the index checksum recomputed;
    the shard, to a random length that cuts into the chunk's bytes)."""
    if how not in HOW:
        raise ValueError(f"damage {how!r} is not one of {HOW}")
    data = bytearray(t.file.read_bytes())
    lo, hi = (t.span[0], t.span[0] + t.span[1]) if t.in_shard else (0, len(data))
    if how == "flip":
        data[int(rng.integers(lo, hi))] ^= 1 << int(rng.integers(8))
    elif how == "truncate":
        data = data[:int(rng.integers(lo, hi))]
    elif not t.in_shard:
        t.file.unlink()
        return
    else:                                  # drop the brick's entry from the shard index
        n = t.inner
        entries = shard_index(bytes(data), n).copy()
        hit = np.flatnonzero((entries[:, 0] == lo) & (entries[:, 1] == hi - lo))
        entries[hit] = ABSENT
        body = entries.astype("<u8").tobytes()
        data[-(16 * n + 4):] = body + crc32c.crc32c(body).to_bytes(4, "little")
    t.file.write_bytes(bytes(data))


def garble_document(path: Path, rng: np.random.Generator) -> None:
    """Damage a JSON document: random bytes, a flipped bit, or a changed value that parses."""
    path = Path(path)
    kind = int(rng.integers(3))
    if kind == 0:
        path.write_bytes(rng.bytes(int(rng.integers(1, 300))))
    elif kind == 1:
        data = bytearray(path.read_bytes())
        data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        path.write_bytes(bytes(data))
    else:                                  # still valid JSON: the case a parser cannot see
        doc = json.loads(path.read_text())
        if "fill_value" in doc and rng.integers(2):
            doc["fill_value"] = 1              # missing chunks would read as ones
        else:
            doc["attributes" if "attributes" in doc else "garbled"] = {"x": int(rng.integers(1 << 30))}
        path.write_text(json.dumps(doc))
