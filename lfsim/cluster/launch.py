"""``lfsim cluster lightfield --ranks N``: start the MPI job and supervise it.

Under plain ``mpiexec`` the front end's report of a dead rank races Hydra, which ends ``mpiexec``
(and its forwarding of the ranks' stderr) as soon as a rank dies. Launched with ``--ranks N``,
lfsim runs ``mpiexec -disable-auto-cleanup -n N+1`` itself and passes the job a status file
(``LFSIM_CLUSTER_STATUS``): the front end records there the ranks' PIDs, the frame in flight and
its one-line error (:class:`~.front.Front`). The supervisor watches those PIDs while the job
runs (MPICH aborts the other ranks within milliseconds of hearing of a dead peer, so the front
end often cannot speak): when the job fails it prints the front end's error if that did not get
through, or names the rank(s) it saw gone first and the frame in flight, makes sure no rank is
left running (SIGKILL after ``GRACE_S``), and exits non-zero.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from ..errors import LfsimError
from .front import _gone

POLL_S = 0.002         # how often the ranks' PIDs are checked (s)
GRACE_S = 3.0           # how long ranks may outlive a failed mpiexec before they are killed (s)


def mpiexec() -> str:
    """The ``mpiexec`` beside this Python (the mpich wheel's), else the one on ``PATH``."""
    found = shutil.which("mpiexec", path=str(Path(sys.executable).parent)) or shutil.which("mpiexec")
    if found is None:
        raise LfsimError("no mpiexec found; install one with 'pip install mpich mpi4py'")
    return found


def read_status(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def supervise(argv: list[str], ranks: int) -> int:
    """Run ``lfsim <argv>`` as ``ranks`` render ranks + a front end; returns the exit status."""
    if ranks < 1:
        raise LfsimError(f"--ranks {ranks} must be >= 1 (render ranks besides the front end)")
    with tempfile.TemporaryDirectory(prefix="lfsim-cluster-") as tmp:
        status = Path(tmp) / "status.json"
        env = {**os.environ, "LFSIM_CLUSTER_STATUS": str(status)}
        cmd = [mpiexec(), "-disable-auto-cleanup", "-n", str(ranks + 1), sys.executable, "-m",
               "lfsim.cli", *argv]
        job = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
        said: list[str] = []
        forward = threading.Thread(target=_forward, args=(job.stderr, sys.stderr, said),
                                   daemon=True)
        forward.start()
        first_gone = _watch(job, status)
        forward.join(timeout=GRACE_S)
        rc = job.returncode
        if rc == 0:
            return 0
        record = read_status(status)
        error = record.get("error")
        if first_gone and not (error and "render rank(s) [" in error):
            frame = record.get("frame", -1)                 # seen here; the front end could not
            error = (f"render rank(s) {first_gone} died during "
                     f"{'start' if frame < 0 else f'frame {frame}'}")
        if error and not any(error in line for line in said):
            print(f"lfsim: error: {error}", file=sys.stderr, flush=True)
        _reap(read_status(status).get("pids", {}))
        return rc if rc > 0 else 1


def _forward(src, dst, said: list) -> None:
    for line in src:                                        # the job's output, as it comes
        dst.write(line)
        dst.flush()
        said.append(line)


def _watch(job, status: Path) -> list[int]:
    """Wait for the job; return the render ranks first seen gone (their PIDs from the status
    file, checked every ``POLL_S``) while it still ran, or ``[]``. MPICH aborts the other ranks
    within milliseconds of a peer's death, so two may be seen gone in the same poll."""
    first: list[int] = []
    pids: dict = {}
    while job.poll() is None:
        if not pids:
            pids = {int(r): int(p) for r, p in read_status(status).get("pids", {}).items()}
        elif not first:
            first = sorted(r for r, p in pids.items() if _gone(p))
        time.sleep(POLL_S)
    return first


def _reap(pids: dict) -> None:
    """SIGKILL any rank still alive ``GRACE_S`` after the job ended (nobody is left hanging)."""
    deadline = time.monotonic() + GRACE_S
    alive = [int(p) for p in pids.values()]
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if not _gone(p)]
        time.sleep(0.05)
    for p in alive:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
