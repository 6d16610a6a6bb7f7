"""Small brick stores built from real volumes, shared by the working-set tests (session scope)."""

from __future__ import annotations

import pytest

from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource


@pytest.fixture(scope="session")
def neghip_store(volumes_dir, tmp_path_factory) -> BrickStore:
    """neghip 66³ uint8 (lossless 8-bit), 8³ bricks, 5 levels: CONSTANT and STORED bricks, and
    nodes outside the grid (66 is not a multiple of 8)."""
    out = tmp_path_factory.mktemp("ws") / "neghip.lfs"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out, BuildParams(brick=8))
    return BrickStore(out)


@pytest.fixture(scope="session")
def ironprot_store(volumes_dir, tmp_path_factory) -> BrickStore:
    """ironprot 68³ uint8, 8³ bricks, bricks below 8 EMPTY."""
    out = tmp_path_factory.mktemp("ws") / "ironprot.lfs"
    preprocess(NpySource(volumes_dir / "ironprot" / "ironprot.npy"), out,
               BuildParams(brick=8, empty_below=8.0))
    return BrickStore(out)
