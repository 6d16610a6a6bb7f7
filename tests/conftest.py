"""Shared fixtures: the real volumes in ../shared/data/volumes, and the Dr.Jit backend."""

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


@pytest.fixture(scope="session")
def backend_name() -> str:
    from lfsim import backend
    return backend.select(os.environ.get("LFSIM_BACKEND", "llvm"))


@pytest.fixture(scope="session")
def m(backend_name):
    """The Dr.Jit array namespace of the test backend (``drjit.llvm`` or ``drjit.cuda``)."""
    from lfsim import backend
    return backend.array_module()
