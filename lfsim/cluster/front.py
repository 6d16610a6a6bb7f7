"""The front end (rank 0): owns the scene, sends each node its frame state, gathers images and
stats with a deadline, and notices a dead node instead of hanging in a collective.

Gathering polls ``comm.improbe`` per pending node (non-blocking), so the front end is never
blocked inside MPI. A node that dies is noticed two ways, whichever is first:

* MPICH's ``mpiexec -disable-auto-cleanup`` sends the surviving ranks ``SIGUSR1`` when a rank
  dies; the handler names the pending ranks of the current frame (those confirmed gone first).
  Without that flag Hydra kills every rank at once (its own ``BAD TERMINATION`` message names
  the PID); nothing hangs and no partial EXR is written, but the front end cannot speak.
* polling: every ``LIVENESS_S`` the pending nodes on this host are checked in ``/proc``
  (a process gone or a zombie); nodes elsewhere are covered by the frame deadline.

Every failure raises :class:`ClusterError`; the command prints it and calls ``Abort``, which
ends every rank (no rank is left waiting), before anything is written.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
import time

import numpy as np

from ..errors import LfsimError
from .protocol import TO_FRONT, TO_NODE, Failure, FrameState, Hello, NodeStats, Result

LIVENESS_S = 0.02       # how often pending nodes on this host are checked (s)
CONFIRM_S = 0.5        # how long a death signal waits to see which pending node is gone (s)
POLL_S = 0.002          # sleep between polls of the pending messages (s)


_STATUS: dict = {}


def note_status(**fields) -> None:
    """Merge ``fields`` into the job's status file (``LFSIM_CLUSTER_STATUS``, set by the
    supervising launcher :mod:`.launch`; nothing without it), written whole (temp + rename)."""
    path = os.environ.get("LFSIM_CLUSTER_STATUS")
    if not path:
        return
    _STATUS.update(fields)
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "w") as f:
        json.dump(_STATUS, f)
    os.replace(tmp, path)


class ClusterError(LfsimError):
    """A node failed or was refused; ``status`` is the exit status the front end aborts with."""

    def __init__(self, message: str, status: int = 1):
        super().__init__(message)
        self.status = status


def _gone(pid: int) -> bool:
    """Whether process ``pid`` on this host has exited (absent or a zombie)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in "ZXx"
    except OSError:
        return True


class Front:
    """Rank 0's side of the protocol. ``timeout`` : seconds a frame (or the start) may take
    before the pending nodes are declared hung."""

    def __init__(self, comm, timeout: float = 600.0):
        self.comm, self.timeout = comm, float(timeout)
        self.nodes = list(range(1, comm.Get_size()))
        self.hello: dict[int, Hello] = {}
        self.frame, self.pending = -1, []
        self.host = socket.gethostname()

    # -- start -----------------------------------------------------------------------------
    def start(self, setup, digest: str) -> dict[int, Hello]:
        """Send the set-up; refuse (before the first frame) a node that could not open the store
        or whose store's content digest differs from ``digest`` (the front end's)."""
        watch_rank_deaths(self._on_rank_death)
        for r in self.nodes:
            self.comm.send(setup, dest=r, tag=TO_NODE)
        self.hello = self._gather(self.nodes, "start")
        note_status(pids={r: h.pid for r, h in self.hello.items()})
        for r, h in sorted(self.hello.items()):
            if h.error:
                raise ClusterError(f"render rank {r} ({h.host}) cannot open the store {h.store}: "
                                   f"{h.error}", 2)
            if h.digest != digest:
                raise ClusterError(f"render rank {r} ({h.host}) opened store {h.store} with content "
                                   f"digest {h.digest[:12]}…, not the front end's {digest[:12]}…; "
                                   "give every node the same store", 2)
        return self.hello

    # -- frames ----------------------------------------------------------------------------
    def render(self, frame: int, assignment, placement, max_frames: int = 0):
        """One frame: node ``i`` (rank ``i + 1``) renders ``assignment[i]``. Returns
        ``(images by view, [NodeStats], wall_ms)``; stats carry the nodes' idle time."""
        t0 = time.perf_counter()
        self.frame = frame
        note_status(frame=frame)
        for r, views in zip(self.nodes, assignment):
            self.comm.send(FrameState(frame, tuple(views), placement, max_frames), dest=r,
                           tag=TO_NODE)
        results = self._gather(self.nodes, f"frame {frame}")
        wall = (time.perf_counter() - t0) * 1e3
        images, stats = {}, []
        for r in self.nodes:
            s: NodeStats = results[r].stats
            s.idle_ms = round(max(wall - s.busy_ms, 0.0), 3)
            images.update(zip(s.views, results[r].images))
            stats.append(s)
        return images, stats, wall

    def stop(self) -> None:
        for r in self.nodes:
            self.comm.send(FrameState(self.frame, stop=True), dest=r, tag=TO_NODE)

    # -- gathering -------------------------------------------------------------------------
    def _gather(self, ranks, what: str) -> dict:
        """One message from each of ``ranks`` (a :class:`Failure` raises), polled, with the
        deadline ``timeout`` and the liveness check."""
        got, self.pending = {}, list(ranks)
        deadline = time.monotonic() + self.timeout
        next_check = time.monotonic() + LIVENESS_S
        while self.pending:
            for r in list(self.pending):
                msg = self.comm.improbe(source=r, tag=TO_FRONT)
                if msg is None:
                    continue
                got[r] = m = msg.recv()
                self.pending.remove(r)
                if isinstance(m, Failure):
                    where = "before the first frame" if m.frame < 0 else f"in frame {m.frame}"
                    raise ClusterError(f"render rank {m.rank} failed {where}: {m.message}")
            now = time.monotonic()
            if self.pending and now >= next_check:
                self._check_alive(what)
                next_check = now + LIVENESS_S
            if self.pending and now > deadline:
                raise ClusterError(f"render rank(s) {self.pending} sent nothing for {what} within "
                                   f"{self.timeout:g} s (hung?); raise --rank-timeout if frames are "
                                   "this slow")
            if self.pending:
                time.sleep(POLL_S)
        return got

    def _dead(self) -> list[int]:
        return [r for r in self.pending
                if r in self.hello and self.hello[r].host == self.host and _gone(self.hello[r].pid)]

    def _check_alive(self, what: str) -> None:
        dead = self._dead()
        if dead:
            raise ClusterError(f"render rank(s) {dead} died during {what} "
                               f"(pid {', '.join(str(self.hello[r].pid) for r in dead)})")

    def _on_rank_death(self) -> None:
        """``SIGUSR1`` from Hydra: a rank died. Say which rank and frame now (from the watcher
        thread, whatever the main thread is doing), and exit (writing nothing)."""
        t_end = time.monotonic() + CONFIRM_S
        while not self._dead() and time.monotonic() < t_end:
            time.sleep(0.005)                               # a big process takes a while to exit
        dead = self._dead()
        what = "start" if self.frame < 0 else f"frame {self.frame}"
        message = (f"render rank(s) {dead} died during {what}" if dead else
                   f"a render rank died during {what} (one of {self.pending})")
        note_status(error=message)                          # first: stderr may not get through
        os.write(2, f"lfsim: error: {message}\n".encode())
        os._exit(1)


def block_rank_death_signal() -> None:
    """Block ``SIGUSR1`` in this thread (call before MPI starts its threads, so all inherit it):
    it is then taken only by :func:`watch_rank_deaths`'s thread, never by the default action
    (which would end the process at once, before the front end could speak)."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGUSR1})


def watch_rank_deaths(on_death) -> None:
    """A daemon thread that waits for ``SIGUSR1`` (Hydra's "a rank died") and calls
    ``on_death()``; a render node passes one that exits after a moment (its front end is
    reporting)."""
    def wait():
        signal.sigwait({signal.SIGUSR1})
        on_death()
    threading.Thread(target=wait, name="lfsim-rank-death", daemon=True).start()


def node_on_death() -> None:
    """A render node's answer to a dead peer: give the front end a second to report, then exit."""
    time.sleep(1.0)
    os._exit(1)


def assemble(images: dict, n_views: int) -> tuple[np.ndarray, list[int]]:
    """The gathered per-view images as ``(n, H, W, 4)`` in view order, and that order."""
    views = sorted(images)
    if views != list(range(n_views)) and len(views) != n_views:
        raise ClusterError(f"gathered views {views} do not cover the {n_views} projectors")
    return np.stack([images[v] for v in views]).astype(np.float32, copy=False), views
