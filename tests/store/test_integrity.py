"""Issue 11, read side: every case of the fault battery is refused loudly, never read as zeros.

Each test damages a copy of a small real store (neghip 66³, 8³ bricks) and checks the reader, the
CLI (one line, exit 2) and, where it reads bricks, the renderer.
"""

from __future__ import annotations

import json
import os
import re
import shutil

import numpy as np
import pytest

from lfsim import cli
from lfsim.errors import LfsimError
from lfsim.store import faults, integrity
from lfsim.store.bricking import STORED
from lfsim.store.info import store_summary
from lfsim.store.reader import BrickStore

RENDER = ["--backend", "llvm", "render", "--size", "64x44", "--frames", "0"]  # reaches level 0


@pytest.fixture
def copy(neghip_store, tmp_path):
    """A fresh copy of the neghip store to damage."""
    def make(name="d.lfs"):
        out = tmp_path / name
        shutil.copytree(neghip_store.path, out)
        return out
    return make


def run_cli(argv, capsys):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def one_line_error(rc, err, pattern):
    lines = err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("lfsim: error: "), err
    assert pattern in lines[0], lines[0]


# -- critical: missing chunks are never read as zeros ---------------------------------------------
@pytest.mark.parametrize("name", ["flags", "scale", "occupancy"])
def test_missing_per_brick_chunk_is_refused(copy, name, capsys):
    store_path = copy()
    (store_path / f"lfsim/levels/0/{name}/c/0/0/0").unlink()
    store = BrickStore(store_path)
    with pytest.raises(LfsimError, match=f"levels/0/{name}: chunk c/0/0/0 is missing"):
        store.index
    rc, _, err = run_cli([*RENDER, store_path, "-o", store_path.parent / "x.png"], capsys)
    one_line_error(rc, err, "is missing")
    report = BrickStore(store_path, check_documents=False).verify(raise_on_problem=False)
    assert (f"lfsim/levels/0/{name}", (0, 0, 0)) in report.damaged


def test_missing_brick_inside_a_shard_is_refused(copy):
    """The shard index says 'absent' and its checksum is valid: only the flags can tell."""
    store_path = copy()
    t = next(t for t in faults.targets(store_path) if t.is_brick and t.array.endswith("0/bricks"))
    faults.damage(t, "delete", np.random.default_rng(0))
    store = BrickStore(store_path)
    assert store.index[0].flags[t.index] == STORED
    with pytest.raises(LfsimError, match=r"level 0 brick \(z, y, x\) = " + re.escape(str(t.index))):
        store.read_bricks(0, [t.index])
    failed = []
    bricks = store.read_bricks(0, [t.index, (0, 0, 0)], failed=failed)
    assert [i for i, _ in failed] == [0] and not bricks[0].any()
    report = store.verify(raise_on_problem=False)
    assert report.damaged == [(t.array, t.index)] and "is missing" in report.problems[0]


def test_missing_shard_render_errors_by_default_and_draws_parents_on_request(copy, capsys):
    clean = copy("clean.lfs")
    damaged = copy("damaged.lfs")
    for shard in (damaged / "lfsim/levels/0/bricks/c").rglob("*"):
        if shard.is_file():                    # every level-0 shard: the render needs level 0
            shard.unlink()
    png = {n: damaged.parent / f"{n}.png" for n in ("clean", "error", "parent")}
    rc, _, err = run_cli([*RENDER, clean, "-o", png["clean"], "--on-missing-brick", "parent"], capsys)
    assert rc == 0 and err == ""
    rc, _, err = run_cli([*RENDER, damaged, "-o", png["error"]], capsys)
    one_line_error(rc, err, "level 0 brick")
    assert "lfsim verify" in err and not png["error"].exists()

    stats = damaged.parent / "stats.json"
    rc, _, err = run_cli([*RENDER, damaged, "-o", png["parent"], "--on-missing-brick", "parent",
                          "--stats", stats], capsys)
    assert rc == 0
    warned = [ln for ln in err.splitlines() if ln.startswith("lfsim: warning: ")]
    assert warned and len(warned) == len(err.splitlines())          # one line each, no tracebacks
    failed = json.loads(stats.read_text())["frames"][-1]["failed_bricks"]
    assert failed > 0 and f"{failed} bricks could not be read" in err
    from matplotlib.image import imread

    a = imread(png["clean"])[..., :3].astype(np.float64)
    b = imread(png["parent"])[..., :3].astype(np.float64)
    # the parents' coarser data stands in: close to the clean image, nowhere near black
    assert np.abs(a - b).mean() < 0.15 * np.abs(a).mean()


# -- high: the manifest is checksummed ----------------------------------------------------------
def _edit_manifest(path, edit, dumps=lambda doc: json.dumps(doc, indent=1)):
    p = path / "lfsim/zarr.json"
    doc = json.loads(p.read_text())
    edit(doc["attributes"]["lfsim"]["manifest"])
    p.write_text(dumps(doc))


def test_edited_value_range_is_refused_by_open_info_and_render(copy, capsys):
    store_path = copy()
    _edit_manifest(store_path, lambda m: m["value_range"].__setitem__(1, m["value_range"][1] + 1))
    with pytest.raises(LfsimError, match="does not match its checksum"):
        BrickStore(store_path)
    with pytest.raises(LfsimError, match="does not match its checksum"):
        store_summary(store_path)
    for argv in (["info", store_path], [*RENDER, store_path, "-o", store_path.parent / "x.png"]):
        rc, _, err = run_cli(argv, capsys)
        one_line_error(rc, err, "does not match its checksum")


def test_manifest_document_must_be_the_bytes_lfsim_writes(copy):
    """What the canonical digest cannot see is refused too: other formatting (a resealed edit
    written by another tool), an attribute added beside the manifest."""
    store_path = copy()
    p = store_path / "lfsim/zarr.json"
    good = p.read_bytes()

    def reseal(m):
        m["value_range"][1] += 1
        m[integrity.DIGEST_KEY] = integrity.canonical_digest(m)
    _edit_manifest(store_path, reseal, dumps=json.dumps)
    with pytest.raises(LfsimError, match="not the document lfsim wrote"):
        BrickStore(store_path)
    p.write_bytes(good.replace(b"\n", b"\r\n", 1))                  # white space only
    with pytest.raises(LfsimError, match="not the document lfsim wrote"):
        BrickStore(store_path)
    doc = json.loads(good)
    doc["attributes"]["lfsim"]["note"] = "added by hand"
    p.write_text(json.dumps(doc, indent=1))
    with pytest.raises(LfsimError, match="not the document lfsim wrote"):
        BrickStore(store_path)
    p.write_bytes(good)
    BrickStore(store_path)


def test_random_bit_flips_of_the_manifest_are_all_refused(copy):
    store_path = copy()
    p = store_path / "lfsim/zarr.json"
    good = p.read_bytes()
    rng = np.random.default_rng(11)
    for _ in range(30):
        data = bytearray(good)
        data[int(rng.integers(len(data)))] ^= 1 << int(rng.integers(8))
        p.write_bytes(bytes(data))
        with pytest.raises(LfsimError):
            BrickStore(store_path)
    p.write_bytes(good)
    BrickStore(store_path)


def test_flipped_key_name_is_one_line_error(copy, capsys):
    store_path = copy()
    p = store_path / "lfsim/zarr.json"
    p.write_text(p.read_text().replace('"value_range"', '"value_rangf"'))
    rc, _, err = run_cli(["info", store_path], capsys)
    one_line_error(rc, err, "manifest")


def test_manifest_is_the_lfsim_groups_attribute_and_nothing_else_is_loose(neghip_store):
    """The manifest lives in lfsim/zarr.json; no file of the store is anything but a Zarr
    document or a chunk (c/...), so zarr-python has nothing to warn about."""
    root = neghip_store.path
    doc = json.loads((root / "lfsim/zarr.json").read_text())
    assert doc["attributes"]["lfsim"]["manifest"] == neghip_store.manifest
    assert set(doc["attributes"]["lfsim"]) == {"format", "manifest"}
    loose = [p for p in root.rglob("*") if p.is_file() and p.name != "zarr.json"
             and "c" not in p.relative_to(root).parts]
    assert loose == []


# -- high: verify reads the pyramid and every metadata document -----------------------------------
def test_verify_reads_the_pyramid(copy, capsys):
    store_path = copy()
    rng = np.random.default_rng(3)
    chunk = next(t for t in faults.targets(store_path) if t.array == "0")
    good = chunk.file.read_bytes()
    for _ in range(10):
        faults.damage(chunk, "flip", rng)
        rc, out, err = run_cli(["verify", store_path], capsys)
        one_line_error(rc, err, "0: chunk c/0/0/0 is corrupt")
        assert "1 problems" in err
        chunk.file.write_bytes(good)
    assert run_cli(["verify", store_path], capsys)[0] == 0


def test_verify_refuses_garbled_root_metadata_and_names_it(copy, capsys):
    store_path = copy()
    (store_path / "zarr.json").write_bytes(np.random.default_rng(0).bytes(200))
    with pytest.raises(LfsimError, match="metadata document zarr.json"):
        BrickStore(store_path)
    rc, out, err = run_cli(["verify", store_path], capsys)
    one_line_error(rc, err, "zarr.json")
    assert "  zarr.json: " in out or "metadata document zarr.json" in out


def test_verify_counts_match_the_files_on_disk(neghip_store, capsys):
    """Independent count: every zarr.json and chunk file under the store, by walking it."""
    root = neghip_store.path
    files = [p for p in root.rglob("*") if p.is_file()]
    docs = [p for p in files if p.name == "zarr.json"]                # lfsim/zarr.json included
    chunks = [p for p in files if "c" in p.relative_to(root).parts]
    pyramid = [p for p in chunks if p.relative_to(root).parts[0] != "lfsim"]
    shards = [p for p in chunks if "bricks" in p.relative_to(root).parts]
    report = neghip_store.verify()
    assert report.documents == len(docs)
    assert report.chunks == {"pyramid": len(pyramid), "shards": len(shards),
                             "index": len(chunks) - len(pyramid) - len(shards)}
    assert report.bricks == sum(int((lv.flags == STORED).sum()) for lv in neghip_store.index)
    assert report.content_digest == neghip_store.manifest["content_digest"]
    rc, out, _ = run_cli(["verify", root], capsys)
    assert rc == 0 and f"{len(docs)} metadata documents" in out and "all intact" in out


# -- medium: one-line errors instead of tracebacks -------------------------------------------------
def test_missing_level_directory_is_one_line_error(copy, capsys):
    store_path = copy()
    shutil.rmtree(store_path / "lfsim/levels/1")
    for argv in (["info", store_path], ["verify", store_path],
                 [*RENDER, store_path, "-o", store_path.parent / "x.png"]):
        rc, _, err = run_cli(argv, capsys)
        one_line_error(rc, err, "levels/1")


def test_invalid_bricks_metadata_under_verify_is_one_line_error(copy, capsys):
    store_path = copy()
    (store_path / "lfsim/levels/0/bricks/zarr.json").write_text('{"zarr_format": 3,')
    rc, out, err = run_cli(["verify", store_path], capsys)
    one_line_error(rc, err, "levels/0/bricks/zarr.json")
    assert "lfsim/levels/0/bricks: not read (its zarr.json is damaged)" in out


def test_unexpected_chunk_file_is_reported(copy):
    store_path = copy()
    junk = store_path / "lfsim/levels/0/flags/c/0/0/7"
    junk.write_bytes(b"x")
    with pytest.raises(LfsimError, match="unexpected file in a chunk folder"):
        BrickStore(store_path).index
    report = BrickStore(store_path).verify(raise_on_problem=False)
    assert any("unexpected file" in p for p in report.problems)


def test_corrupt_zarr_input_prints_one_line(tmp_path, capsys):
    """zarr-python's pending asyncio tasks stay quiet after the one-line error."""
    import subprocess
    import sys

    import zarr

    src = tmp_path / "in.zarr"
    a = zarr.create_array(src, shape=(32, 32, 32), chunks=(8, 8, 8), dtype="uint8")
    a[:] = np.arange(32 ** 3, dtype=np.uint32).reshape(32, 32, 32) % 251
    (src / "c/0/0/0").write_bytes(b"garbage" * 3)
    r = subprocess.run([sys.executable, "-m", "lfsim.cli", "preprocess", str(src), "-o",
                        str(tmp_path / "o.lfs"), "--brick", "8"], capture_output=True, text=True,
                       env={**os.environ, "LFSIM_BACKEND": "llvm"}, timeout=120)
    one_line_error(r.returncode, r.stderr, "in.zarr")

