"""Integrity of a store: the sealed manifest, and what it says exists on disk.

The builder's last act is :func:`seal`: it adds to the manifest

* ``integrity.metadata``: the sha256 of every other metadata document (each ``zarr.json`` but the
  lfsim group's, which holds the manifest), so an edited or garbled document is refused even
  when it still parses;
* ``integrity.chunks``: per array, its chunk grid and which chunk files exist (a bitmap), so a
  chunk that disappears is refused instead of being read as the fill value (Zarr's rule for a
  missing chunk, which would render a missing brick or flags chunk as empty space);
* ``manifest_sha256``: the sha256 of the canonical JSON (sorted keys, no spaces, ASCII) of every
  other field, checked on every open;

and then writes the lfsim group document ``lfsim/zarr.json`` with the manifest as
``attributes.lfsim.manifest`` (atomically; it replaces the build record written first): the
store's last write, so a store whose lfsim group has a manifest is complete.

The document must also be byte for byte what lfsim writes for its content (``json.dumps(doc,
indent=1)``): a change the canonical digest cannot see (white space, key order) or a field
added beside the manifest is refused too. This takes the place of format 2's digest file beside
the manifest (``COMPLETE.json.sha256``): any file in the hierarchy that is not a Zarr document
or chunk makes zarr-python warn, and the root group, written before the seal, cannot hold it.

Chunk bitmaps are C-ordered over the chunk grid (the shard grid of a sharded array), packed 8 per
byte (:func:`numpy.packbits`), zlib-compressed and base64-encoded: 1/8 byte per chunk at most.
A sharded pyramid level also gets ``inner``: the same bitmap over its inner chunks (shard grid ×
inner chunks per shard), read from the shard indexes, since an inner chunk dropped from an index
whose checksum was recomputed would read as the fill value. (The brick shards need none: a brick
flagged stored that reads as zeros is missing, :mod:`.verify`.)

Shard layout (Zarr v3 ``sharding_indexed``, index at the end): ``n`` inner chunks in C order,
each ``(offset, nbytes)`` as little-endian uint64 (``2**64 - 1`` twice: absent), then the
crc32c of those ``16 n`` bytes as a little-endian uint32.
"""

from __future__ import annotations

import base64
import hashlib
import json
import zlib
from pathlib import Path

import crc32c
import numpy as np

from ..errors import LfsimError
from . import format as fmt

DIGEST_KEY = "manifest_sha256"
ABSENT = np.uint64(2**64 - 1)
_FIX = "run 'lfsim verify' on the store to see what is damaged, then rebuild it"


def fix(root) -> str:
    """The advice ending an integrity error."""
    return f"run 'lfsim verify {root}' to see what is damaged, then rebuild the store"


def sha256_file(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def canonical_digest(manifest: dict) -> str:
    """sha256 of the canonical JSON of ``manifest`` without its own digest field."""
    body = {k: v for k, v in manifest.items() if k != DIGEST_KEY}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


# -- what a store holds -------------------------------------------------------------------------
def metadata_documents(root: Path) -> list[str]:
    """Store-relative paths of every ``zarr.json`` but the lfsim group's (it holds the manifest)
    and those of the build's progress files."""
    root = Path(root)
    docs = [p.relative_to(root).as_posix() for p in root.rglob("zarr.json")]
    return sorted(d for d in docs if d != fmt.GROUP and not d.startswith(fmt.PROGRESS + "/"))


def array_paths(root: Path, docs) -> list[str]:
    """Store-relative paths of the arrays among the metadata documents ``docs``."""
    out = []
    for d in docs:
        if d.endswith("zarr.json") and read_json(Path(root) / d).get("node_type") == "array":
            out.append(d[:-len("zarr.json")].rstrip("/"))
    return out


def read_json(path: Path):
    """Parsed JSON document; :class:`LfsimError` if it is missing or not JSON."""
    try:
        return json.loads(Path(path).read_bytes())
    except (OSError, ValueError) as e:
        raise LfsimError(f"{path}: unreadable metadata ({str(e).splitlines()[0][:120]}); {_FIX}") from None


def chunk_grid(meta: dict) -> tuple[int, ...]:
    """Number of chunk files per axis of a Zarr v3 array (shards for a sharded array)."""
    try:
        shape = meta["shape"]
        chunk = meta["chunk_grid"]["configuration"]["chunk_shape"]
        return tuple(-(-int(n) // int(c)) for n, c in zip(shape, chunk))
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        raise LfsimError(f"malformed array metadata (shape / chunk_grid); {_FIX}") from None


def chunk_files(array_dir: Path, grid) -> np.ndarray:
    """bool ``grid``: which chunk files ``c/i/j/k`` exist under ``array_dir``; files that are
    not chunk keys of the grid raise :class:`LfsimError` (they would be junk or a wrong grid)."""
    present = np.zeros(grid, bool)
    base = Path(array_dir) / "c"
    if not base.is_dir():
        return present
    for f in base.rglob("*"):
        if f.is_dir():
            continue
        parts = f.relative_to(base).parts
        try:
            idx = tuple(int(p) for p in parts)
            if len(idx) != len(grid) or any(not 0 <= i < g for i, g in zip(idx, grid)):
                raise ValueError
        except ValueError:
            raise LfsimError(f"{f}: unexpected file in a chunk folder; {_FIX}") from None
        present[idx] = True
    return present


def shard_inner(meta: dict) -> tuple[int, ...] | None:
    """Inner chunks per shard along each axis of a sharded array; ``None`` if unsharded."""
    try:
        codec = meta["codecs"][0]
        if codec.get("name") != "sharding_indexed":
            return None
        outer = meta["chunk_grid"]["configuration"]["chunk_shape"]
        return tuple(int(s) // int(c) for s, c in zip(outer, codec["configuration"]["chunk_shape"]))
    except (KeyError, TypeError, ValueError, ZeroDivisionError, IndexError):
        raise LfsimError(f"malformed array metadata (codecs); {_FIX}") from None


def shard_index(data: bytes, n: int) -> np.ndarray:
    """``(n, 2)`` uint64 (offset, nbytes) of a shard's inner chunks; :class:`ValueError` if the
    index is cut off, fails its crc32c or points past the data."""
    size = 16 * n + 4
    if len(data) < size:
        raise ValueError("shard shorter than its index")
    body = data[-size:-4]
    if crc32c.crc32c(body) != int.from_bytes(data[-4:], "little"):
        raise ValueError("shard index fails its crc32c")
    entries = np.frombuffer(body, "<u8").reshape(n, 2)
    used = entries[:, 0] != ABSENT
    if (entries[used].sum(axis=1) > len(data) - size).any():
        raise ValueError("shard index points past the data")
    return entries


def inner_chunks(array_dir: Path, inner, shards: np.ndarray) -> tuple[np.ndarray, dict]:
    """bool over the inner-chunk grid (``shards.shape × inner``): which inner chunks the indexes
    of the shard files ``shards`` (bool over the shard grid) list; and ``{shard: why}`` for the
    shards whose index cannot be read."""
    present = np.zeros([g * n for g, n in zip(shards.shape, inner)], bool)
    bad = {}
    for idx in map(tuple, np.argwhere(shards)):
        try:
            entries = shard_index(Path(array_dir, "c", *map(str, idx)).read_bytes(), int(np.prod(inner)))
        except (OSError, ValueError) as e:
            bad[tuple(int(i) for i in idx)] = str(e)
            continue
        cells = tuple(slice(i * n, (i + 1) * n) for i, n in zip(idx, inner))
        present[cells] = (entries[:, 0] != ABSENT).reshape(inner)
    return present, bad


def encode_bitmap(present: np.ndarray) -> str:
    return base64.b64encode(zlib.compress(np.packbits(present.ravel()).tobytes(), 9)).decode()


def decode_bitmap(text: str, grid) -> np.ndarray:
    try:
        bits = np.unpackbits(np.frombuffer(zlib.decompress(base64.b64decode(text)), np.uint8))
        return bits[:int(np.prod(grid))].astype(bool).reshape(grid)
    except (ValueError, zlib.error, TypeError):
        raise LfsimError(f"malformed chunk bitmap in the manifest; {_FIX}") from None


# -- sealing and checking ------------------------------------------------------------------------
def seal(root, manifest: dict) -> dict:
    """Add the integrity record and digest to ``manifest``, write it into the lfsim group
    document (atomically, last) and return the sealed manifest."""
    root = Path(root)
    docs = metadata_documents(root)
    chunks = {}
    for path in array_paths(root, docs):
        grid = chunk_grid(read_json(root / path / "zarr.json"))
        present = chunk_files(root / path, grid)
        chunks[path] = {"grid": list(grid), "count": int(present.sum()),
                        "present": encode_bitmap(present)}
        inner = None if path.endswith("/bricks") else shard_inner(read_json(root / path / "zarr.json"))
        if inner:
            cells, bad = inner_chunks(root / path, inner, present)
            if bad:
                raise LfsimError(f"{root}: {path}: a shard index written by this build is "
                                 f"unreadable ({next(iter(bad.values()))}); build again")
            chunks[path]["inner"] = {"grid": list(cells.shape), "present": encode_bitmap(cells)}
    sealed = {**manifest, "integrity": {
        "metadata": {d: sha256_file(root / d) for d in docs}, "chunks": chunks}}
    sealed[DIGEST_KEY] = canonical_digest(sealed)
    fmt.write_json_atomic(root / fmt.GROUP, group_document(sealed))
    return sealed


def group_document(manifest: dict) -> dict:
    """The lfsim group document of a complete store with this (sealed) manifest."""
    return fmt.group_metadata({"lfsim": {"format": fmt.FORMAT_VERSION, "manifest": manifest}})


def load_manifest(root, *, check_documents: bool = True) -> dict:
    """The store's manifest, after checking its digest, that its document is exactly the one
    lfsim writes for it and (unless ``check_documents`` is off: ``verify`` reports them instead)
    the digest of every metadata document it lists. Raises :class:`LfsimError` on any mismatch."""
    root = Path(root)
    fmt.refuse_old_format(root)
    where = f"{root}: manifest (attributes.lfsim.manifest of {fmt.GROUP})"
    try:
        raw = (root / fmt.GROUP).read_bytes()
        manifest = json.loads(raw)["attributes"]["lfsim"]["manifest"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        why = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise LfsimError(f"{where} is unreadable ({why}); rebuild the store") from None
    if not isinstance(manifest, dict) or DIGEST_KEY not in manifest:
        raise LfsimError(f"{where} has no checksum (damaged, or built by an older lfsim); "
                         "rebuild the store")
    try:
        ok = manifest[DIGEST_KEY] == canonical_digest(manifest)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise LfsimError(f"{where} does not match its checksum (edited or corrupt); "
                         "rebuild the store")
    if raw != fmt.json_bytes(group_document(manifest)):
        raise LfsimError(f"{root}: {fmt.GROUP} is not the document lfsim wrote for its manifest "
                         "(edited, or another format version); rebuild the store")
    try:
        docs = dict(manifest["integrity"]["metadata"])
    except (KeyError, TypeError, ValueError):
        raise LfsimError(f"{root}: manifest has no metadata checksums; rebuild the store") from None
    for doc, digest in docs.items() if check_documents else ():
        check_document(root, doc, digest)
    return manifest


def check_document(root: Path, doc: str, digest: str) -> None:
    """Raise :class:`LfsimError` unless ``root / doc`` exists and has the sha256 ``digest``."""
    try:
        actual = sha256_file(Path(root) / doc)
    except OSError:
        raise LfsimError(f"{root}: metadata document {doc} is missing; {fix(root)}") from None
    if actual != digest:
        raise LfsimError(f"{root}: metadata document {doc} was changed or is corrupt "
                         f"(sha256 differs from the manifest's); {fix(root)}")


def expected_chunks(manifest: dict, path: str) -> np.ndarray:
    """bool chunk grid of array ``path``: the chunk files the builder wrote."""
    try:
        rec = manifest["integrity"]["chunks"][path]
        grid = tuple(int(g) for g in rec["grid"])
        text = rec["present"]
    except (KeyError, TypeError, ValueError):
        raise LfsimError(f"manifest lists no chunks for array {path}; {_FIX}") from None
    return decode_bitmap(text, grid)


def chunk_differences(root: Path, manifest: dict, path: str) -> list[tuple[tuple, str]]:
    """``(chunk index, line)`` per chunk file of array ``path`` that is missing or should not
    be there."""
    want = expected_chunks(manifest, path)
    have = chunk_files(Path(root) / path, want.shape)

    def lines(where, what):
        return [(tuple(int(v) for v in i), f"{path}: chunk c/{'/'.join(map(str, i))} {what}")
                for i in np.argwhere(where)]
    out = lines(want & ~have, "is missing") + lines(have & ~want, "was not written by the build")
    return out + _inner_differences(root, manifest, path, want & have)


def _inner_differences(root: Path, manifest: dict, path: str, shards: np.ndarray) -> list:
    """Lines for the inner chunks of the shards ``shards`` of ``path`` that differ from the
    manifest's ``inner`` bitmap (none for an array without one)."""
    rec = manifest["integrity"]["chunks"][path].get("inner")
    if rec is None:
        return []
    try:
        grid = tuple(int(g) for g in rec["grid"])
        want = decode_bitmap(rec["present"], grid)
        inner = tuple(g // s for g, s in zip(grid, shards.shape))
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        raise LfsimError(f"malformed inner-chunk record for array {path}; {_FIX}") from None
    have, bad = inner_chunks(Path(root) / path, inner, shards)
    out = [(s, f"{path}: chunk c/{'/'.join(map(str, s))} has a corrupt shard index ({why})")
           for s, why in bad.items()]
    for what, where in (("is missing", want & ~have), ("was not written by the build", have & ~want)):
        for i in np.argwhere(where):
            shard = tuple(int(v) // n for v, n in zip(i, inner))
            if shard in bad or not shards[shard]:
                continue
            out.append((shard, (f"{path}: inner chunk {tuple(int(v) for v in i)} of shard "
                                f"c/{'/'.join(map(str, shard))} {what}")))
    return out


def check_chunks(root: Path, manifest: dict, path: str) -> None:
    """Raise :class:`LfsimError` naming the first chunk file of ``path`` that differs."""
    diff = chunk_differences(root, manifest, path)
    if diff:
        more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
        raise LfsimError(f"{root}: {diff[0][1]}{more}; {fix(root)}")
