"""A tiny brick store (neghip 66³, 8³ bricks) and a writer of sequence files, for the sequence
tests."""

from __future__ import annotations

import pytest

from lfsim.store.build import BuildParams, preprocess
from lfsim.volume.raw import NpySource


@pytest.fixture(scope="session")
def neghip_store(volumes_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "neghip.lfs"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out, BuildParams(brick=8))
    return out


@pytest.fixture
def write_seq(tmp_path, neghip_store):
    """``write_seq(body)``: a sequence file in tmp_path whose store is the neghip store."""
    def write(body: str, name: str = "seq.toml"):
        path = tmp_path / name
        path.write_text(f'store = "{neghip_store}"\n' + body)
        return path
    return write
