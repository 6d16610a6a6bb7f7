"""One task = one configuration: a renderer re-targeted from another configuration gives the
metrics a fresh one gives, in fewer frames (the working set is reused); binocular eyes with
pupils and the error breakdown go through the same path, shaped (observer, eye)."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from lfsim.study import tasks
from lfsim.study.spec import parse_study

pytestmark = pytest.mark.slow

STUDY = """
metrics = ["psnr", "ssim", "breakdown"]
[volume]
store = "{store}"
[display]
preset = "small"
[display.set]
"projectors.resolution" = [32, 24]
[sweep]
"observer.h" = [0.5, 1.0]
"projectors.count" = [6, 8]
[observers]
kind = "population"
count = 2
seed = 3
x = [-0.1, 0.1]
y = 0.1
z = [1.9, 2.1]
binocular = true
pupil = {{mean = 0.004, std = 0.001}}
pupil_samples = 4
resolution = [32, 18]
"""


@pytest.fixture(scope="module")
def spec(hydrogen_store):
    return parse_study(tomllib.loads(STUDY.format(store=hydrogen_store)), None)


def test_retargeted_renderer_equals_a_fresh_one(spec, backend_name):
    tasks.close_renderers()
    first = tasks.run_task(spec, 0, backend_name)           # h 0.5, 6 projectors: from the root
    reused = tasks.run_task(spec, 3, backend_name)          # h 1.0, 8 projectors: re-targeted
    tasks.close_renderers()
    fresh = tasks.run_task(spec, 3, backend_name)
    tasks.close_renderers()
    assert reused.frames < fresh.frames and first.frames == fresh.frames
    for k, v in fresh.values.items():
        assert np.array_equal(v, reused.values[k], equal_nan=True), k


def test_binocular_pupil_eyes_and_breakdown_shapes(spec, backend_name):
    r = tasks.run_task(spec, 1, backend_name)
    tasks.close_renderers()
    assert set(r.values) == {"psnr", "ssim", "mse", "share_geometric", "share_spatial",
                             "share_angular", "share_coverage"}
    assert all(v.shape == (2, 2) for v in r.values.values())
    assert np.isfinite(r.values["psnr"]).all()
    # the breakdown's shares add up to its MSE (lfsim.observer.breakdown)
    shares = sum(r.values[f"share_{p}"] for p in ("geometric", "spatial", "angular", "coverage"))
    assert np.allclose(shares, r.values["mse"], rtol=1e-6, atol=1e-12)
    # the two eyes of an observer see different views (they stand 6 cm apart)
    assert not np.allclose(r.values["psnr"][:, 0], r.values["psnr"][:, 1])
