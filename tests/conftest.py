"""Shared fixtures: the real volumes in ../shared/data/volumes, small brick stores built from them,
the Dr.Jit backend and Mitsuba variant, Dr.Jit bounds checks, a tiny filesystem."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_VOLUMES = Path(os.environ.get("LFSIM_SHARED_VOLUMES", REPO.parent / "shared" / "data" / "volumes"))


@pytest.fixture(scope="session")
def volumes_dir() -> Path:
    """Folder of the real CT/MRI/simulation volumes (each NAME/NAME.npy + info.json + original/)."""
    if not SHARED_VOLUMES.is_dir():
        pytest.skip(f"real volumes not found at {SHARED_VOLUMES}")
    return SHARED_VOLUMES


@pytest.fixture(scope="session")
def real_volume(volumes_dir):
    """Load a real volume by name as a NumPy (z, y, x) array (memory-mapped)."""
    def load(name: str) -> np.ndarray:
        return np.load(volumes_dir / name / f"{name}.npy", mmap_mode="r")
    return load


# -- small brick stores built from the real volumes (session scope) -----------------------------
def _store(volumes_dir: Path, tmp_path_factory, name: str, **build):
    # Imported here: collecting any test must not need the store package to import.
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.store.reader import BrickStore
    from lfsim.volume.raw import NpySource

    out = tmp_path_factory.mktemp("ws") / f"{name}.lfs"
    preprocess(NpySource(volumes_dir / name / f"{name}.npy"), out, BuildParams(brick=8, **build))
    return BrickStore(out)


@pytest.fixture(scope="session")
def neghip_store(volumes_dir, tmp_path_factory):
    """neghip 66³ uint8 (lossless 8-bit), 8³ bricks, 5 levels: CONSTANT and STORED bricks, and
    nodes outside the grid (66 is not a multiple of 8). A :class:`lfsim.store.reader.BrickStore`."""
    return _store(volumes_dir, tmp_path_factory, "neghip")


@pytest.fixture(scope="session")
def ironprot_store(volumes_dir, tmp_path_factory):
    """ironprot 68³ uint8, 8³ bricks, bricks below 8 EMPTY."""
    return _store(volumes_dir, tmp_path_factory, "ironprot", empty_below=8.0)


@pytest.fixture(scope="session")
def backend_name() -> str:
    from lfsim import backend
    return backend.select(os.environ.get("LFSIM_BACKEND", "llvm"))


@pytest.fixture(autouse=True)
def _backend_unchanged():
    """A test that re-selects the process backend (``backend.select('llvm')``) silently moves every
    later test of a CUDA run onto LLVM, where they fail on mixed array types; fail it instead."""
    from lfsim import backend
    before = backend._chosen
    yield
    if before is not None and backend._chosen != before:
        after, backend._chosen = backend._chosen, before
        pytest.fail(f"the test switched the process backend from {before} to {after}; "
                    "use the `m` fixture or backend.array_module(name) instead")


@pytest.fixture(scope="session")
def m(backend_name):
    """The Dr.Jit array namespace of the test backend (``drjit.llvm`` or ``drjit.cuda``)."""
    from lfsim import backend
    return backend.array_module()


@pytest.fixture(scope="session")
def mitsuba(backend_name):
    """Mitsuba with the JIT variant of the test backend set."""
    import mitsuba as mi

    from lfsim import backend
    mi.set_variant(backend.mitsuba_variant())
    return mi


# -- Dr.Jit bounds checks ---------------------------------------------------------------------
# Dr.Jit's debug mode (``JitFlag.Debug``) makes each gather/scatter check its index. On the LLVM
# backend an out-of-bounds read does not raise: it returns 0 and logs "drjit.gather():
# out-of-bounds read ..." through Python's ``sys.stderr`` (also from inside a kernel). The hook
# below fails any test whose captured stderr holds such a line (it needs pytest's output capture,
# the default, not ``-s``), so a past-the-end gather fails every time instead of reading whatever
# memory follows.
#
# The mode is on for the tests that use the ``jit_debug`` fixture (the kernel tests of
# test_bounds.py, the pre-integration and atlas lookups). Not for the whole run: debug kernels
# bake every array's size in for the checks, so each new cut or atlas size compiles a new kernel
# (the kernel-reuse tests then fail by design), and kernel tests take ~2.3x the CPU time
# (test_raycaster.py -k "coarser or reference or t_max", warm kernel cache: 7.6 s vs 3.3 s user).
# LFSIM_JIT_DEBUG=1 turns it on for a whole run, to hunt for out-of-bounds reads anywhere.


def pytest_configure(config):
    if os.environ.get("LFSIM_JIT_DEBUG") == "1":
        import drjit as dr
        dr.set_flag(dr.JitFlag.Debug, True)


@pytest.fixture
def jit_debug(backend_name):
    """Dr.Jit bounds checks on for this test (out-of-bounds gathers fail it, see above)."""
    import drjit as dr
    before = dr.flag(dr.JitFlag.Debug)
    dr.set_flag(dr.JitFlag.Debug, True)
    try:
        yield
    finally:
        dr.set_flag(dr.JitFlag.Debug, before)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Turn a passing test into a failure if Dr.Jit reported an out-of-bounds access in it."""
    report = (yield).get_result()
    if report.passed and report.when in ("setup", "call"):
        bad = [line for line in report.capstderr.splitlines() if "out-of-bounds" in line]
        if bad:
            report.outcome = "failed"
            report.longrepr = "Dr.Jit out-of-bounds access:\n" + "\n".join(bad[:5])


@pytest.fixture
def tiny_fs(tmp_path):
    """``tiny_fs(size)``: a fresh tmpfs of ``size`` (e.g. ``"64k"``) to fill up, unmounted after
    the test. Needs root (mount); skipped elsewhere."""
    import subprocess

    mounted = []

    def mount(size: str):
        mnt = tmp_path / f"tiny{len(mounted)}"
        mnt.mkdir()
        if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}",
                                                "tmpfs", str(mnt)], capture_output=True).returncode:
            pytest.skip("needs root to mount a tmpfs")
        mounted.append(mnt)
        return mnt
    yield mount
    for mnt in mounted:
        subprocess.run(["umount", str(mnt)], check=True)
