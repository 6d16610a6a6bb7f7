"""Image comparisons that leave evidence (Mitsuba's render tests): on failure the got, reference and
difference images are written as OpenEXR files and the assertion message says where.

The folder is ``test-artifacts/<test id>/`` at the repository root (git-ignored), or
``$LFSIM_TEST_ARTIFACTS/<test id>/``; CI can upload it. Open the files with any EXR viewer (tev,
djv, Blender): they are linear floats, not tone-mapped.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def artifacts_dir(name: str | None = None) -> Path:
    """Where a failing comparison named ``name`` (default: the running test's id) writes."""
    root = Path(os.environ.get("LFSIM_TEST_ARTIFACTS", REPO / "test-artifacts"))
    if name is None:
        # "tests/x/test_y.py::test_z[p] (call)" -> "tests_x_test_y.py__test_z_p_"
        name = os.environ.get("PYTEST_CURRENT_TEST", "image").rsplit(" ", 1)[0]
    return root / re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def psnr(got: np.ndarray, ref: np.ndarray, peak: float = 1.0) -> float:
    """``10 log10(peak² / MSE)`` in dB over every element (∞ for identical images)."""
    mse = float(np.mean((np.asarray(got, float) - np.asarray(ref, float)) ** 2))
    return np.inf if mse == 0 else 10 * np.log10(peak ** 2 / mse)


def write_exr(path: Path, image: np.ndarray) -> Path:
    """Write any image-like array as a float32 EXR: ``(H, W, 3|4)`` as RGB(A), ``(H, W)`` as Y,
    ``(N, H, W, C)`` stacks of views one above the other, ``(N,)`` lanes as one row; other
    channel counts as channels C0, C1, ..."""
    import OpenEXR

    a = np.asarray(image, np.float32)
    if a.ndim == 1:
        a = a[None, :]
    elif a.ndim >= 4:
        a = a.reshape(-1, *a.shape[-2:])              # views stacked vertically
    if a.ndim == 2:
        channels = {"Y": a}
    elif a.shape[2] in (3, 4):
        channels = {"RGBA"[:a.shape[2]]: a}
    else:
        channels = {f"C{k}": a[..., k] for k in range(a.shape[2])}
    channels = {k: np.ascontiguousarray(v) for k, v in channels.items()}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path.parent.mkdir(parents=True, exist_ok=True)
    OpenEXR.File(header, channels).write(str(path))
    return path


def assert_images_close(got, ref, *, psnr_min: float | None = None, atol: float | None = None,
                        rtol: float = 0.0, channels: slice | None = None,
                        name: str | None = None) -> None:
    """Assert ``got`` matches ``ref`` (same shape): PSNR ≥ ``psnr_min`` dB (peak 1) and/or
    ``|got − ref| ≤ atol + rtol·|ref|`` everywhere (:func:`numpy.testing.assert_allclose`'s
    rule), over the last-axis ``channels`` (default all; ``slice(0, 3)``: RGB of RGBA). On
    failure ``got.exr``, ``ref.exr`` and ``diff.exr`` (``|got − ref|``) go to
    :func:`artifacts_dir`\\ (``name``) and the message names the folder."""
    if psnr_min is None and atol is None:
        raise ValueError("give psnr_min and/or atol")
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    assert got.shape == ref.shape, f"image shapes differ: got {got.shape}, ref {ref.shape}"
    if channels is not None:
        got, ref = got[..., channels], ref[..., channels]
    diff = np.abs(got - ref)
    problems = []
    if psnr_min is not None:
        p = psnr(got, ref)
        if not p >= psnr_min:
            problems.append(f"PSNR {p:.2f} dB < {psnr_min:g} dB")
    if atol is not None:
        bad = ~(diff <= atol + rtol * np.abs(ref))          # NaN counts as bad
        if bad.any():
            problems.append(f"{int(bad.sum())} of {bad.size} values beyond atol={atol:g} "
                            f"rtol={rtol:g} (max |got - ref| = {np.nanmax(diff):.3g})")
    if problems:
        folder = artifacts_dir(name)
        for stem, image in (("got", got), ("ref", ref), ("diff", diff)):
            write_exr(folder / f"{stem}.exr", image)
        raise AssertionError(f"images differ: {'; '.join(problems)}. "
                             f"got.exr, ref.exr, diff.exr written to {folder}")
