"""A writer of sequence files on the shared neghip store (tests/conftest.py)."""

from __future__ import annotations

import pytest


@pytest.fixture
def write_seq(tmp_path, neghip_store):
    """``write_seq(body)``: a sequence file in tmp_path whose store is the neghip store."""
    def write(body: str, name: str = "seq.toml"):
        path = tmp_path / name
        path.write_text(f'store = "{neghip_store.path}"\n' + body)
        return path
    return write
