"""Per-eye metrics of a task run on threads: the table equals the one computed eye by eye, and an
eye whose ideal view is black gets no metric."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from lfsim.observer.eye import EyeCamera
from lfsim.observer.quality import eye_metrics
from lfsim.study import metrics as study_metrics


def _context(rng):
    n_obs, n_eye, h, w = 3, 2, 36, 64
    ideal = rng.random((n_obs, n_eye, h, w, 3)).astype(np.float32)
    ideal[1, 0] = 0.0                                   # the volume out of this eye's view
    predicted = np.clip(ideal + 0.05 * rng.standard_normal(ideal.shape), 0, None).astype(np.float32)
    cams = [[EyeCamera((0.1 * i - 0.1 + 0.06 * j, 0.0, 1.8 + 0.2 * i), resolution=(w, h),
                       fov_x_deg=30.0) for j in range(n_eye)] for i in range(n_obs)]
    return SimpleNamespace(scratch={}, spec=SimpleNamespace(metrics=["psnr", "ssim", "flip"]),
                           shape=(n_obs, n_eye), ideal=ideal, predicted=predicted, cameras=cams,
                           display=SimpleNamespace(screen_size=(0.8, 0.6)))


def test_threaded_table_equals_eye_by_eye(monkeypatch, backend_name):
    ctx = _context(np.random.default_rng(3))
    monkeypatch.setattr(study_metrics, "_metric_threads", lambda: 4)
    table = study_metrics._eye_metrics(ctx)
    for i in range(3):
        for j in range(2):
            if i == 1 and j == 0:
                assert all(np.isnan(table[k][i, j]) for k in table)
                continue
            want = eye_metrics(ctx.predicted[i, j], ctx.ideal[i, j], ctx.cameras[i][j],
                               (0.8, 0.6), with_flip=True)
            for k in ("psnr", "ssim", "flip", "flip_ppd"):
                assert table[k][i, j] == want[k], (k, i, j)


def test_thread_count_follows_the_workers_share(monkeypatch):
    monkeypatch.setenv("LFSIM_STUDY_THREADS", "3")
    assert study_metrics._metric_threads() == 3
    monkeypatch.delenv("LFSIM_STUDY_THREADS")
    assert study_metrics._metric_threads() >= 1
