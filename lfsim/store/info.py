"""Summary of a store for ``lfsim info`` (from its sealed manifest, checked on open; no brick is
read)."""

from __future__ import annotations

from pathlib import Path

from ..errors import LfsimError
from .reader import BrickStore


def disk_bytes(path: Path) -> int:
    """Bytes of all files under ``path``."""
    return sum(f.stat().st_size for f in Path(path).rglob("*") if f.is_file())


def store_summary(path) -> dict:
    """Levels, bricks per level, empty fraction, size on disk, compression and error of a store."""
    store = BrickStore(path)
    try:
        return _summary(store)
    except (KeyError, TypeError, ValueError, IndexError, ZeroDivisionError) as e:
        raise LfsimError(f"{store.path}: malformed manifest ({type(e).__name__}: {e}); "
                         "rebuild the store") from None


def _summary(store: BrickStore) -> dict:
    m = store.manifest
    on_disk = disk_bytes(store.path)
    bricks = sum(lv["bricks"] for lv in m["levels"])
    empty = sum(lv["empty"] for lv in m["levels"])
    brick_bytes = disk_bytes(store.path / "lfsim" / "levels")
    return {
        "store": str(store.path),
        "source": m["source"],
        "unit": m["source"].get("unit"),
        "space": m["source"].get("space"),
        "orientation": m["source"].get("orientation"),
        "axes": axis_codes(m["source"].get("orientation"), m["source"].get("space")),
        "value_range": m["value_range"],
        "layout": {k: m["layout"][k] for k in ("brick", "apron", "levels")},
        "levels": m["levels"],
        "bricks": bricks,
        "empty_fraction": empty / bricks,
        "bytes_on_disk": on_disk,
        "brick_bytes_on_disk": brick_bytes,
        "source_bytes": m["source_bytes"],
        "compression_ratio": m["source_bytes"] / max(on_disk, 1),
        "quantization_error_level0": m["levels"][0]["quantization_error"],
        "lossless_levels": m["lossless_levels"],
        "build_params": m["params"],
        "build_seconds": m["build_seconds"],
        "content_digest": m["content_digest"],
        "manifest_sha256": m["manifest_sha256"],
        "metadata_documents": len(m["integrity"]["metadata"]),
        "chunk_files": sum(int(c["count"]) for c in m["integrity"]["chunks"].values()),
    }


def axis_codes(orientation, space) -> str:
    """Where the array axes x, y, z point, one letter each: the patient direction in a ``'RAS'``
    space (``R``/``L``, ``A``/``P``, ``S``/``I``, nibabel's ``aff2axcodes`` convention), else the
    nearest axis of the file's own world (``+x``..``-z``); columns of ``orientation`` are the
    axes' world directions (:mod:`lfsim.volume.orientation`), identity when unknown."""
    import numpy as np

    d = np.eye(3) if orientation is None else np.asarray(orientation, float).reshape(3, 3)
    codes = []
    for col in d.T:
        row = int(np.argmax(np.abs(col)))
        positive = col[row] > 0
        if space == "RAS":
            codes.append("RAS"[row] if positive else "LPI"[row])
        else:
            codes.append(("+" if positive else "-") + "xyz"[row])
    return ("" if space == "RAS" else ",").join(codes)


def format_summary(s: dict) -> str:
    """Human-readable form of :func:`store_summary`."""
    src = s["source"]
    z, y, x = src["shape_zyx"]
    err = s["quantization_error_level0"]
    lines = [
        f"store      {s['store']}",
        f"source     {src['name']} ({src['type']}), {x}x{y}x{z} {src['dtype']}, "
        f"spacing {tuple(src['spacing_xyz'])} {src.get('unit') or '(unit unknown)'}, "
        f"values [{s['value_range'][0]:g}, {s['value_range'][1]:g}]",
        f"unit       {s['unit'] or '(unknown: give preprocess --unit)'}",
        (f"space      RAS (patient), array x,y,z run {'/'.join(s['axes'])}: shown upright from "
         "the front" if s["space"] == "RAS" else
         f"space      the file's own (no patient frame), array x,y,z along {s['axes']}"),
        f"bricks     {s['layout']['brick']}^3 + apron {s['layout']['apron']}, {s['layout']['levels']} levels, "
        f"{s['bricks']} bricks, {100 * s['empty_fraction']:.1f} % empty",
        f"disk       {s['bytes_on_disk'] / 2**20:.1f} MiB ({s['brick_bytes_on_disk'] / 2**20:.1f} MiB bricks), "
        f"source {s['source_bytes'] / 2**20:.1f} MiB, ratio {s['compression_ratio']:.2f}",
        f"8-bit err  RMS {err['rms']:.4g}, max {err['max_abs']:.4g} (source units, level 0)",
        "level  shape (x,y,z)       grid (x,y,z)   stored  empty  const   RMS err   max err",
    ]
    for lv in s["levels"]:
        zs, ys, xs = lv["shape_zyx"]
        gz, gy, gx = lv["grid_zyx"]
        e = lv["quantization_error"]
        lines.append(f"{lv['level']:>5}  {f'{xs}x{ys}x{zs}':<18}  {f'{gx}x{gy}x{gz}':<12}  "
                     f"{lv['stored']:>6} {lv['empty']:>6} {lv['constant']:>6}  {e['rms']:>8.4g}  {e['max_abs']:>8.4g}")
    lines.append(f"params     {s['build_params']}, built in {s['build_seconds']:.1f} s")
    lines.append(f"sealed     manifest sha256 {s['manifest_sha256'][:16]}…, {s['metadata_documents']} "
                 f"metadata documents, {s['chunk_files']} chunk files ('lfsim verify' reads them all)")
    return "\n".join(lines)
