"""tests/_images.py: a failing comparison writes got/ref/diff EXRs where its message says."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from ._images import artifacts_dir, assert_images_close, psnr


def _read(path: Path) -> dict:
    with OpenEXR.File(str(path)) as f:
        return {k: np.array(c.pixels) for k, c in f.channels().items()}


@pytest.fixture
def artifacts(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv("LFSIM_TEST_ARTIFACTS", str(tmp_path / "art"))
    return tmp_path / "art"


def test_a_failing_comparison_writes_got_ref_and_diff(artifacts):
    rng = np.random.default_rng(0)
    ref = rng.random((6, 5, 4)).astype(np.float32)
    got = ref.copy()
    got[2, 3, 1] += 0.5
    with pytest.raises(AssertionError, match="1 of 120 values beyond atol=0.01") as e:
        assert_images_close(got, ref, atol=1e-2, name="case")
    folder = artifacts / "case"
    assert str(folder) in str(e.value)
    files = {p.name: _read(p)["RGBA"] for p in folder.iterdir()}
    assert sorted(files) == ["diff.exr", "got.exr", "ref.exr"]
    np.testing.assert_array_equal(files["got.exr"], got)
    np.testing.assert_array_equal(files["ref.exr"], ref)
    want = np.zeros_like(ref)
    want[2, 3, 1] = 0.5
    np.testing.assert_allclose(files["diff.exr"], want, atol=1e-6)


def test_psnr_threshold_and_channels(artifacts):
    ref = np.zeros((4, 4, 4))
    got = ref + np.array([0.01, 0.01, 0.01, 0.5])          # alpha far off, RGB at 40 dB
    assert psnr(got[..., :3], ref[..., :3]) == pytest.approx(40.0)
    assert_images_close(got, ref, psnr_min=39.9, channels=slice(0, 3), name="rgb")
    assert not artifacts.exists()                           # a pass leaves nothing
    with pytest.raises(AssertionError, match=r"PSNR \d+\.\d+ dB < 39.9 dB"):
        assert_images_close(got, ref, psnr_min=39.9, name="rgba")
    assert (artifacts / "rgba" / "diff.exr").is_file()


def test_shapes_gray_stacks_lanes_and_nan(artifacts):
    with pytest.raises(AssertionError, match="shapes differ"):
        assert_images_close(np.zeros((2, 2)), np.zeros((2, 3)), atol=1)
    views = np.zeros((3, 2, 5, 3))
    bad = views.copy()
    bad[1, 0, 0, 0] = np.nan                                # NaN never passes
    with pytest.raises(AssertionError, match="1 of 90 values"):
        assert_images_close(bad, views, atol=1.0, name="views")
    assert _read(artifacts / "views" / "got.exr")["RGB"].shape == (6, 5, 3)
    with pytest.raises(AssertionError):
        assert_images_close(np.ones(7), np.zeros(7), atol=0.5, name="lanes")
    assert _read(artifacts / "lanes" / "ref.exr")["Y"].shape == (1, 7)


def test_default_folder_is_the_test_id(monkeypatch):
    monkeypatch.delenv("LFSIM_TEST_ARTIFACTS", raising=False)
    folder = artifacts_dir()
    assert folder.parent.name == "test-artifacts"
    assert re.fullmatch(r"tests_test_images\.py_test_default_folder_is_the_test_id", folder.name)
