"""``lfsim verify``: read everything a store holds and say what is damaged.

Four passes, each of which only reports (one line per problem), so one run lists every damaged
document, chunk and brick:

1. every metadata document on disk (each ``zarr.json``) is parsed and matched to its digest in
   the sealed manifest; documents missing from disk or unknown to the manifest are problems (the
   lfsim group document, which holds the manifest, was checked when the store was opened);
2. the chunk files of every array are matched to the manifest's chunk bitmaps (missing, extra);
3. every chunk file of the OME-Zarr pyramid and of the per-brick arrays is read (zstd + crc32c);
4. every brick shard is read; a shard that fails is re-read brick by brick to name the bad ones;
   a brick flagged stored that reads as all zeros is missing (a stored brick spans its codes, so
   it has a nonzero code), one flagged empty or constant that holds data is junk. The content
   digest is recomputed in the builder's order and compared with the manifest's.
"""

from __future__ import annotations

import hashlib

import numpy as np

from ..errors import LfsimError
from . import format as fmt
from . import integrity
from .bricking import STORED
from .reader import BrickStore, VerifyReport, unit_hash

_BATCH = 256        # chunk reads in flight at once


def verify_store(store: BrickStore) -> VerifyReport:
    """The :class:`~.reader.VerifyReport` of ``store`` (see the module docstring)."""
    r = VerifyReport()
    _documents(store, r)
    m = store.manifest
    for path in m["integrity"]["chunks"]:
        try:
            diff = integrity.chunk_differences(store.path, m, path)
        except LfsimError as e:
            diff = [(None, str(e))]
        for where, text in diff:
            _problem(r, path, where, text)
    for level in store.lossless_levels:
        _read_chunks(store, str(level), r, "pyramid")
    for level in range(store.layout.levels):
        for name in fmt.LEVEL_FIELDS:
            _read_chunks(store, f"lfsim/levels/{level}/{name}", r, "index")
    digest = hashlib.sha256()
    for level in range(store.layout.levels):
        digest.update(_bricks(store, level, r))
    r.content_digest = digest.hexdigest()
    if r.ok and r.content_digest != m.get("content_digest"):
        r.problems.append("content digest differs from the manifest's (data rewritten with valid "
                          "checksums?)")
        r.damaged.append(("content_digest", None))
    return r


def _metadata_damaged(r: VerifyReport, path: str) -> bool:
    """Whether array ``path``'s ``zarr.json`` was reported: then its chunks are not read (a
    changed shape or codec would read garbage, or fail in ways that say nothing more)."""
    if (f"{path}/zarr.json", None) not in r.damaged:
        return False
    _problem(r, path, None, f"{path}: not read (its zarr.json is damaged)")
    return True


def _problem(r: VerifyReport, path: str, where, text: str) -> None:
    r.problems.append(text)
    r.damaged.append((path, where))


def _documents(store: BrickStore, r: VerifyReport) -> None:
    listed = store.manifest["integrity"]["metadata"]
    on_disk = set(integrity.metadata_documents(store.path))
    for doc in sorted(set(listed) | on_disk):
        if doc not in listed:
            _problem(r, doc, None, f"{doc}: metadata document not written by the build")
            continue
        try:
            integrity.check_document(store.path, doc, listed[doc])
            integrity.read_json(store.path / doc)
            r.documents += 1
        except LfsimError as e:
            _problem(r, doc, None, str(e))
    r.documents += 1                     # the lfsim group's (the manifest), checked on open


def _read_chunks(store: BrickStore, path: str, r: VerifyReport, kind: str) -> None:
    """Read (decode and checksum) every chunk file of the unsharded array ``path``."""
    if _metadata_damaged(r, path):
        return
    try:
        arr = store._array(path)
        chunk = arr.chunk_layout.write_chunk.shape     # one chunk file (a shard if sharded)
        have = integrity.chunk_files(store.path / path, integrity.expected_chunks(store.manifest, path).shape)
    except (LfsimError, ValueError) as e:
        _problem(r, path, None, f"{path}: not read ({str(e).splitlines()[0][:160]})")
        return
    idx = np.argwhere(have)
    per_file = int(np.prod([w // r for w, r in zip(chunk, arr.chunk_layout.read_chunk.shape)]))
    batch = max(1, _BATCH // per_file)   # a shard holds many chunks: fewer reads in flight
    for start in range(0, len(idx), batch):
        part = idx[start:start + batch]
        futures = [arr[tuple(slice(i * c, min((i + 1) * c, n)) for i, c, n in zip(ch, chunk, arr.shape))].read()
                   for ch in part]
        for ch, f in zip(part, futures):
            r.chunks[kind] += 1
            try:
                f.result()
            except (ValueError, RuntimeError, OSError) as e:
                key = "c/" + "/".join(map(str, ch))
                _problem(r, path, tuple(int(v) for v in ch),
                         f"{path}: chunk {key} is corrupt ({str(e).splitlines()[0][:160]})")


def _bricks(store: BrickStore, level: int, r: VerifyReport) -> bytes:
    """Check every brick of ``level``; return the level's content digest (builder's order)."""
    lay, P = store.layout, store.layout.padded
    path = f"lfsim/levels/{level}/bricks"
    if _metadata_damaged(r, path):
        return b""
    try:
        lv = store._level_index(level)
    except LfsimError:
        lv = None                        # already reported: check the shards' checksums only
    try:
        arr = store._array(path)
        shards = integrity.expected_chunks(store.manifest, path)
    except LfsimError as e:
        _problem(r, path, None, f"{path}: not read ({e})")
        return b""
    level_hash = hashlib.sha256()
    for unit in lay.units(level):
        sl = lay.unit_bricks(level, unit)
        region = tuple(slice(s.start * P, s.stop * P) for s in sl)
        r.chunks["shards"] += int(shards[unit])
        bad = set()
        try:
            q = arr[region].read().result()
        except (ValueError, RuntimeError, OSError):
            q, bad = _bricks_one_by_one(arr, level, sl, P, path, r)
        nb = [s.stop - s.start for s in sl]
        nonzero = q.reshape(nb[0], P, nb[1], P, nb[2], P).max(axis=(1, 3, 5)) > 0
        origin = np.array([s.start for s in sl])
        if lv is not None:
            stored = lv.flags[sl] == STORED
            r.bricks += int(stored.sum())
            for b in np.argwhere(stored & ~nonzero):
                where = tuple(int(v) for v in origin + b)
                if where not in bad:
                    _problem(r, path, where, f"{path}: level {level} brick (z, y, x) = {where} is missing")
            for b in np.argwhere(~stored & nonzero):
                where = tuple(int(v) for v in origin + b)
                _problem(r, path, where, f"{path}: level {level} brick (z, y, x) = {where} is flagged empty or "
                         "constant but holds data")
            fields = {n: getattr(lv, n)[sl] for n in fmt.LEVEL_FIELDS}
            level_hash.update(unit_hash(fields, q))
        else:
            r.bricks += int(nonzero.sum())
    return level_hash.digest()


def _bricks_one_by_one(arr, level, sl, P, path, r):
    """Re-read the bricks of a unit that failed as a whole: ``(q with bad bricks zeroed, bad)``."""
    nb = [s.stop - s.start for s in sl]
    q = np.zeros([n * P for n in nb], np.uint8)
    bad = set()
    cells = np.argwhere(np.ones(nb, bool))
    futures = [arr[tuple(slice((s.start + c) * P, (s.start + c + 1) * P) for s, c in zip(sl, cell))].read()
               for cell in cells]
    for cell, f in zip(cells, futures):
        where = tuple(int(s.start + c) for s, c in zip(sl, cell))
        try:
            q[tuple(slice(c * P, (c + 1) * P) for c in cell)] = f.result()
        except (ValueError, RuntimeError, OSError) as e:
            bad.add(where)
            _problem(r, path, where, f"{path}: level {level} brick (z, y, x) = {where} is corrupt "
                     f"({str(e).splitlines()[0][:160]})")
    return q, bad
