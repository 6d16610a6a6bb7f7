"""Study fixtures: a small real store (hydrogen, 16³ bricks) built once per session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def hydrogen_store(backend_name, volumes_dir, tmp_path_factory):
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    out = tmp_path_factory.mktemp("store") / "hydrogen"
    preprocess(NpySource(volumes_dir / "hydrogen" / "hydrogen.npy"), out,
               BuildParams(brick=16, empty_below=None), progress=False)
    return out
