"""On-disk layout of an lfsim store: a self-describing Zarr v3 hierarchy.

::

    STORE/
      zarr.json                 group; attributes: OME-Zarr 0.5 ``multiscales`` + ``lfsim`` summary
      0/ 1/ ... N-1/            lossless pyramid in the source dtype (OME-Zarr datasets, chunks 64³)
      lfsim/
        build.json              build parameters, written first (``--resume`` checks them)
        progress/               one small .npz per finished work unit (removed when complete)
        levels/L/
          bricks                uint8 brick atlas, brick (i,j,k) at [i*P:(i+1)*P, ...], P = B + 2·apron;
                                one Zarr chunk per brick, sharded by work unit; empty and constant
                                bricks are not written (and never read: their flags say so)
          offset scale vmin vmax flags occupancy      per-brick arrays over the brick grid
        COMPLETE.json.sha256    digest of the manifest's bytes (sha256sum format)
        COMPLETE.json           completion manifest, written last: a store without it is refused

Every chunk (and every shard index) carries a crc32c checksum, so a corrupt chunk fails on read.
The manifest is sealed (:mod:`.integrity`): it carries its own digest, the sha256 of every metadata
document and a bitmap of the chunk files of every array, so a missing chunk or an edited document
is refused rather than read as fill values.
The 8-bit brick encoding is not a plain image (each brick has its own value mapping and an apron),
so it lives beside the standard pyramid instead of replacing it: any OME-Zarr viewer shows the
pyramid; lfsim's renderer streams the bricks.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

LEVEL_FIELDS = ("offset", "scale", "vmin", "vmax", "flags", "occupancy")
MANIFEST = "lfsim/COMPLETE.json"
BUILD = "lfsim/build.json"
PROGRESS = "lfsim/progress"
FORMAT_VERSION = 2  # 2: sealed manifest (integrity record and digests)

_CRC = {"name": "crc32c"}


def _codecs(zstd_level: int) -> list:
    return [{"name": "bytes", "configuration": {"endian": "little"}},
            {"name": "zstd", "configuration": {"level": zstd_level, "checksum": False}}, _CRC]


def array_metadata(shape, dtype: np.dtype, chunk, *, shard=None, zstd_level=3, fill=0) -> dict:
    """Zarr v3 array metadata: regular chunks, zstd + crc32c, optionally sharded."""
    dt = np.dtype(dtype).name
    if shard is None:
        chunk_grid, codecs = chunk, _codecs(zstd_level)
    else:
        chunk_grid = shard
        codecs = [{"name": "sharding_indexed", "configuration": {
            "chunk_shape": list(chunk), "codecs": _codecs(zstd_level),
            "index_codecs": [{"name": "bytes", "configuration": {"endian": "little"}}, _CRC],
            "index_location": "end"}}]
    return {"zarr_format": 3, "node_type": "array", "shape": [int(n) for n in shape],
            "data_type": dt, "chunk_grid": {"name": "regular", "configuration": {
                "chunk_shape": [int(n) for n in chunk_grid]}},
            "chunk_key_encoding": {"name": "default", "configuration": {"separator": "/"}},
            "fill_value": fill, "codecs": codecs, "attributes": {}}


def tensorstore_spec(root: Path, path: str) -> dict:
    """Spec opening an existing array of the store with TensorStore (the fast reader)."""
    return {"driver": "zarr3", "kvstore": {"driver": "file", "path": str(root / path)},
            "recheck_cached_data": False, "recheck_cached_metadata": False}


def write_bytes_atomic(path: Path, data: bytes) -> None:
    """Write a file so that a reader sees either the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON so that a reader sees either the old file or the whole new one."""
    write_bytes_atomic(path, json.dumps(obj, indent=1).encode())


def group_metadata(attributes: dict | None = None) -> dict:
    return {"zarr_format": 3, "node_type": "group", "attributes": attributes or {}}


def ome_multiscales(name: str, spacing_xyz, levels, unit: str | None) -> dict:
    """OME-Zarr 0.5 ``ome`` attribute for datasets at the given pyramid levels."""
    sx, sy, sz = spacing_xyz
    axes = [{"name": n, "type": "space", **({"unit": unit} if unit else {})} for n in "zyx"]
    datasets = [{"path": str(lv), "coordinateTransformations": [
        {"type": "scale", "scale": [sz * 2 ** lv, sy * 2 ** lv, sx * 2 ** lv]}]} for lv in levels]
    return {"version": "0.5", "multiscales": [{"name": name, "axes": axes, "datasets": datasets}]}
