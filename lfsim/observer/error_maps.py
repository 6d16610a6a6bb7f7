"""Error maps between a predicted and an ideal eye view, and their pictures.

Two maps, both ``(H, W)`` float32: :func:`difference_map`, the absolute difference averaged over
RGB (image units), and :func:`flip_map`, NVIDIA's per-pixel HDR-FLIP error (0 identical, about 1
at most). :func:`save_map` draws one with a colour map and a labelled colour bar (matplotlib,
headless: a ``Figure`` with the Agg canvas, so no global backend is switched).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import LfsimError
from .metrics import FLIP_DEFAULT_PPD, _pair, flip_map  # noqa: F401  (flip_map: interface)


def difference_map(predicted, ideal) -> np.ndarray:
    """``mean_c |predicted - ideal|`` per pixel, ``(H, W)``; images ``(H, W[, C])``."""
    t, r = _pair(predicted, ideal)
    d = np.abs(t - r)
    return (d.mean(axis=-1) if d.ndim == 3 else d).astype(np.float32)


def save_map(path, values, *, title: str, label: str, cmap: str = "magma",
             vmin: float = 0.0, vmax: float | None = None) -> Path:
    """Draw the ``(H, W)`` map ``values`` to ``path`` (PNG) with colour map ``cmap`` and a colour
    bar labelled ``label``; ``vmax`` defaults to the map's maximum (at least ``vmin + 1e-12``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    v = np.asarray(values, np.float64)
    if v.ndim != 2:
        raise LfsimError(f"an error map is an (H, W) array (got shape {v.shape})")
    vmax = float(np.nanmax(v)) if vmax is None else float(vmax)
    vmax = max(vmax, vmin + 1e-12)
    h, w = v.shape
    fig = Figure(figsize=(6.0, 6.0 * h / w + 0.8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    im = ax.imshow(v, cmap=cmap, vmin=vmin, vmax=vmax, interpolation="nearest")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    fig.colorbar(im, ax=ax, label=label, shrink=0.9)
    path = Path(path)
    fig.savefig(path)
    return path


def write_error_maps(out_dir, stem: str, predicted, ideal, *, with_flip: bool = True,
                     ppd: float = FLIP_DEFAULT_PPD) -> dict:
    """Write ``STEM_diff.png`` (and ``STEM_flip.png``, FLIP at ``ppd`` pixels per degree: the
    eye's, :func:`.quality.eye_ppd`) into ``out_dir``; returns ``{'diff': path, 'flip': path}``."""
    out_dir = Path(out_dir)
    paths = {"diff": save_map(out_dir / f"{stem}_diff.png", difference_map(predicted, ideal),
                              title=f"{stem}: |predicted - ideal| (mean over RGB)",
                              label="absolute difference (linear image units)", cmap="viridis")}
    if with_flip:
        paths["flip"] = save_map(out_dir / f"{stem}_flip.png", flip_map(predicted, ideal, ppd=ppd),
                                 title=f"{stem}: HDR-FLIP error at {ppd:.3g} px/deg",
                                 label="FLIP error", vmax=1.0)
    return paths
