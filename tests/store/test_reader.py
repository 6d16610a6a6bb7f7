"""The store reader: sealed manifest, strict brick reads, chunk bitmaps, verify report.

Independent references: zarr-python reads the same arrays (a second Zarr v3 implementation), the
file system is walked directly for chunk files, and the canonical digest is recomputed here from
its definition (sorted-key, separator-free JSON, sha256).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil

import numpy as np
import pytest
import zarr

from lfsim import cli
from lfsim.errors import LfsimError
from lfsim.store import integrity
from lfsim.store.bricking import STORED
from lfsim.store.reader import BrickStore


def test_manifest_digest_is_sha256_of_canonical_json(neghip_store):
    m = dict(neghip_store.manifest)
    digest = m.pop("manifest_sha256")
    text = json.dumps(m, sort_keys=True, separators=(",", ":"))
    assert digest == hashlib.sha256(text.encode()).hexdigest()
    docs = m["integrity"]["metadata"]
    assert "zarr.json" in docs and "0/zarr.json" in docs
    assert "lfsim/zarr.json" not in docs                 # it holds the manifest: sealed by it
    for doc, d in docs.items():
        assert d == hashlib.sha256((neghip_store.path / doc).read_bytes()).hexdigest()


def test_chunk_bitmaps_list_exactly_the_chunk_files(ironprot_store):
    root = ironprot_store.path
    on_disk = {}
    for dirpath, _, files in os.walk(root):
        rel = os.path.relpath(dirpath, root).split(os.sep)
        if "c" in rel and files:
            array = "/".join(rel[:rel.index("c")])
            for f in files:
                on_disk.setdefault(array, set()).add(tuple(int(v) for v in rel[rel.index("c") + 1:] + [f]))
    chunks = ironprot_store.manifest["integrity"]["chunks"]
    for array, rec in chunks.items():
        want = integrity.expected_chunks(ironprot_store.manifest, array)
        assert {tuple(int(v) for v in i) for i in np.argwhere(want)} == on_disk.get(array, set())
        assert rec["count"] == int(want.sum())
    assert set(on_disk) <= set(chunks)
    # EMPTY bricks below 8 leave whole arrays or shards unwritten: the bitmaps must say so
    assert any(rec["count"] < np.prod(rec["grid"]) for rec in chunks.values())


def test_read_bricks_matches_zarr_python_and_zeros_where_not_stored(ironprot_store):
    store, P = ironprot_store, ironprot_store.layout.padded
    group = zarr.open_group(store.path, mode="r")
    for level in range(store.layout.levels):
        idx = np.argwhere(np.ones(store.layout.grid(level), bool))
        got = store.read_bricks(level, idx)
        arr = group[f"lfsim/levels/{level}/bricks"]
        flags = store.index[level].flags
        for (z, y, x), b in zip(idx, got):
            if flags[z, y, x] == STORED:
                np.testing.assert_array_equal(b, arr[z * P:(z + 1) * P, y * P:(y + 1) * P, x * P:(x + 1) * P])
                assert b.any()              # verify relies on this: stored bricks span codes
            else:
                assert not b.any()


def test_read_bricks_rejects_indices_outside_the_grid(neghip_store):
    grid = neghip_store.layout.grid(0)
    for bad in ([grid[0], 0, 0], [-1, 0, 0]):
        with pytest.raises(LfsimError, match="out of the grid"):
            neghip_store.read_bricks(0, [bad])
    with pytest.raises(LfsimError, match="out of the grid"):
        neghip_store.read_bricks(neghip_store.layout.levels, [[0, 0, 0]])


def test_read_level_refuses_a_missing_pyramid_chunk(neghip_store, tmp_path):
    out = tmp_path / "s.lfs"
    shutil.copytree(neghip_store.path, out)
    np.testing.assert_array_equal(BrickStore(out).read_level(1),
                                  zarr.open_array(out / "1", mode="r")[:])
    (out / "1/c/0/0/0").unlink()
    with pytest.raises(LfsimError, match=r"1: chunk c/0/0/0 is missing"):
        BrickStore(out).read_level(1)


def test_unsealed_store_is_refused(neghip_store, tmp_path):
    """A manifest without its digest is refused with a hint to rebuild."""
    out = tmp_path / "old.lfs"
    shutil.copytree(neghip_store.path, out)
    p = out / "lfsim/zarr.json"
    doc = json.loads(p.read_text())
    m = doc["attributes"]["lfsim"]["manifest"]
    for key in ("manifest_sha256", "integrity"):
        m.pop(key)
    p.write_text(json.dumps(doc, indent=1))
    with pytest.raises(LfsimError, match="no checksum.*rebuild"):
        BrickStore(out)


def test_format_2_store_is_a_one_line_rebuild_error(neghip_store, tmp_path, capsys):
    """A store of format 2 kept its manifest in lfsim/COMPLETE.json: rebuild it."""
    out = tmp_path / "v2.lfs"
    shutil.copytree(neghip_store.path, out)
    doc = json.loads((out / "lfsim/zarr.json").read_text())
    (out / "lfsim/COMPLETE.json").write_text(json.dumps({**doc["attributes"]["lfsim"]["manifest"],
                                                         "format": 2}))
    (out / "lfsim/zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group",
                                                     "attributes": {}}))
    with pytest.raises(LfsimError, match=r"format 2 .*lfsim preprocess SRC -o STORE --force"):
        BrickStore(out)
    assert cli.main(["info", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--force" in err


def test_verify_json_report(neghip_store, capsys):
    assert cli.main(["verify", str(neghip_store.path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["problems"] == []
    assert report["content_digest"] == neghip_store.manifest["content_digest"]
    assert report["bricks"] == sum(int((lv.flags == STORED).sum()) for lv in neghip_store.index)


def test_verify_lists_every_problem_not_just_the_first(neghip_store, tmp_path, capsys):
    out = tmp_path / "s.lfs"
    shutil.copytree(neghip_store.path, out)
    (out / "2/c/0/0/0").unlink()
    (out / "lfsim/levels/0/vmax/c/0/0/0").write_bytes(b"\0" * 16)
    report = BrickStore(out).verify(raise_on_problem=False)
    assert ("2", (0, 0, 0)) in report.damaged and ("lfsim/levels/0/vmax", (0, 0, 0)) in report.damaged
    assert cli.main(["verify", str(out)]) == 2
    captured = capsys.readouterr()
    assert "2: chunk c/0/0/0 is missing" in captured.out and "levels/0/vmax" in captured.out
    assert len(captured.err.strip().splitlines()) == 1


def test_info_shows_the_seal(neghip_store, capsys):
    assert cli.main(["info", str(neghip_store.path)]) == 0
    out = capsys.readouterr().out
    m = neghip_store.manifest
    files = sum(1 for p in neghip_store.path.rglob("*") if p.is_file() and "c" in p.relative_to(neghip_store.path).parts)
    assert f"manifest sha256 {m['manifest_sha256'][:16]}" in out and f"{files} chunk files" in out
