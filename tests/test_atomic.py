"""lfsim._atomic: the directory swap (both paths), the output lock, the space check."""

from __future__ import annotations

import os

import pytest

from lfsim import _atomic
from lfsim.errors import LfsimError


def _pair(tmp_path):
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / "n").write_text("new")
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "o").write_text("old")
    return tmp_path / "new", tmp_path / "out"


def test_exchange_swaps_two_folders(tmp_path):
    new, out = _pair(tmp_path)
    _atomic.exchange(new, out)
    assert os.listdir(out) == ["n"] and os.listdir(new) == ["o"]


def test_exchange_without_renameat2(tmp_path, monkeypatch):
    def no_libc(*args, **kwargs):
        raise OSError("no libc")
    monkeypatch.setattr(_atomic.ctypes, "CDLL", no_libc)
    new, out = _pair(tmp_path)
    _atomic.exchange(new, out)
    assert os.listdir(out) == ["n"] and os.listdir(new) == ["o"]
    assert sorted(os.listdir(tmp_path)) == ["new", "out"]


def test_lock_is_exclusive_and_removed(tmp_path):
    out = tmp_path / "s.lfs"
    with _atomic.OutputLock(out) as lock:
        assert lock.path.read_text().startswith(f"lfsim pid {os.getpid()}")
        with pytest.raises(LfsimError, match=f"being written by lfsim pid {os.getpid()}"):
            with _atomic.OutputLock(out):
                pass
    assert os.listdir(tmp_path) == []
    with _atomic.OutputLock(out):                      # free again
        pass


def test_lock_needs_the_folder(tmp_path):
    with pytest.raises(LfsimError, match="does not exist"):
        with _atomic.OutputLock(tmp_path / "missing" / "s.lfs"):
            pass


def test_check_space(tmp_path):
    _atomic.check_space(tmp_path / "f", 1)
    with pytest.raises(LfsimError, match="disk full.*needs up to"):
        _atomic.check_space(tmp_path / "f", 1 << 60)


def test_space_errors_are_recognised():
    import errno

    assert _atomic.is_space_error(OSError(errno.ENOSPC, "No space left on device"))
    assert _atomic.is_space_error(RuntimeError("Failed to write: No space left on device."))
    assert not _atomic.is_space_error(OSError(errno.EACCES, "Permission denied"))
    assert not _atomic.is_space_error(ValueError("RESOURCE_EXHAUSTED: out of memory"))
