"""The study report's plots (matplotlib, Agg): each written as PNG and SVG.

Input is the result Dataset of :mod:`lfsim.study` (b): configuration dimensions
(``ds.attrs['config_dims']``), then ``observer`` and ``eye``. Every plot reduces over observers and
eyes the same way, through :func:`spread`: the mean, and the standard deviation as the spread.

* :func:`metric_vs_axis` — one metric against one swept dimension: one line per value of another
  swept dimension (the longest other one; any further ones are averaged), mean ± spread over
  observers and eyes;
* :func:`zone_maps` — one metric over the viewing zone (observer ``x`` across, ``z`` = distance
  down), one panel per configuration (a heat map when the observers form an x/z grid, a scatter
  coloured by the metric otherwise; heights and eyes averaged);
* :func:`breakdown_bars` — the error breakdown's shares (``share_*``, they sum to the MSE) per
  configuration as stacked bars (positive shares stacked up, negative ones down);
* :func:`distribution` — the histogram of a metric over every observer and eye of every
  configuration (a population), thresholds drawn as vertical lines.

Each function returns the file stem it wrote (``DIR/NAME.png`` and ``DIR/NAME.svg``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: breakdown parts in the chain's order (lfsim.observer.breakdown.PARTS), as dataset variables
SHARES = ("share_geometric", "share_spatial", "share_angular", "share_coverage")
_PART_COLOURS = {"share_geometric": "#4c72b0", "share_spatial": "#55a868",
                 "share_angular": "#c44e52", "share_coverage": "#8172b2"}
#: at most this many configurations get a zone-map panel (evenly picked, first and last kept)
MAX_PANELS = 12


def pyplot():
    import matplotlib

    matplotlib.use("Agg")                      # no display: files only
    import matplotlib.pyplot as plt

    return plt


def config_dims(ds) -> list[str]:
    """The configuration dimensions, in order (``attrs['config_dims']``, else those before
    ``observer``)."""
    dims = ds.attrs.get("config_dims")
    if dims is None:
        dims = [d for d in ds.dims if d not in ("observer", "eye")]
    if isinstance(dims, str):
        dims = [dims]
    return list(dims)


def axis_values(ds, dim: str) -> tuple[np.ndarray, str]:
    """The values that label ``dim`` and their name: its own coordinate, or for a zip group the
    first axis coordinate along it, else ``0..n-1``."""
    if dim in ds.coords:
        return np.asarray(ds[dim].values), dim
    for name, c in ds.coords.items():
        if c.dims == (dim,):
            return np.asarray(c.values), str(name)
    return np.arange(ds.sizes[dim]), dim


def numeric(values: np.ndarray) -> bool:
    return np.issubdtype(np.asarray(values).dtype, np.number)


def spread(da, keep: list[str]):
    """``(mean, std)`` of ``da`` over every dimension not in ``keep`` (NaN ignored)."""
    drop = [d for d in da.dims if d not in keep]
    return da.mean(drop, skipna=True), da.std(drop, skipna=True)


def config_labels(ds, with_names: bool = True) -> list[str]:
    """One short label per configuration, C order over the configuration dimensions
    (``name=value, ...``, or the values alone)."""
    dims = config_dims(ds)
    if not dims:
        return ["base"]
    grids = np.meshgrid(*[axis_values(ds, d)[0] for d in dims], indexing="ij")
    names = [f"{axis_values(ds, d)[1]}=" if with_names else "" for d in dims]
    return [", ".join(f"{n}{_fmt(g.ravel()[k])}" for n, g in zip(names, grids))
            for k in range(grids[0].size)]


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, (float, np.floating)) else str(v)


def save(fig, out_dir: Path, stem: str) -> str:
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / f"{stem}.png", dpi=110, bbox_inches="tight")
    with pyplot().rc_context({"svg.fonttype": "none"}):     # text as text: small, fast
        fig.savefig(out_dir / f"{stem}.svg", bbox_inches="tight")
    pyplot().close(fig)
    return stem


# -- metric against a swept axis ------------------------------------------------------------
def metric_vs_axis(ds, metric: str, dim: str, out_dir: Path) -> str:
    """``metric`` against ``dim``: mean ± spread (observers, eyes and unplotted axes), one line per
    value of the longest other configuration dimension."""
    plt = pyplot()
    others = sorted((d for d in config_dims(ds) if d != dim and ds.sizes[d] > 1),
                    key=lambda d: -ds.sizes[d])
    line_dim = others[0] if others else None
    keep = [dim] + ([line_dim] if line_dim else [])
    mean, std = spread(ds[metric], keep)
    x, xname = axis_values(ds, dim)
    pos = x.astype(float) if numeric(x) else np.arange(len(x))
    fig, axes = plt.subplots(figsize=(6.0, 4.0))
    lines = range(ds.sizes[line_dim]) if line_dim else [None]
    lvals, lname = axis_values(ds, line_dim) if line_dim else (None, None)
    for i in lines:
        m = mean.isel({line_dim: i}) if line_dim else mean
        s = std.isel({line_dim: i}) if line_dim else std
        label = f"{lname}={_fmt(lvals[i])}" if line_dim else metric
        axes.errorbar(pos, m.transpose(dim).values, yerr=s.transpose(dim).values, marker="o",
                      capsize=3, label=label)
    if not numeric(x):
        axes.set_xticks(pos, [str(v) for v in x])
    axes.set_xlabel(xname)
    axes.set_ylabel(_unit(metric))
    axes.set_title(f"{metric} against {xname} (mean ± std over observers)")
    axes.grid(alpha=0.3)
    axes.legend(fontsize="small")
    return save(fig, out_dir, f"{metric}_vs_{dim}")


def _unit(metric: str) -> str:
    return {"psnr": "PSNR (dB)", "mse": "MSE (image units²)"}.get(metric, metric)


# -- viewing-zone maps -----------------------------------------------------------------------
def zone_grid(ds):
    """``(xs, zs, index)`` when the observers form a full x/z grid (``index[k]`` = the flat
    ``(iz, ix)`` cell of observer ``k``), else None."""
    px, pz = ds["position_x"].values, ds["position_z"].values
    xs, ix = np.unique(np.round(px, 9), return_inverse=True)
    zs, iz = np.unique(np.round(pz, 9), return_inverse=True)
    if len(xs) < 2 or len(zs) < 2 or len(set(zip(ix, iz))) != len(xs) * len(zs):
        return None
    return xs, zs, iz * len(xs) + ix


def zone_maps(ds, metric: str, out_dir: Path) -> str:
    """``metric`` over the viewing zone, one panel per configuration (see the module doc)."""
    plt = pyplot()
    dims = config_dims(ds)
    mean = ds[metric].mean([d for d in ds[metric].dims if d not in dims + ["observer"]],
                           skipna=True)
    flat = mean.transpose(*dims, "observer").values.reshape(-1, ds.sizes["observer"])
    labels = config_labels(ds)
    picks = np.unique(np.linspace(0, len(flat) - 1, min(len(flat), MAX_PANELS)).round().astype(int))
    cols = min(4, len(picks))
    rows = -(-len(picks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.2 * rows), squeeze=False,
                             layout="constrained")
    lo, hi = np.nanmin(flat), np.nanmax(flat)
    grid = zone_grid(ds)
    px, pz = ds["position_x"].values, ds["position_z"].values
    for ax_, k in zip(axes.ravel(), picks):
        if grid is not None:
            xs, zs, cell = grid
            img = np.full(len(xs) * len(zs), np.nan)
            for c in np.unique(cell):                      # heights at one (x, z): their mean
                img[c] = np.nanmean(flat[k][cell == c]) if np.isfinite(flat[k][cell == c]).any() \
                    else np.nan
            im = ax_.imshow(img.reshape(len(zs), len(xs)), origin="lower", aspect="auto",
                            extent=_extent(xs, zs), vmin=lo, vmax=hi, cmap="viridis")
        else:
            im = ax_.scatter(px, pz, c=flat[k], vmin=lo, vmax=hi, cmap="viridis", s=14)
        ax_.set_title(labels[k], fontsize=8)
        ax_.set_xlabel("observer x (m)")
        ax_.set_ylabel("distance z (m)")
    for ax_ in axes.ravel()[len(picks):]:
        ax_.axis("off")
    fig.colorbar(im, ax=axes, label=_unit(metric), shrink=0.8)
    fig.suptitle(f"{metric} over the viewing zone (mean over eyes and heights)")
    return save(fig, out_dir, f"zone_{metric}")


def _extent(xs, zs):
    dx = (xs[1] - xs[0]) / 2 if len(xs) > 1 else 0.05
    dz = (zs[1] - zs[0]) / 2 if len(zs) > 1 else 0.05
    return (xs[0] - dx, xs[-1] + dx, zs[0] - dz, zs[-1] + dz)


# -- error breakdown -------------------------------------------------------------------------
def breakdown_means(ds) -> dict[str, np.ndarray]:
    """Per share variable, its mean over observers and eyes per configuration (flat, C order)."""
    dims = config_dims(ds)
    out = {}
    for s in SHARES:
        if s in ds:
            m, _ = spread(ds[s], dims)
            out[s] = np.atleast_1d(m.transpose(*dims).values.ravel() if dims else m.values)
    return out


def breakdown_bars(ds, out_dir: Path) -> str:
    """Stacked bars of the MSE shares per configuration (positives up, negatives down)."""
    plt = pyplot()
    shares = breakdown_means(ds)
    dims = config_dims(ds)
    # the values alone under each bar, the axes' names once on the x label
    labels = config_labels(ds, with_names=False)
    n = len(labels)
    fig, axes = plt.subplots(figsize=(min(24.0, max(6.0, 0.3 * n + 2)), 4.5))
    up, down = np.zeros(n), np.zeros(n)
    for s, v in shares.items():
        v = np.nan_to_num(v)
        pos, neg = np.clip(v, 0, None), np.clip(v, None, 0)
        axes.bar(np.arange(n), pos, bottom=up, color=_PART_COLOURS[s], label=s[6:])
        axes.bar(np.arange(n), neg, bottom=down, color=_PART_COLOURS[s], hatch="//")
        up, down = up + pos, down + neg
    axes.axhline(0, color="k", lw=0.6)
    axes.set_xticks(np.arange(n), labels, rotation=60, ha="right", fontsize=7 if n <= 40 else 5)
    axes.set_xlabel(", ".join(axis_values(ds, d)[1] for d in dims) or "configuration")
    axes.set_ylabel("share of the MSE (image units²)")
    axes.set_title("Error breakdown per configuration (mean over observers; hatched: negative)")
    axes.legend(fontsize="small")
    return save(fig, out_dir, "breakdown")


# -- population ------------------------------------------------------------------------------
def distribution(ds, metric: str, out_dir: Path, thresholds=()) -> str:
    """Histogram of ``metric`` over every eye of every configuration; ``thresholds``: values
    drawn as vertical lines."""
    plt = pyplot()
    v = ds[metric].values.ravel()
    v = v[np.isfinite(v)]
    fig, axes = plt.subplots(figsize=(6.0, 3.6))
    axes.hist(v, bins=min(40, max(5, len(v) // 5)), color="#4c72b0")
    for t in thresholds:
        axes.axvline(t, color="#c44e52", ls="--", label=f"threshold {t:g}")
    axes.set_xlabel(_unit(metric))
    axes.set_ylabel("eyes")
    axes.set_title(f"{metric} over {ds.sizes['observer']} observers")
    if len(thresholds):
        axes.legend(fontsize="small")
    return save(fig, out_dir, f"hist_{metric}")


#: the per-observer quantities a population varies, as Dataset coordinates, and their labels
OBSERVER_QUANTITIES = (("position_x", "lateral x (m)"), ("position_y", "height y (m)"),
                       ("position_z", "distance z (m)"), ("ipd", "IPD (m)"))


def varied_quantities(ds) -> list[tuple[str, str]]:
    """The observer quantities that differ between observers."""
    return [(c, lab) for c, lab in OBSERVER_QUANTITIES
            if c in ds.coords and np.ptp(ds[c].values) > 0]


def versus_observer(ds, metric: str, out_dir: Path) -> str:
    """``metric`` (mean over eyes and configurations) against each varied observer quantity."""
    plt = pyplot()
    qs = varied_quantities(ds)
    fig, axes = plt.subplots(1, len(qs), figsize=(3.2 * len(qs), 3.0), squeeze=False,
                             sharey=True, layout="constrained")
    m = ds[metric].mean([d for d in ds[metric].dims if d != "observer"], skipna=True).values
    for ax_, (c, lab) in zip(axes[0], qs):
        ax_.plot(ds[c].values, m, "o", ms=3, color="#4c72b0")
        ax_.set_xlabel(lab)
        ax_.grid(alpha=0.3)
    axes[0, 0].set_ylabel(_unit(metric))
    fig.suptitle(f"{metric} of each observer against what sets it apart")
    return save(fig, out_dir, f"observers_{metric}")
