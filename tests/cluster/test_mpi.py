"""``lfsim cluster lightfield`` under ``mpiexec -n 3`` (front end + 2 render ranks) on a tiny
store: the EXR equals the single-process light field bit for bit (LLVM), a SIGKILLed rank is
ends the job within 10 s and leaves no EXR and no process (and is named with its frame when
lfsim launches the job, ``--ranks``), a rank that raises has its
one-line error printed, and a different store on one rank is refused before the first frame."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mpi4py")

from lfsim.display_model import Display                              # noqa: E402
from lfsim.display_model.exr import read_lightfield                  # noqa: E402
from lfsim.display_model.lightfield import render_lightfield         # noqa: E402
from lfsim.renderer.tf.transfer_function import TransferFunction        # noqa: E402
from lfsim.store.build import BuildParams, preprocess                # noqa: E402
from lfsim.store.reader import BrickStore                            # noqa: E402
from lfsim.volume.raw import NpySource                               # noqa: E402

BIN = Path(sys.executable).parent
MPIEXEC = shutil.which("mpiexec", path=str(BIN)) or shutil.which("mpiexec")
SIZE = (16, 12)
pytestmark = pytest.mark.skipif(MPIEXEC is None, reason="no mpiexec (pip install mpich)")


@pytest.fixture(scope="module")
def stores(volumes_dir, tmp_path_factory):
    """neghip 66³ as 16³ bricks (the store) and as 8³ bricks (same data, another digest)."""
    root = tmp_path_factory.mktemp("cluster")
    for name, brick in (("a.lfs", 16), ("b.lfs", 8)):
        preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), root / name,
                   BuildParams(brick=brick))
    return root / "a.lfs", root / "b.lfs"


def _lfsim_argv(store, out) -> list[str]:
    return [str(BIN / "lfsim"), "cluster", "lightfield", str(store), "--display", "small",
            "--size", f"{SIZE[0]}x{SIZE[1]}", "-o", str(out)]


def _run(argv: list[str], env=None, timeout=60):
    env = {**os.environ, "LFSIM_BACKEND": "llvm", **(env or {})}
    t0 = time.monotonic()
    p = subprocess.run([MPIEXEC, "-disable-auto-cleanup", *argv], capture_output=True, text=True,
                       env=env, timeout=timeout)
    return p, time.monotonic() - t0


def _left_over(marker: str) -> list[str]:
    """Command lines of live processes naming ``marker`` (this test's output path)."""
    found = []
    for d in Path("/proc").iterdir():
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            continue
        if marker in cmd and state != "Z" and d.name != str(os.getpid()):
            found.append(cmd)
    return found


def test_three_ranks_write_the_single_process_light_field(stores, tmp_path):
    store, _ = stores
    out = tmp_path / "views.exr"
    p, _ = _run(["-n", "3", *_lfsim_argv(store, out), "--strategy", "interleaved"])
    assert p.returncode == 0, p.stderr
    images, display, views, _ = read_lightfield(out)
    ref = render_lightfield(BrickStore(store), Display.preset("small"),
                            TransferFunction.preset("moderately_opaque"), resolution=SIZE)
    assert views == list(range(8)) and images.shape == ref.images.shape
    assert images.any()
    np.testing.assert_array_equal(images, ref.images)                 # bit-identical on LLVM


def _kill_rank_2(stores, tmp_path):
    store, _ = stores
    out = tmp_path / "killed.exr"
    out.write_bytes(b"previous file")
    p, seconds = _run(["-n", "3", *_lfsim_argv(store, out)],
                      env={"LFSIM_CLUSTER_FAULT": "kill:2:0"})
    return p, seconds, out


def test_a_killed_rank_is_named_with_its_frame_by_the_supervised_launch(stores, tmp_path):
    """``--ranks 2``: lfsim starts mpiexec itself; the front end's record of the dead rank reaches
    the user even though Hydra ends mpiexec first."""
    store, _ = stores
    out = tmp_path / "killed.exr"
    out.write_bytes(b"previous file")
    env = {**os.environ, "LFSIM_BACKEND": "llvm", "LFSIM_CLUSTER_FAULT": "kill:2:0"}
    t0 = time.monotonic()
    p = subprocess.run([*_lfsim_argv(store, out), "--ranks", "2"], capture_output=True,
                       text=True, env=env, timeout=60)
    assert p.returncode != 0
    named = re.findall(r"lfsim: error: render rank\(s\) \[([\d, ]+)\] died during frame 0\b",
                       p.stderr)
    # rank 2, or [1, 2] when MPICH ended rank 1 within the same 2 ms poll (see lfsim.cluster.launch)
    assert len(named) == 1 and "2" in named[0].split(", "), p.stderr
    assert time.monotonic() - t0 < 10 + 5                            # start-up + the 10 s
    assert out.read_bytes() == b"previous file"
    assert _left_over(str(out)) == []                                 # reaped before it returned


def test_a_killed_rank_ends_the_job_and_nothing_is_written(stores, tmp_path):
    p, seconds, out = _kill_rank_2(stores, tmp_path)
    assert p.returncode != 0
    assert seconds < 10 + 5                                           # start-up + the 10 s
    assert out.read_bytes() == b"previous file"
    assert [f.name for f in tmp_path.iterdir()] == ["killed.exr"]     # no temporary left
    time.sleep(1.0)
    assert _left_over(str(out)) == []


def test_a_rank_that_raises_has_its_error_printed(stores, tmp_path):
    store, _ = stores
    out = tmp_path / "raised.exr"
    p, _ = _run(["-n", "3", *_lfsim_argv(store, out)], env={"LFSIM_CLUSTER_FAULT": "raise:1:0"})
    assert p.returncode != 0
    assert ("lfsim: error: render rank 1 failed in frame 0: RuntimeError: injected fault "
            "(LFSIM_CLUSTER_FAULT=raise:1:0)") in p.stderr, p.stderr
    assert not out.exists()
    time.sleep(1.0)
    assert _left_over(str(out)) == []


@pytest.mark.parametrize("other,message", [("b", "content digest"),
                                           ("missing", "cannot open the store")])
def test_a_rank_with_another_store_is_refused_before_the_first_frame(stores, tmp_path, other,
                                                                     message):
    store, b = stores
    local = str(b if other == "b" else tmp_path / "missing.lfs")
    out = tmp_path / "refused.exr"
    argv = _lfsim_argv(store, out)
    # MPMD: ranks 0-1 open the store given, rank 2 its "node-local copy"
    p, _ = _run(["-n", "2", *argv, ":", "-n", "1", "-env", "LFSIM_CLUSTER_STORE", local, *argv],
                env={"LFSIM_CLUSTER_FAULT": "raise:1:0"})   # a frame would fail: none may start
    assert p.returncode != 0
    assert f"render rank 2 (" in p.stderr and message in p.stderr, p.stderr
    assert "frame 0" not in p.stderr
    assert not out.exists()
