"""The preprocessor and store on real volumes: exact answers, crash safety, integrity, interop."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr

from lfsim.errors import LfsimError
from lfsim.store.bricking import CONSTANT, EMPTY, STORED, downsample2
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import ArraySource, NpySource


@pytest.fixture(scope="module")
def headsq_store(volumes_dir, tmp_path_factory):
    """headsq: int16, range 0..3926 (lossy 8-bit), anisotropic spacing, non-power-of-two shape."""
    src = NpySource(volumes_dir / "headsq" / "headsq.npy", spacing=(3.2, 3.2, 1.5))
    out = tmp_path_factory.mktemp("st") / "headsq.lfs"
    preprocess(src, out, BuildParams(brick=16, empty_below=200.0))
    return src, BrickStore(out)


@pytest.fixture(scope="module")
def embryo_store(volumes_dir, tmp_path_factory):
    """embryo: uint8 256³, mostly empty background."""
    src = NpySource(volumes_dir / "embryo" / "embryo.npy")
    out = tmp_path_factory.mktemp("st") / "embryo.lfs"
    preprocess(src, out, BuildParams(brick=32, empty_below=12.0))
    return src, BrickStore(out)


def _pyramid(volume: np.ndarray, levels: int) -> list[np.ndarray]:
    """Slow, obvious reference pyramid: 2× box filter with edge replication, rounded to ints."""
    out = [volume]
    for _ in range(levels - 1):
        v = out[-1].astype(np.float64)
        v = np.pad(v, [(0, n % 2) for n in v.shape], mode="edge")
        d = sum(v[i::2, j::2, k::2] for i in (0, 1) for j in (0, 1) for k in (0, 1)) / 8
        out.append(np.rint(d).astype(volume.dtype) if volume.dtype.kind in "iu" else d.astype(volume.dtype))
    return out


def test_lossless_pyramid_matches_reference(headsq_store):
    src, store = headsq_store
    ref = _pyramid(src.read(slice(None), slice(None), slice(None)), store.layout.levels)
    for level in range(store.layout.levels):
        np.testing.assert_array_equal(store.read_level(level), ref[level], err_msg=f"level {level}")


def test_uint8_bricks_reassemble_the_level_exactly(embryo_store):
    src, store = embryo_store
    full = np.asarray(src.read(slice(None), slice(None), slice(None)))
    assembled = store.assemble_level(0)
    kept = ~np.isnan(assembled)
    np.testing.assert_array_equal(assembled[kept], full[kept])
    for level in (1, 2):
        lossless = store.read_level(level).astype(np.float32)
        a = store.assemble_level(level)
        np.testing.assert_array_equal(a[~np.isnan(a)], lossless[~np.isnan(a)])


def _brick_steps(level: np.ndarray, B: int, a: int, P: int, grid) -> np.ndarray:
    """The SPEC §5 step of each brick, from the lossless level (not from the store): the span of
    the brick's window (interior + apron, edge-clamped) over 255, or 1 for an integer span ≤ 255."""
    lvl = level.astype(np.float64)
    full = np.pad(lvl, [(a, g * B - n + a) for g, n in zip(grid, lvl.shape)], mode="edge")
    steps = np.empty(grid)
    for z, y, x in np.ndindex(*grid):
        w = full[z * B:z * B + P, y * B:y * B + P, x * B:x * B + P]
        span = w.max() - w.min()
        steps[z, y, x] = 1.0 if span <= 255 else span / 255
    return steps


def test_8bit_error_within_half_a_step(headsq_store):
    """|decoded − lossless| ≤ half of the step computed from the data (a store whose step were
    span/254 would exceed it by span/508 − span/510, ≈ 0.03 on headsq's wider bricks)."""
    src, store = headsq_store
    lay = store.layout
    B, a, P = lay.brick, lay.apron, lay.padded
    for level in range(lay.levels):
        lossless = store.read_level(level).astype(np.float64)
        a_lvl = store.assemble_level(level)
        step = _brick_steps(lossless, B, a, P, lay.grid(level))
        step = np.repeat(np.repeat(np.repeat(step, B, 0), B, 1), B, 2)
        step = step[tuple(slice(0, n) for n in a_lvl.shape)]
        kept = ~np.isnan(a_lvl)
        err = np.abs(a_lvl[kept] - lossless[kept])
        # float32 decoding of values ≤ 3926: a few ulps (2.4e-4 each)
        assert (err <= step[kept] / 2 + 1e-3).all(), f"level {level}: max excess " \
            f"{(err - step[kept] / 2).max():.4g}"
        assert err.max() > 0  # 16-bit range: the encoding is lossy here, so the test means something
    q = store.manifest["levels"][0]["quantization_error"]
    assert 0 < q["rms"] <= q["max_abs"] <= 3926 / 510 + 1e-3


def test_apron_equals_neighbour_interior(headsq_store):
    src, store = headsq_store
    lay, B, a, P = store.layout, store.layout.brick, store.layout.apron, store.layout.padded
    level = 0
    padded = np.pad(store.read_level(level).astype(np.float32), a, mode="edge")
    grid = lay.grid(level)
    idx = np.argwhere(store.index[level].flags == STORED)
    bricks = store.decode(level, idx, store.read_bricks(level, idx))
    # pad the level to whole bricks (edge-clamped), then every stored brick with its apron must equal
    # the window of the level around it, within half a quantisation step
    full = np.pad(padded, [(0, g * B - n + 0) for g, n in zip(grid, lay.level_shape(level))], mode="edge")
    for (z, y, x), b in zip(idx, bricks):
        window = full[z * B:z * B + P, y * B:y * B + P, x * B:x * B + P]
        step = store.index[level].scale[z, y, x]
        assert np.abs(b - window).max() <= step / 2 + 1e-3, (z, y, x)
    # and the apron of a brick holds the same codes-decoded values as its neighbour's interior
    z, y, x = idx[0]
    right = [i for i, t in enumerate(idx) if tuple(t) == (z, y, x + 1)]
    if right:
        mine, theirs = bricks[0], bricks[right[0]]
        s = store.index[level].scale
        tol = (s[z, y, x] + s[z, y, x + 1]) / 2 + 1e-3
        assert np.abs(mine[a:a + B, a:a + B, a + B:] - theirs[a:a + B, a:a + B, a:2 * a]).max() <= tol


def test_empty_filtering_keeps_every_brick_above_threshold(embryo_store):
    src, store = embryo_store
    lay, B, a = store.layout, store.layout.brick, store.layout.apron
    full = np.pad(np.asarray(src.read(slice(None), slice(None), slice(None))), a, mode="edge")
    flags = store.index[0].flags
    assert (flags == EMPTY).sum() > 0 and (flags == STORED).sum() > 0
    for z, y, x in np.ndindex(*flags.shape):
        window = full[z * B:z * B + B + 2 * a, y * B:y * B + B + 2 * a, x * B:x * B + B + 2 * a]
        assert (flags[z, y, x] == EMPTY) == (window.max() < 12.0), (z, y, x)


def test_summary_ranges_and_occupancy(embryo_store):
    src, store = embryo_store
    lay, B, a = store.layout, store.layout.brick, store.layout.apron
    full = np.pad(np.asarray(src.read(slice(None), slice(None), slice(None))), a, mode="edge")
    g0, g1 = store.value_range
    lv = store.index[0]
    for z, y, x in [(3, 3, 3), (0, 0, 0), (4, 5, 2)]:
        w = full[z * B:z * B + B + 2 * a, y * B:y * B + B + 2 * a, x * B:x * B + B + 2 * a]
        assert lv.vmin[z, y, x] == w.min() and lv.vmax[z, y, x] == w.max()
        bins = np.clip(((w - g0) * 64 / (g1 - g0)).astype(int), 0, 63)
        expect = np.bitwise_or.reduce(np.left_shift(np.uint64(1), np.unique(bins).astype(np.uint64)))
        assert lv.occupancy[z, y, x] == expect


def test_constant_bricks_are_not_divided_by(tmp_path):
    vol = np.zeros((40, 40, 40), np.uint16)
    vol[:, :, 20:] = 700                          # two constant halves, one step between
    store_path = tmp_path / "c.lfs"
    preprocess(ArraySource(vol, name="steps"), store_path, BuildParams(brick=8))
    store = BrickStore(store_path)
    flags = store.index[0].flags
    assert (flags == CONSTANT).sum() > 0 and np.isfinite(store.index[0].scale).all()
    np.testing.assert_array_equal(store.assemble_level(0), vol.astype(np.float32))


def test_zarr_python_reads_the_pyramid(embryo_store):
    src, store = embryo_store
    group = zarr.open_group(store.path, mode="r")
    ms = group.attrs["ome"]["multiscales"][0]
    assert group.attrs["ome"]["version"] == "0.5"
    assert [d["path"] for d in ms["datasets"]] == [str(i) for i in range(store.layout.levels)]
    np.testing.assert_array_equal(group["0"][:], src.read(slice(None), slice(None), slice(None)))
    np.testing.assert_array_equal(group["2"][:], store.read_level(2))
    bricks = group["lfsim/levels/1/bricks"]
    P = store.layout.padded
    np.testing.assert_array_equal(bricks[P:2 * P, P:2 * P, 0:P], store.read_bricks(1, [(1, 1, 0)])[0])


def test_flipped_byte_is_detected(volumes_dir, tmp_path):
    src = NpySource(volumes_dir / "neghip" / "neghip.npy")
    out = tmp_path / "n.lfs"
    preprocess(src, out, BuildParams(brick=16))
    shard = max((out / "lfsim" / "levels" / "0" / "bricks" / "c").rglob("*"),
                key=lambda p: p.stat().st_size if p.is_file() else 0)
    data = bytearray(shard.read_bytes())
    data[len(data) // 3] ^= 0x5A
    shard.write_bytes(bytes(data))
    with pytest.raises(LfsimError, match=r"corrupt .* level 0 brick"):
        BrickStore(out).verify()


def test_incomplete_store_is_refused(volumes_dir, tmp_path):
    src = NpySource(volumes_dir / "neghip" / "neghip.npy")
    out = tmp_path / "n.lfs"
    preprocess(src, out, BuildParams(brick=16))
    doc = json.loads((out / "lfsim" / "zarr.json").read_text())   # as before its last write
    lf = doc["attributes"]["lfsim"]
    lf["build"] = {k: v for k, v in lf.pop("manifest").items() if k in ("format", "source")}
    (out / "lfsim" / "zarr.json").write_text(json.dumps(doc))
    with pytest.raises(LfsimError, match="incomplete.*--resume"):
        BrickStore(out)


def test_sigkill_then_resume_gives_the_same_store(volumes_dir, tmp_path):
    npy = volumes_dir / "mni152_2009a_t1" / "mni152_2009a_t1.npy"
    ref = tmp_path / "ref.lfs"
    preprocess(NpySource(npy), ref, BuildParams(brick=8, empty_below=5.0))
    killed = tmp_path / "killed.lfs"
    cmd = [sys.executable, "-m", "lfsim.cli", "preprocess", str(npy), "-o", str(killed),
           "--brick", "8", "--empty-below", "5", "--workers", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    progress = killed / "lfsim" / "progress"
    deadline = time.time() + 60
    while time.time() < deadline and len(list(progress.glob("*.npz")) if progress.exists() else []) < 5:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "build finished before it could be killed"
    with pytest.raises(LfsimError, match="incomplete"):
        BrickStore(killed)
    rc = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert rc.returncode == 0, rc.stderr
    a, b = BrickStore(ref), BrickStore(killed)
    assert a.manifest["content_digest"] == b.manifest["content_digest"]
    assert a.content_digest() == b.content_digest() == a.manifest["content_digest"]


@pytest.mark.parametrize("resume, force, exists, match", [
    (False, False, True, "already exists.*--resume.*--force"),
    (True, False, False, "nothing to resume"),
    (True, True, True, "exclude each other"),
])
def test_existing_output_rules(tmp_path, resume, force, exists, match):
    out = tmp_path / "s.lfs"
    vol = np.arange(8 ** 3, dtype=np.uint8).reshape(8, 8, 8)
    if exists:
        preprocess(ArraySource(vol), out, BuildParams(brick=4))
    before = sorted(p.name for p in tmp_path.rglob("*"))
    with pytest.raises(LfsimError, match=match):
        preprocess(ArraySource(vol), out, BuildParams(brick=4), resume=resume, force=force)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_force_refuses_to_delete_a_foreign_directory(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(LfsimError, match="not an lfsim store"):
        preprocess(ArraySource(np.zeros((4, 4, 4), np.uint8)), tmp_path / "mine", force=True)
    assert (tmp_path / "mine" / "thesis.tex").exists()


@pytest.mark.parametrize("brick", [3, 12, 0, 33])
def test_brick_size_must_be_a_power_of_two(tmp_path, brick):
    with pytest.raises(LfsimError, match="power of two"):
        preprocess(ArraySource(np.zeros((8, 8, 8), np.uint8)), tmp_path / "s", BuildParams(brick=brick))
    assert not (tmp_path / "s").exists()


def test_nan_is_rejected_with_count_and_first_voxel(tmp_path):
    vol = np.ones((10, 10, 10), np.float32)
    vol[3, 4, 5] = np.nan
    vol[7, 0, 0] = np.inf
    with pytest.raises(LfsimError, match=r"2 NaN/Inf voxels, the first at \(z, y, x\) = \(3, 4, 5\)"):
        preprocess(ArraySource(vol), tmp_path / "s", BuildParams(brick=4))
    assert not (tmp_path / "s").exists()


def test_downsample2_is_the_box_filter():
    rng = np.random.default_rng(1)
    v = rng.random((5, 6, 7)).astype(np.float32)
    d = downsample2(v)
    assert d.shape == (3, 3, 4)
    assert np.isclose(d[0, 0, 0], v[:2, :2, :2].mean())
    assert np.isclose(d[2, 2, 3], v[4, 4:6, 6].mean())   # odd edges replicate


def test_process_workers_build_the_same_store(volumes_dir, tmp_path):
    """Worker processes (for many-core hosts) get the source by reopening it, not by copy."""
    import pickle

    src = NpySource(volumes_dir / "ironprot" / "ironprot.npy")
    assert len(pickle.dumps(src)) < 2000                        # the memory map is not copied
    a, b = tmp_path / "threads.lfs", tmp_path / "processes.lfs"
    preprocess(src, a, BuildParams(brick=8, empty_below=5.0, workers=2, parallel="threads"))
    preprocess(src, b, BuildParams(brick=8, empty_below=5.0, workers=2, parallel="processes"))
    assert BrickStore(a).content_digest() == BrickStore(b).content_digest()
    assert BrickStore(b).manifest["content_digest"] == BrickStore(a).manifest["content_digest"]
