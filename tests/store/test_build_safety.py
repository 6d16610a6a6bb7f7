"""Writers that cannot destroy each other or the old store (issue 11): output apart from inputs,
one writer per output, --force swaps at the end, resume checks the source and works after a kill
at any point, full disk and oversized bricks are one-line errors, workers die with their parent."""

from __future__ import annotations

import errno
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lfsim._atomic import OutputLock
from lfsim.errors import LfsimError
from lfsim.store import build as build_mod
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import ArraySource, NpySource, RawSource

PARAMS = BuildParams(brick=8, workers=1)


def _vol(seed=0, shape=(20, 24, 28)):
    return np.random.default_rng(seed).integers(0, 200, shape, dtype=np.uint8)


@pytest.fixture
def npy(tmp_path):
    path = tmp_path / "S.npy"
    np.save(path, _vol())
    return path


def _digest(out) -> str:
    store = BrickStore(out)
    assert store.content_digest() == store.manifest["content_digest"]
    return store.manifest["content_digest"]


def _names(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


class _Stop(KeyboardInterrupt):
    """Stands in for a kill: preprocess keeps the progress of a new store on KeyboardInterrupt."""


def _interrupt_after(monkeypatch, n: int, then=None):
    """Make the builder stop (as if killed) after ``n`` work units; ``then()`` runs at that point."""
    done, real = [0], build_mod._Builder.unit

    def unit(self, level, unit):
        if done[0] == n:
            if then is not None:
                then(self)
            raise _Stop
        real(self, level, unit)
        done[0] += 1
    monkeypatch.setattr(build_mod._Builder, "unit", unit)


# -- output apart from inputs ------------------------------------------------------------------
def test_output_equal_to_input_is_refused_and_the_input_kept(npy, tmp_path):
    before = npy.read_bytes()
    (tmp_path / "alias.npy").symlink_to(npy)
    for out in (npy, tmp_path / "alias.npy", tmp_path):
        with pytest.raises(LfsimError, match="the input"):
            preprocess(NpySource(npy), out, PARAMS, force=True)
    assert npy.read_bytes() == before
    assert _names(tmp_path) == ["S.npy", "alias.npy"]


def test_output_inside_a_folder_input_is_refused(tmp_path):
    import zarr

    z = zarr.create_array(str(tmp_path / "v.zarr"), shape=(8, 8, 8), dtype="uint8")
    z[:] = _vol(shape=(8, 8, 8))
    from lfsim.volume.zarr_source import ZarrSource

    with pytest.raises(LfsimError, match="lies inside the input"):
        preprocess(ZarrSource(tmp_path / "v.zarr"), tmp_path / "v.zarr" / "s.lfs", PARAMS)


# -- one writer ------------------------------------------------------------------------------
def test_second_writer_fails_at_once_naming_the_first(npy, tmp_path):
    out = tmp_path / "s.lfs"
    with OutputLock(out):
        t0 = time.perf_counter()
        with pytest.raises(LfsimError) as e:
            preprocess(NpySource(npy), out, PARAMS)
        assert time.perf_counter() - t0 < 2
    msg = str(e.value)
    assert "\n" not in msg and f"lfsim pid {os.getpid()}" in msg and "being written" in msg
    assert not out.exists()
    preprocess(NpySource(npy), out, PARAMS)  # the lock is gone with its holder
    assert _names(tmp_path) == ["S.npy", "s.lfs"]


_HELD_WRITER = """
import os, sys, time
from lfsim.store.build import BuildParams, preprocess
from lfsim.volume.raw import NpySource

class Held(NpySource):  # a slow reader: waits (60 s at most) until the test releases it
    def _read(self, *region):
        t0 = time.time()
        while not os.path.exists(sys.argv[3]) and time.time() - t0 < 60:
            time.sleep(0.01)
        return super()._read(*region)

preprocess(Held(sys.argv[1]), sys.argv[2], BuildParams(brick=8, workers=1))
"""


@pytest.mark.slow
def test_two_writer_processes(npy, tmp_path):
    out, release = tmp_path / "s.lfs", tmp_path / "release"
    first = subprocess.Popen([sys.executable, "-c", _HELD_WRITER, str(npy), str(out), str(release)],
                             stderr=subprocess.PIPE, text=True)
    lock = tmp_path / ".s.lfs.lock"
    deadline = time.time() + 60
    while not lock.exists() and time.time() < deadline:
        time.sleep(0.01)
    try:
        second = subprocess.run([sys.executable, "-m", "lfsim.cli", "preprocess", str(npy), "-o",
                                 str(out), "--brick", "8", "--force"], capture_output=True,
                                text=True, timeout=120)
    finally:
        release.touch()
    assert first.wait(timeout=120) == 0, first.stderr.read()
    assert second.returncode == 2
    err = second.stderr.strip()
    assert "\n" not in err and f"lfsim pid {first.pid}" in err and "Traceback" not in err, err
    _digest(out)


# -- --force keeps the old store until the new one is complete --------------------------------
def test_force_keeps_the_old_store_readable_and_intact_on_failure(tmp_path, monkeypatch):
    raw = tmp_path / "S.raw"
    raw.write_bytes(_vol().tobytes())
    out = tmp_path / "s.lfs"
    preprocess(RawSource(raw, (20, 24, 28), "uint8"), out, PARAMS)
    old = _digest(out)
    seen = []

    def truncate_source(builder):
        seen.append(_digest(out))        # mid-build: the old store is still there and whole
        os.truncate(raw, 1000)
        builder.source.read(slice(0, 20), slice(0, 24), slice(0, 28))  # as the next unit would
    _interrupt_after(monkeypatch, 2, truncate_source)
    with pytest.raises(LfsimError, match="truncated"):
        preprocess(RawSource(raw, (20, 24, 28), "uint8"), out, PARAMS, force=True)
    assert seen == [old] and _digest(out) == old
    assert _names(tmp_path) == ["S.raw", "s.lfs"]  # no temporary build, no lock left


def test_force_replaces_in_one_swap(npy, tmp_path):
    out = tmp_path / "s.lfs"
    preprocess(ArraySource(_vol(1)), out, PARAMS)
    preprocess(NpySource(npy), out, PARAMS, force=True)
    _same_as_uninterrupted(npy, out, tmp_path)
    assert _names(tmp_path) == ["S.npy", "ref.lfs", "s.lfs"]


def test_force_through_a_symlink_is_refused(npy, tmp_path):
    real = tmp_path / "real.lfs"
    preprocess(NpySource(npy), real, PARAMS)
    (tmp_path / "link.lfs").symlink_to(real)
    with pytest.raises(LfsimError, match="symbolic link.*real path"):
        preprocess(NpySource(npy), tmp_path / "link.lfs", PARAMS, force=True)
    _digest(real)


def test_first_failure_stops_the_build(tmp_path, monkeypatch):
    """The queued units are dropped, not run to the end before the error is reported."""
    calls, real = [0], build_mod._Builder.unit

    def unit(self, level, u):
        calls[0] += 1
        if calls[0] == 2:
            raise LfsimError("unit failed")
        real(self, level, u)
    monkeypatch.setattr(build_mod._Builder, "unit", unit)
    src = ArraySource(_vol(shape=(130, 130, 130)))
    with pytest.raises(LfsimError, match="unit failed"):
        preprocess(src, tmp_path / "s.lfs", BuildParams(brick=8, workers=2))
    layout = build_mod.OctreeLayout(src.shape, 8, 2)
    total = sum(len(layout.units(lv)) for lv in range(layout.levels))
    # the workers had picked up a few more while the first unit's result was awaited
    assert total == 39 and calls[0] <= 8, (calls[0], total)
    assert not (tmp_path / "s.lfs").exists()


def test_source_changed_during_the_build_is_not_completed(npy, tmp_path, monkeypatch):
    out = tmp_path / "s.lfs"
    real = build_mod._Builder.run

    def run(self, progress):
        real(self, progress)
        os.utime(npy, ns=(5, 5))
    monkeypatch.setattr(build_mod._Builder, "run", run)
    with pytest.raises(LfsimError, match="changed during the build"):
        preprocess(NpySource(npy), out, PARAMS)
    assert not out.exists()


# -- resume ----------------------------------------------------------------------------------
def _interrupted_build(npy, out, monkeypatch, units: int = 2) -> None:
    with monkeypatch.context() as mp:
        _interrupt_after(mp, units)
        with pytest.raises(_Stop):
            preprocess(NpySource(npy), out, PARAMS)


def _same_as_uninterrupted(npy, out, tmp_path) -> None:
    ref = tmp_path / "ref.lfs"
    preprocess(NpySource(npy), ref, PARAMS)
    assert _digest(out) == _digest(ref)


def test_resume_refuses_a_changed_source(npy, tmp_path, monkeypatch):
    out = tmp_path / "s.lfs"
    _interrupted_build(npy, out, monkeypatch)
    np.save(npy, _vol(seed=7))                      # same shape and dtype, other voxels
    with pytest.raises(LfsimError) as e:
        preprocess(NpySource(npy), out, PARAMS, resume=True)
    assert "not the one the build started from" in str(e.value) and "--force" in str(e.value)
    np.save(npy, _vol())                            # the original data again: resumable
    preprocess(NpySource(npy), out, PARAMS, resume=True)
    _same_as_uninterrupted(npy, out, tmp_path)


def test_kill_while_metadata_is_written_leaves_nothing_to_trip_on(npy, tmp_path, monkeypatch):
    out = tmp_path / "s.lfs"
    calls, real = [0], build_mod.fmt.write_json_atomic

    def write(path, obj):
        calls[0] += 1
        if calls[0] == 4:
            raise _Stop
        real(path, obj)
    with monkeypatch.context() as mp:
        mp.setattr(build_mod.fmt, "write_json_atomic", write)
        with pytest.raises(_Stop):
            preprocess(NpySource(npy), out, PARAMS)
    assert not out.exists()                          # the store never became visible half-made
    with pytest.raises(LfsimError, match="nothing to resume"):
        preprocess(NpySource(npy), out, PARAMS, resume=True)
    # a SIGKILL leaves the temporary skeleton behind: the next writer removes it
    (tmp_path / ".s.lfs.12345.abcd1234.build" / "lfsim").mkdir(parents=True)
    preprocess(NpySource(npy), out, PARAMS)
    assert _names(tmp_path) == ["S.npy", "s.lfs"]


def test_resume_rewrites_missing_metadata(npy, tmp_path, monkeypatch):
    out = tmp_path / "s.lfs"
    _interrupted_build(npy, out, monkeypatch)
    (out / "lfsim" / "levels" / "1" / "bricks" / "zarr.json").unlink()
    preprocess(NpySource(npy), out, PARAMS, resume=True)
    _same_as_uninterrupted(npy, out, tmp_path)


def test_resume_of_a_store_killed_after_its_manifest_only_tidies_up(npy, tmp_path):
    out = tmp_path / "s.lfs"
    manifest = preprocess(NpySource(npy), out, PARAMS)
    (out / "lfsim" / "progress").mkdir()                # the kill came before the clean-up
    (out / "lfsim" / "progress" / "0_0_0_0.npz").write_bytes(b"left over")
    again = preprocess(NpySource(npy), out, PARAMS, resume=True)
    assert again["content_digest"] == manifest["content_digest"] == _digest(out)
    assert not (out / "lfsim" / "progress").exists()
    np.save(npy, _vol(seed=3))
    with pytest.raises(LfsimError, match="not the one the build started from"):
        preprocess(NpySource(npy), out, PARAMS, resume=True)


# -- full disk -------------------------------------------------------------------------------
def test_full_disk_is_one_error_naming_the_space(npy, tmp_path, monkeypatch):
    out = tmp_path / "s.lfs"

    def unit(self, level, unit):
        raise ValueError('RESOURCE_EXHAUSTED: Error writing local file "x": No space left on '
                         "device [os_error_code='28']")
    monkeypatch.setattr(build_mod._Builder, "unit", unit)
    with pytest.raises(LfsimError) as e:
        preprocess(NpySource(npy), out, PARAMS)
    msg = str(e.value)
    assert "\n" not in msg and str(out) in msg and "disk full" in msg and "needs up to" in msg
    assert not out.exists()


def test_full_disk_in_a_progress_file(npy, tmp_path, monkeypatch):
    def write_bytes(self, data):
        raise OSError(errno.ENOSPC, "No space left on device", str(self))
    monkeypatch.setattr(build_mod.Path, "write_bytes", write_bytes)
    with pytest.raises(LfsimError, match="disk full"):
        preprocess(NpySource(npy), tmp_path / "s.lfs", PARAMS)


def test_full_disk_for_real(volumes_dir, tiny_fs):
    """A 256 kB tmpfs (root only; skipped elsewhere, the monkeypatched tests above still run)."""
    mnt = tiny_fs("256k")
    src = NpySource(volumes_dir / "headsq" / "headsq.npy")   # 12 MB of int16: cannot fit
    out = mnt / "s.lfs"
    with pytest.raises(LfsimError) as e:
        preprocess(src, out, BuildParams(brick=16, workers=1))
    assert "disk full" in str(e.value) and str(out) in str(e.value) and "\n" not in str(e.value)
    time.sleep(0.3)  # no write still in flight may land after the clean-up
    assert os.listdir(mnt) == []


# -- brick size and memory -------------------------------------------------------------------
@pytest.mark.parametrize("brick", [256, 1024, 2 ** 40])
def test_brick_larger_than_the_volume_is_refused(tmp_path, brick):
    t0 = time.perf_counter()
    with pytest.raises(LfsimError) as e:
        preprocess(ArraySource(np.zeros((66, 66, 66), np.uint8)), tmp_path / "s.lfs",
                   BuildParams(brick=brick))
    assert time.perf_counter() - t0 < 1
    assert "larger than the volume" in str(e.value) and "--brick" in str(e.value)
    assert not (tmp_path / "s.lfs").exists()


def test_memory_estimate_refuses_before_starting(tmp_path, monkeypatch):
    monkeypatch.setattr(build_mod, "_available_memory", lambda: 1 << 20)
    with pytest.raises(LfsimError, match="GiB is available"):
        preprocess(ArraySource(_vol()), tmp_path / "s.lfs", BuildParams(brick=8, workers=4))


# -- workers die with their parent -----------------------------------------------------------
_PARENT = """
import sys
from lfsim.store.build import BuildParams, preprocess
from lfsim.volume.raw import NpySource
preprocess(NpySource(sys.argv[1]), sys.argv[2], BuildParams(brick=8, workers=2, parallel='processes'))
"""


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, IndexError, ValueError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.slow
def test_workers_exit_when_the_parent_is_killed(volumes_dir, tmp_path):
    npy = volumes_dir / "mni152_2009a_t1" / "mni152_2009a_t1.npy"
    parent = subprocess.Popen([sys.executable, "-c", _PARENT, str(npy), str(tmp_path / "s.lfs")])
    progress = tmp_path / "s.lfs" / "lfsim" / "progress"
    deadline = time.time() + 120
    while time.time() < deadline and not (progress.exists() and any(progress.glob("*.npz"))):
        time.sleep(0.05)
    workers = [c for c in _children(parent.pid) if _alive(c)]
    assert len(workers) >= 2, "the worker processes did not start"
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    deadline = time.time() + 5
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.05)
    left = [w for w in workers if _alive(w)]
    for w in left:  # don't leave them running if the test fails
        os.kill(w, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent"
