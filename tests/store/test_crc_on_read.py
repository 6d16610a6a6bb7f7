"""crc32c on every brick chunk: written correctly (checked here by the Zarr v3 byte layout and the
``crc32c`` package, not by the reader) and enforced when a brick is read.

Zarr v3 ``sharding_indexed`` with ``index_location = "end"``: a shard file is the encoded inner
chunks followed by an index of ``n`` ``(offset, nbytes)`` little-endian uint64 pairs and the
crc32c of that index; each inner chunk is ``zstd payload ‖ crc32c(payload)`` (the ``crc32c`` codec
appends the checksum of its input, little-endian). A missing chunk has offset = nbytes = 2⁶⁴ − 1.

The second guard beside ``test_build.py``'s flipped-byte ``verify()``: here a brick is read with
``read_bricks`` after only its 4 checksum bytes were changed (the zstd payload still decodes), so
nothing but the crc32c check can notice.
"""

from __future__ import annotations

import json

import crc32c
import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import ArraySource

MISSING = 2 ** 64 - 1


@pytest.fixture
def store_path(tmp_path):
    rng = np.random.default_rng(11)
    vol = rng.integers(0, 4000, (24, 24, 24)).astype(np.uint16)      # lossy: every brick stored
    out = tmp_path / "crc.lfs"
    preprocess(ArraySource(vol, name="crc"), out, BuildParams(brick=8))
    return out


def _chunks(store_path, level=0):
    """Every stored inner chunk of the level's brick array: (shard file, shard grid position,
    inner index, payload start, payload end); checks each shard index's own crc32c on the way."""
    root = store_path / "lfsim" / "levels" / str(level) / "bricks"
    meta = json.loads((root / "zarr.json").read_text())
    (codec,) = meta["codecs"]
    assert codec["name"] == "sharding_indexed"
    cfg = codec["configuration"]
    assert cfg["index_location"] == "end" and cfg["index_codecs"][-1]["name"] == "crc32c"
    assert cfg["codecs"][-1]["name"] == "crc32c"                # every inner chunk checksummed
    inner = [s // c for s, c in zip(meta["chunk_grid"]["configuration"]["chunk_shape"],
                                    cfg["chunk_shape"])]
    n = int(np.prod(inner))
    out = []
    for shard in sorted(p for p in (root / "c").rglob("*") if p.is_file()):
        data = shard.read_bytes()
        index, crc = data[-(16 * n + 4):-4], data[-4:]
        assert crc32c.crc32c(index) == int.from_bytes(crc, "little"), f"shard index crc of {shard}"
        pairs = np.frombuffer(index, "<u8").reshape(n, 2)
        pos = tuple(int(p) for p in shard.relative_to(root / "c").parts)
        for k, (offset, nbytes) in enumerate(pairs):
            if offset != MISSING:
                out.append((shard, pos, k, int(offset), int(offset + nbytes)))
    return out, inner, cfg["chunk_shape"]


def test_every_chunk_carries_a_correct_crc32c(store_path):
    chunks, _, _ = _chunks(store_path)
    assert len(chunks) >= 8
    for shard, _, k, start, end in chunks:
        data = shard.read_bytes()
        payload, crc = data[start:end - 4], data[end - 4:end]
        assert crc32c.crc32c(payload) == int.from_bytes(crc, "little"), (shard, k)


def test_a_wrong_checksum_fails_the_read_of_that_brick(store_path):
    chunks, inner, chunk_shape = _chunks(store_path)
    P = BrickStore(store_path).layout.padded
    assert list(chunk_shape) == [P, P, P]                      # one brick per inner chunk
    grid = [tuple(int(v) for v in i) for i in np.ndindex(*BrickStore(store_path).layout.grid(0))]
    before = dict(zip(grid, BrickStore(store_path).read_bricks(0, grid)))
    shard, pos, k, _, end = next(c for c in chunks if c[1] == (0, 0, 0))
    local = np.unravel_index(k, inner)
    brick = tuple(int(p * i + l) for p, i, l in zip(pos, inner, local))
    data = bytearray(shard.read_bytes())
    data[end - 1] ^= 0x01                                      # the checksum, not the payload
    shard.write_bytes(bytes(data))

    store = BrickStore(store_path)
    with pytest.raises(LfsimError, match="corrupt"):
        store.read_bricks(0, [brick])
    # every other brick, in the same shard or not, still reads, unchanged
    others = [b for b in grid if b != brick]
    for b, got in zip(others, store.read_bricks(0, others)):
        np.testing.assert_array_equal(got, before[b], err_msg=str(b))
