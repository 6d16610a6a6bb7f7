"""On-disk layout of an lfsim store: a valid OME-Zarr 0.5 image with lfsim's bricks beside it.

The full specification, for readers without lfsim, is ``FORMAT.md`` at the repository root.

::

    STORE/
      zarr.json                 group; attributes: OME-Zarr 0.5 ``ome`` (multiscales) + ``lfsim``
                                summary (format, brick, apron, levels, unit, orientation)
      0/ 1/ ... N-1/            lossless pyramid in the source dtype (OME-Zarr datasets, chunks 64³
                                grouped in shards of one work unit: :func:`pyramid_shard`;
                                ``dimension_names`` z, y, x)
      lfsim/
        zarr.json               group; ``attributes.lfsim.build`` while building (the build
                                parameters, written first: ``--resume`` checks them), replaced by
                                ``attributes.lfsim.manifest``, the sealed completion manifest,
                                in the store's last write: a store without it is refused
        progress/               one small .npz per finished work unit (only while building)
        levels/L/
          bricks                uint8 brick atlas, brick (i,j,k) at [i*P:(i+1)*P, ...], P = B + 2·apron;
                                one Zarr chunk per brick, sharded by work unit; empty and constant
                                bricks are not written (and never read: their flags say so)
          offset scale vmin vmax flags occupancy      per-brick arrays over the brick grid

Every array says in its ``attributes.lfsim`` what it holds and how to decode it. Every chunk (and
every shard index) carries a crc32c checksum, so a corrupt chunk fails on read. The manifest is
sealed (:mod:`.integrity`): it carries its own digest, the sha256 of every other metadata document
and a bitmap of the chunk files of every array, so a missing chunk or an edited document is refused
rather than read as fill values. No file inside the hierarchy is anything but a Zarr document or
chunk once the build is complete, so zarr-python opens it without a warning.

The 8-bit brick encoding is not a plain image (each brick has its own value mapping and an apron),
so it lives beside the standard pyramid instead of replacing it: any OME-Zarr viewer shows the
pyramid; lfsim's renderer streams the bricks.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import LfsimError

LEVEL_FIELDS = ("offset", "scale", "vmin", "vmax", "flags", "occupancy")
GROUP = "lfsim/zarr.json"            # the lfsim group: build record, then the sealed manifest
OLD_MANIFEST = "lfsim/COMPLETE.json"  # format <= 2 kept the manifest in a loose JSON file
PROGRESS = "lfsim/progress"
#: 2: sealed manifest (integrity record and digests); 3: valid OME-Zarr 0.5 (dimension names,
#: units, per-level translations), manifest and build record as attributes of the lfsim group
FORMAT_VERSION = 4  # 4: coarse occupancy and EMPTY flag cover the children (3 did not)
AXES = ("z", "y", "x")
PYRAMID_CHUNK = 64

_CRC = {"name": "crc32c"}


def _codecs(zstd_level: int) -> list:
    return [{"name": "bytes", "configuration": {"endian": "little"}},
            {"name": "zstd", "configuration": {"level": zstd_level, "checksum": False}}, _CRC]


def array_metadata(shape, dtype: np.dtype, chunk, *, shard=None, zstd_level=3, fill=0,
                   attributes: dict | None = None) -> dict:
    """Zarr v3 array metadata: regular chunks, zstd + crc32c, optionally sharded; axes named
    ``z, y, x`` (``dimension_names``, a MUST of OME-Zarr 0.5 for the pyramid)."""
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
            "fill_value": fill, "codecs": codecs, "attributes": attributes or {},
            "dimension_names": list(AXES)}


def pyramid_shard(level: int, brick: int, unit: int) -> tuple[int, int, int] | None:
    """Shard shape of pyramid level ``level`` (``None``: unsharded), one shard per writer.

    Level 0 is written by its own work units, each ``unit · brick`` voxels per axis at multiples
    of that; level ``L + 1`` by the units of level ``L``, each ``unit · brick / 2`` of it. A shard
    of exactly that edge is written by one unit only, whole: no two workers (processes) ever
    rewrite the same shard file. Unsharded where that edge is no larger than one 64³ chunk.
    """
    edge = unit * brick if level == 0 else unit * brick // 2
    return (edge,) * 3 if edge > PYRAMID_CHUNK else None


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


def json_bytes(obj) -> bytes:
    """The exact bytes lfsim writes for a JSON document (the lfsim group's seal relies on it)."""
    return json.dumps(obj, indent=1).encode()


def write_json_atomic(path: Path, obj) -> None:
    """Write JSON so that a reader sees either the old file or the whole new one."""
    write_bytes_atomic(path, json_bytes(obj))


def group_metadata(attributes: dict | None = None) -> dict:
    return {"zarr_format": 3, "node_type": "group", "attributes": attributes or {}}


# -- the lfsim group: build record, then manifest ------------------------------------------------
def lfsim_group(root) -> dict | None:
    """``attributes.lfsim`` of the store's lfsim group (``None`` if there is no such document);
    :class:`LfsimError` if it is not readable JSON."""
    path = Path(root) / GROUP
    try:
        doc = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as e:
        raise LfsimError(f"{root}: unreadable {GROUP} ({str(e).splitlines()[0][:120]}); "
                         "rebuild the store with 'lfsim preprocess SRC -o STORE --force'") from None
    attrs = doc.get("attributes") if isinstance(doc, dict) else None
    lf = attrs.get("lfsim") if isinstance(attrs, dict) else None
    return lf if isinstance(lf, dict) else {}


def build_record(root) -> dict | None:
    """The build parameters of the store at ``root`` (those of its manifest once complete), or
    ``None`` if it is no lfsim build."""
    lf = lfsim_group(root)
    if not lf:
        return None
    rec = lf.get("manifest", lf.get("build"))
    return rec if isinstance(rec, dict) else None


def is_complete(root) -> bool:
    """Whether the store's last write (the lfsim group with its manifest) happened."""
    lf = lfsim_group(root)
    return bool(lf) and "manifest" in lf


def refuse_old_format(root) -> None:
    """A one-line error for a store written by an older lfsim (format <= 2)."""
    if (Path(root) / OLD_MANIFEST).is_file():
        raise LfsimError(f"{root}: store format 2 or older (lfsim/COMPLETE.json), this lfsim reads "
                         f"format {FORMAT_VERSION}; rebuild it with 'lfsim preprocess SRC -o STORE "
                         "--force'")


# -- OME-Zarr 0.5 --------------------------------------------------------------------------------
def level_translation(level: int, spacing_xyz) -> list[float]:
    """(z, y, x) position of voxel 0 of ``level`` in level-0 physical coordinates.

    Level ``L`` voxel ``i`` is the mean of level-0 voxels ``2^L i ... 2^L i + 2^L - 1`` (the 2×
    box filter applied ``L`` times), whose centre is ``2^L i + (2^L - 1)/2``: scale ``2^L`` and
    translation ``(2^L - 1)/2`` voxels of level 0, times the spacing.
    """
    sx, sy, sz = spacing_xyz
    t = (2 ** level - 1) / 2
    return [t * sz, t * sy, t * sx]


def ome_multiscales(name: str, spacing_xyz, levels, unit: str | None, *,
                    version: str = "") -> dict:
    """OME-Zarr 0.5 ``ome`` attribute for datasets at the given pyramid levels (axes z, y, x of
    type space in ``unit``; per level ``scale`` = spacing × 2^L and ``translation`` of
    :func:`level_translation`)."""
    sx, sy, sz = spacing_xyz
    axes = [{"name": n, "type": "space", **({"unit": unit} if unit else {})} for n in AXES]
    datasets = [{"path": str(lv), "coordinateTransformations": [
        {"type": "scale", "scale": [sz * 2 ** lv, sy * 2 ** lv, sx * 2 ** lv]},
        {"type": "translation", "translation": level_translation(lv, spacing_xyz)}]}
        for lv in levels]
    return {"version": "0.5", "multiscales": [{
        "name": name, "axes": axes, "datasets": datasets, "type": "local_mean",
        "metadata": {"description": "2x2x2 box filter (mean of 8 voxels), the last voxel of an "
                                    "odd axis replicated; integer data rounded half to even",
                     "method": "lfsim.store.bricking.downsample2", "version": version,
                     "args": {"factor": 2, "edge": "replicate"}}}]}


def orientation_attributes(source: dict) -> dict:
    """How the pyramid's axes lie in the source's world frame (OME-Zarr 0.5 has no rotation)."""
    return {"matrix": source.get("orientation", np.eye(3).tolist()), "space": source.get("space"),
            "convention": "columns: unit vectors, in the world frame, along which array x, y, z "
                          "grow; world = origin + matrix . diag(spacing_xyz) . (x, y, z); array "
                          "axes are (z, y, x), x fastest; space 'RAS': patient Right, Anterior, "
                          "Superior"}


# -- what each array of a level is -----------------------------------------------------------
FLAG_VALUES = {"1": "empty: every voxel (apron included) below empty_below; not stored, not drawn",
               "2": "constant: every voxel equals offset; not stored",
               "4": "stored: the brick's codes are in the bricks array"}


def level_array_attributes(name: str, level: int, brick: int, apron: int,
                           value_range) -> dict:
    """``attributes.lfsim`` of array ``lfsim/levels/L/name``: what it holds, how to decode it."""
    P = brick + 2 * apron
    common = {"level": level, "index": "(z, y, x) brick index over the brick grid of the level"}
    what = {
        "bricks": {"what": "uint8 codes of every stored brick, interior plus apron",
                   "decode": "v = offset[i, j, k] + q * scale[i, j, k] (float32, source units)",
                   "brick": brick, "apron": apron, "padded": P,
                   "layout": f"brick (i, j, k) at [i*{P}:(i+1)*{P}, j*{P}:(j+1)*{P}, "
                             f"k*{P}:(k+1)*{P}]; its voxel [a + u] (a = apron) is level voxel "
                             f"brick*i + u, u in -apron .. brick + apron - 1, clamped to the "
                             "volume; one inner chunk per brick",
                   "missing": "bricks not flagged stored are not written (read as 0)"},
        "offset": {**common, "what": "value of code 0, source units (= vmin)"},
        "scale": {**common, "what": "source units per code step (1 for integer data spanning "
                                    "<= 255 steps: lossless; 0 for a constant brick)"},
        "vmin": {**common, "what": "least value over the brick, interior plus apron"},
        "vmax": {**common, "what": "greatest value over the brick, interior plus apron"},
        "flags": {**common, "what": "kind of brick; empty only if no child is non-empty",
                  "values": FLAG_VALUES},
        "occupancy": {**common, "what": "64-bit value histogram mask: bit b set iff some voxel "
                                        "of the brick (apron included) falls in bin b, OR the "
                                        "masks of its children (level - 1)",
                      "bins": 64, "value_range": [float(v) for v in value_range],
                      "bin": "clip(floor((v - value_range[0]) * 64 / (value_range[1] - "
                             "value_range[0])), 0, 63)"},
    }[name]
    return {"lfsim": what}


def pyramid_array_attributes(level: int) -> dict:
    return {"lfsim": {"what": f"level {level} of the lossless pyramid, source dtype",
                      "level": level,
                      "from": "the source voxels" if level == 0 else
                              f"2x2x2 box filter of level {level - 1} (see multiscales metadata)"}}
