"""Safe writing of final outputs: atomic replacement, full-disk errors, output locks, overlaps.

Every final output of lfsim (images, EXR light fields, stores) is written through this module:

* :func:`atomic_write` runs a writer on a temporary name beside the target and renames it onto the
  target, so a reader sees the old file or the whole new one, never a part; a failed write removes
  the temporary file, and a full disk becomes one :class:`LfsimError` naming the path, the space
  needed and the space free;
* :class:`OutputLock` is an exclusive ``fcntl`` lock on a small file beside an output, held for a
  whole build, so a second writer fails at once and names the first;
* :func:`check_apart` refuses an output that is, contains or lies inside one of the inputs
  (symlinks resolved, hard links compared by inode);
* :func:`exchange` swaps two directories in one step (``renameat2(RENAME_EXCHANGE)``), so a rebuilt
  store replaces the old one without a moment where neither exists.
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import secrets
import shutil
import time
from pathlib import Path

from .errors import LfsimError

_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)
_SPACE_WORDS = ("no space left", "disk quota", "file too large", "os_error_code='28'")


# -- full disk -------------------------------------------------------------------------------
def is_space_error(exc: BaseException) -> bool:
    """True if ``exc`` says the file system is full (OSError errno, or a library's message)."""
    if isinstance(exc, OSError) and exc.errno in _SPACE_ERRNOS:
        return True
    text = str(exc).lower()
    return any(w in text for w in _SPACE_WORDS)


def disk_full_error(path, need_bytes: int | None = None) -> LfsimError:
    """The one-line error for a full disk while writing ``path``."""
    path = Path(path)
    folder = next((p for p in (path, *path.parents) if p.exists()), Path("."))
    free = shutil.disk_usage(folder).free
    need = f"needs up to {_mb(need_bytes)}, " if need_bytes else ""
    return LfsimError(f"{path}: disk full while writing ({need}{_mb(free)} free on {folder}); "
                      "free some space or write elsewhere")


def check_space(path, need_bytes: int) -> None:
    """Refuse before starting if the file system of ``path`` has less than ``need_bytes`` free."""
    folder = next((p for p in (Path(path), *Path(path).parents) if p.exists()), Path("."))
    if shutil.disk_usage(folder).free < need_bytes:
        raise disk_full_error(path, need_bytes)


def _mb(n: int) -> str:
    return f"{n / 2**20:.1f} MB"


def temp_sibling(path: Path, tag: str = "tmp") -> Path:
    """A fresh hidden name in ``path``'s folder (same file system, so a rename is atomic)."""
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.{tag}")


def atomic_write(path, write, *, need_bytes: int | None = None) -> Path:
    """Run ``write(tmp)`` on a temporary file beside ``path``, fsync it, rename it onto ``path``.

    ``need_bytes`` is an upper bound of the file's size (e.g. uncompressed pixels): it is named in
    the full-disk error. Any failure removes the temporary file; a full disk raises
    :class:`LfsimError`, other errors propagate as they are.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise LfsimError(f"folder {path.parent} does not exist; create it first")
    if path.is_dir():
        raise LfsimError(f"{path} is a folder; give a file name")
    tmp = temp_sibling(path)  # a fresh name (not mkstemp) so the file gets the usual permissions
    try:
        write(tmp)
        with open(tmp, "rb+") as f:  # the data is on disk before the name points at it
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, Exception) and is_space_error(e):
            raise disk_full_error(path, need_bytes) from None
        raise
    return path


# -- one writer per output -------------------------------------------------------------------
class OutputLock:
    """Exclusive lock on ``.NAME.lock`` beside ``out``, held while the ``with`` block runs.

    The lock file holds the owner's pid and start time, which a refused writer quotes. It is
    removed on release; a writer that locked a file already unlinked by the previous owner sees
    the inode change and locks the new file instead.
    """

    def __init__(self, out):
        self.out = Path(out)
        self.path = self.out.with_name(f".{self.out.name}.lock")
        self._fd: int | None = None

    def __enter__(self) -> "OutputLock":
        if not self.out.parent.is_dir():
            raise LfsimError(f"folder {self.out.parent} does not exist; create it first")
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                owner = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
                os.close(fd)
                raise LfsimError(f"{self.out} is being written by {owner}; wait for it to finish "
                                 "or stop it (one writer per output)") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the previous owner removed the file between our open and lock
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"lfsim pid {os.getpid()} (since {time.strftime('%H:%M:%S')})".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # while still locked: nobody can hold this inode
            os.close(self._fd)
            self._fd = None


# -- outputs apart from inputs ---------------------------------------------------------------
def check_apart(out, inputs, what: str = "output") -> None:
    """Refuse an ``out`` that is, contains or lies inside one of ``inputs`` (paths)."""
    o = Path(out).resolve()
    for inp in inputs:
        i = Path(inp).resolve()
        same = o == i or (o.exists() and i.exists() and os.path.samefile(o, i))
        if same or i in o.parents or o in i.parents:
            rel = "is" if same else ("lies inside" if i in o.parents else "contains")
            raise LfsimError(f"{what} {out} {rel} the input {inp}; write somewhere else")


# -- swapping directories --------------------------------------------------------------------
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def exchange(a: Path, b: Path) -> None:
    """Swap the names ``a`` and ``b`` (both exist, same file system) in one atomic step.

    Uses Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere falls back to two renames, which leave
    ``b`` missing for an instant (never both gone: ``b`` is moved aside first).
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        fn = None
    if fn is not None:
        if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
            return
        err = ctypes.get_errno()
        if err not in (errno.EINVAL, errno.ENOSYS, errno.EPERM):  # unsupported: fall back
            raise OSError(err, os.strerror(err), str(b))
    aside = temp_sibling(b, "old")
    os.rename(b, aside)
    os.rename(a, b)
    os.rename(aside, a)
