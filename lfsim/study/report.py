"""The study report: ``DIR/plots/*.png|svg`` and one self-contained ``DIR/report.html``.

:func:`write_report` is the runner's report hook (:mod:`lfsim.study` (d)). The page holds, in
this order: what the study is (name, configurations, observers, duration), the findings (sentences
generated from the numbers, :func:`findings`), the checks and their outcome, the plots
(:mod:`.plots`, PNG embedded as base64 ``data:`` URLs, the SVG beside them on disk), the table of
results per configuration (mean ± std over observers and eyes), the inputs' content digests (store,
study, every configuration's display dict), package versions and the study file's text. Nothing
on the page is fetched: no external URL, no script.

Findings are never written by hand: each sentence is a template filled from the Dataset (the
trend of a metric along a swept axis from its first to its last value, the part that dominates
the error breakdown and how each part's share moves along each axis, the fraction of a population
above each threshold), so a different result reads differently.
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import shutil
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from .. import __version__
from .._atomic import atomic_write
from . import plots

#: variables of the Dataset that are bookkeeping, not metrics
BOOKKEEPING = ("done", "frames", "render_seconds", "task_seconds")
PACKAGES = ("numpy", "drjit", "mitsuba", "dask", "xarray", "zarr", "matplotlib")


#: plug-in sections: (fn, variables it draws itself); see :func:`register_section`
_SECTIONS: list = []


def register_section(fn, variables=()) -> None:
    """Add an experiment's own part of the report: ``fn(ds, study, plot_dir)`` returns
    ``(figures [(stem, caption)], sentences)`` or None when the Dataset is not its experiment;
    ``variables`` (names or prefixes ending in ``*``) are left out of the generic plots. A metric
    plug-in module registers its section on import, beside its metric."""
    if all(f is not fn for f, _ in _SECTIONS):
        _SECTIONS.append((fn, tuple(variables)))


def _claimed(var: str) -> bool:
    return any(var == v or (v.endswith("*") and var.startswith(v[:-1]))
               for _, vs in _SECTIONS for v in vs)


def sections(ds, study, plot_dir: Path) -> tuple[list, list]:
    """Figures and sentences of every registered section that applies to ``ds``."""
    figs, sentences = [], []
    for fn, _ in _SECTIONS:
        got = fn(ds, study, plot_dir)
        if got:
            figs += got[0]
            sentences += got[1]
    return figs, sentences


def metric_vars(ds) -> list[str]:
    """Metric outputs in the Dataset: variables with an ``observer`` dimension (or per config),
    bookkeeping excluded, in the study's order."""
    return [v for v in ds.data_vars if v not in BOOKKEEPING and ds[v].dtype.kind == "f"]


def per_eye_metrics(ds) -> list[str]:
    out = [v for v in metric_vars(ds) if "observer" in ds[v].dims and v not in plots.SHARES
           and v != "flip_ppd" and not _claimed(v) and np.isfinite(ds[v].values).any()]
    return sorted(out, key=lambda v: v == "mse")          # the breakdown's total after quality


# -- the hook --------------------------------------------------------------------------------
def write_report(dataset, study, out_dir) -> Path:
    """Write ``out_dir/plots/`` and ``out_dir/report.html`` for the study's result ``dataset``;
    returns the page's path. The plots are drawn into a temporary folder that replaces
    ``plots/`` only when all are done, and the page is written atomically."""
    out_dir = Path(out_dir)
    tmp = out_dir / ".plots.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        own, notes = sections(dataset, study, tmp)
        figures = own + draw_plots(dataset, study, tmp)
        page = render_html(dataset, study, figures, tmp, out_dir, notes)
        final = out_dir / "plots"
        shutil.rmtree(final, ignore_errors=True)
        tmp.rename(final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return atomic_write(out_dir / "report.html", lambda p: Path(p).write_text(page, "utf-8"))


def draw_plots(ds, study, plot_dir: Path) -> list[tuple[str, str]]:
    """Every plot of the study: ``[(stem, caption), ...]`` (see :mod:`.plots`)."""
    figs = []
    dims = [d for d in plots.config_dims(ds) if ds.sizes[d] > 1]
    for m in per_eye_metrics(ds):
        v = ds[m].values[np.isfinite(ds[m].values)]
        if v.min() == v.max():             # one value everywhere: the findings say it, no plot
            continue
        for d in dims:
            figs.append((plots.metric_vs_axis(ds, m, d, plot_dir),
                         (f"{m} against {plots.axis_values(ds, d)[1]}: mean over observers and "
                          "eyes (bars: standard deviation), one line per value of another axis.")))
        if plots.zone_grid(ds) is not None or ds.sizes["observer"] >= 8:
            figs.append((plots.zone_maps(ds, m, plot_dir),
                         (f"{m} over the viewing zone (observer x across, distance z up), one "
                          "panel per configuration.")))
        if ds.sizes["observer"] >= 20:
            figs.append((plots.distribution(ds, m, plot_dir, _thresholds(study, m)),
                         f"Distribution of {m} over every observer and eye."))
            if plots.varied_quantities(ds):
                figs.append((plots.versus_observer(ds, m, plot_dir),
                             (f"{m} of each observer (mean over its eyes) against its "
                              "position and IPD.")))
    if any(s in ds for s in plots.SHARES):
        figs.append((plots.breakdown_bars(ds, plot_dir),
                     ("Error breakdown: each part's share of the mean squared error, per "
                      "configuration (the shares add up to the MSE).")))
    return figs


# -- findings --------------------------------------------------------------------------------
def findings(ds, study=None) -> list[str]:
    """Sentences that say what the numbers show (module docstring)."""
    out = []
    dims = [d for d in plots.config_dims(ds) if ds.sizes[d] > 1]
    for m in per_eye_metrics(ds):
        v = ds[m].values[np.isfinite(ds[m].values)]
        if v.min() == v.max():
            out.append(f"{m} is {_v(v[0])} for every eye of every configuration.")
            continue
        for d in dims:
            out.append(_trend(ds, m, d))
        out.append(_best_worst(ds, m))
        if m != "mse":
            out.append(_effects(ds, m, dims))
            out += [_interaction(ds, m, a, b) for a in dims for b in dims if a != b]
    out += _breakdown_sentences(ds, dims)
    out += _population_sentences(ds, study)
    return list(dict.fromkeys(s for s in out if s))          # each sentence once


def _along(ds, var: str, dim: str) -> tuple[np.ndarray, np.ndarray, str]:
    """Mean of ``var`` over everything but ``dim``; the axis values and their name."""
    mean, _ = plots.spread(ds[var], [dim])
    x, name = plots.axis_values(ds, dim)
    return np.atleast_1d(mean.values), x, name


def _trend(ds, var: str, dim: str) -> str:
    y, x, name = _along(ds, var, dim)
    if not np.isfinite(y[[0, -1]]).all():
        return ""
    verb = "rises" if y[-1] > y[0] else "falls" if y[-1] < y[0] else "stays"
    shape = ""
    if len(y) > 2 and np.isfinite(y).all():
        inner = y[1:-1]                     # not monotone: name the extreme in between
        if verb == "rises" and inner.max() > y[-1] or verb == "falls" and inner.min() < y[-1]:
            k = int(np.argmax(y) if verb == "rises" else np.argmin(y))
            shape = f", passing {_v(y[k])} at {name} = {plots._fmt(x[k])} on the way"
    if verb == "stays" and np.ptp(y) == 0:
        return f"Mean {var} is {_v(y[0])} at every {name}."
    return (f"Mean {var} {verb} from {_v(y[0])} to {_v(y[-1])} as {name} goes "
            f"{plots._fmt(x[0])} → {plots._fmt(x[-1])} (averaged over observers, eyes and the "
            f"other axes){shape}.")


def _best_worst(ds, var: str) -> str:
    dims = plots.config_dims(ds)
    mean, _ = plots.spread(ds[var], dims)
    flat = np.atleast_1d(mean.transpose(*dims).values.ravel() if dims else mean.values)
    if len(flat) < 2 or not np.isfinite(flat).any() or np.nanmax(flat) == np.nanmin(flat):
        return ""
    labels = plots.config_labels(ds)
    lower_better = var in ("flip", "mse")
    best = int(np.nanargmin(flat) if lower_better else np.nanargmax(flat))
    worst = int(np.nanargmax(flat) if lower_better else np.nanargmin(flat))
    return (f"Best mean {var}: {_v(flat[best])} at {labels[best]}; worst: {_v(flat[worst])} at "
            f"{labels[worst]}.")


def _effects(ds, var: str, dims) -> str:
    """Which swept axis moves the metric most: the range of its mean along each axis."""
    if len(dims) < 2:
        return ""
    spans = {plots.axis_values(ds, d)[1]: float(np.nanmax(y) - np.nanmin(y))
             for d in dims for y in [_along(ds, var, d)[0]] if np.isfinite(y).any()}
    order = sorted(spans, key=lambda k: -spans[k])
    return (f"Of the swept axes, {order[0]} moves mean {var} most (by {_v(spans[order[0]])} over "
            "its range), then " + ", then ".join(f"{k} ({_v(spans[k])})" for k in order[1:]) + ".")


def _interaction(ds, var: str, a: str, b: str) -> str:
    """A trade-off: the best value of axis ``b`` for the metric differs between values of ``a``."""
    mean, _ = plots.spread(ds[var], [a, b])
    table = mean.transpose(a, b).values
    if not np.isfinite(table).any(axis=1).all():
        return ""
    lower_better = var in ("flip", "mse")
    filled = np.where(np.isfinite(table), table, np.inf if lower_better else -np.inf)
    best = np.argmin(filled, axis=1) if lower_better else np.argmax(filled, axis=1)
    if len(set(best.tolist())) < 2:
        return ""
    xa, na = plots.axis_values(ds, a)
    xb, nb = plots.axis_values(ds, b)
    return (f"The best {nb} for mean {var} depends on {na}: " + ", ".join(
        f"{plots._fmt(xb[j])} at {na} = {plots._fmt(xa[i])} ({_v(table[i, j])})"
        for i, j in enumerate(best)) + ".")


def _breakdown_sentences(ds, dims) -> list[str]:
    shares = plots.breakdown_means(ds)
    if not shares:
        return []
    names = list(shares)
    table = np.stack([shares[s] for s in names])            # (parts, configs)
    if not np.isfinite(table).any():
        return []
    top = np.nanargmax(np.nan_to_num(table, nan=-np.inf), axis=0)
    counts = {names[i][6:]: int((top == i).sum()) for i in range(len(names))}
    order = sorted(counts, key=lambda k: -counts[k])
    n = table.shape[1]
    labels = plots.config_labels(ds)

    def where(k):                 # name the configurations of a minority part (a few at most)
        idx = [c for c in range(n) if names[top[c]][6:] == k]
        return f" ({'; '.join(labels[c] for c in idx)})" if len(idx) <= 4 else ""

    out = [f"The {order[0]} part is the largest share of the error in {counts[order[0]]} of {n} "
           "configuration(s)" + "".join(f"; {k} in {counts[k]}{where(k)}" for k in order[1:]
                                        if counts[k]) + "."]
    total = np.nansum(table, axis=0)
    frac = {s[6:]: np.nansum(shares[s]) / np.nansum(total) for s in names if np.nansum(total) > 0}
    if frac:
        out.append("Over all configurations the parts make up " + ", ".join(
            f"{k} {100 * f:.0f} %" for k, f in sorted(frac.items(), key=lambda kv: -kv[1]))
            + " of the summed MSE.")
    for d in dims:
        for s in names:
            y, x, name = _along(ds, s, d)
            if np.isfinite(y[[0, -1]]).all() and abs(y[-1] - y[0]) > 1e-12:
                verb = "grows" if y[-1] > y[0] else "falls"
                out.append(f"The {s[6:]} part {verb} from {_v(y[0])} to {_v(y[-1])} as {name} "
                           f"goes {plots._fmt(x[0])} → {plots._fmt(x[-1])}.")
    return out


def _population_sentences(ds, study) -> list[str]:
    if study is None or ds.sizes["observer"] < 20:
        return []
    out = []
    for c in study.checks:
        if c.metric not in ds or "observer" not in ds[c.metric].dims:
            continue
        v = ds[c.metric].values.ravel()
        v = v[np.isfinite(v)]
        ok = np.ones(len(v), bool)
        if c.min is not None:
            ok &= v >= c.min
        if c.max is not None:
            ok &= v <= c.max
        bound = " and ".join(([f">= {c.min:g}"] if c.min is not None else [])
                             + ([f"<= {c.max:g}"] if c.max is not None else []))
        if len(v):
            out.append(_correlations(ds, c.metric))
            out.append(f"{100 * ok.mean():.1f} % of the {len(v)} eyes "
                       f"({ds.sizes['observer']} observers) have {c.metric} {bound} "
                       f"(median {c.metric} {_v(np.median(v))}, 5th–95th percentile "
                       f"{_v(np.percentile(v, 5))} – {_v(np.percentile(v, 95))}).")
    return out


def _correlations(ds, var: str) -> str:
    """Which observer quantity the metric follows most (Pearson r of the per-observer mean)."""
    m = ds[var].mean([d for d in ds[var].dims if d != "observer"], skipna=True).values
    r = {}
    for c, lab in plots.varied_quantities(ds):
        ok = np.isfinite(m)
        if ok.sum() > 2 and np.ptp(m[ok]) > 0:
            r[lab.split(" (")[0]] = float(np.corrcoef(ds[c].values[ok], m[ok])[0, 1])
    if not r:
        return ""
    order = sorted(r, key=lambda k: -abs(r[k]))
    return (f"Across observers, {var} follows {order[0]} most (r = {r[order[0]]:+.2f})"
            + "".join(f", then {k} ({r[k]:+.2f})" for k in order[1:]) + ".")


def _v(x) -> str:
    return f"{x:.4g}"


def _thresholds(study, metric: str) -> list[float]:
    if study is None:
        return []
    return [t for c in study.checks if c.metric == metric for t in (c.min, c.max)
            if t is not None]


# -- checks ----------------------------------------------------------------------------------
def check_rows(ds, study) -> list[list[str]]:
    """The study's checks and golden comparisons held by the engine
    (:func:`.checks.evaluate_checks`): ``[check, configuration, outcome, message]`` rows."""
    if study is None or not (study.checks or study.golden):
        return []
    from .checks import evaluate_checks

    return [[r.classname, r.name, "pass" if r.passed else "FAIL", r.message]
            for r in evaluate_checks(ds, study)]


# -- the page --------------------------------------------------------------------------------
def render_html(ds, study, figures, plot_dir: Path, out_dir: Path, notes=()) -> str:
    """The page's HTML text (images read from ``plot_dir``; ``notes``: sentences of the
    experiments' own sections, listed first among the findings)."""
    name = getattr(study, "name", None) or ds.attrs.get("study_name", "study")
    dims = plots.config_dims(ds)
    n_cfg = int(np.prod([ds.sizes[d] for d in dims])) if dims else 1
    body = [f"<h1>Study {_e(name)}</h1>",
            (f"<p>{n_cfg} configuration(s) × {ds.sizes['observer']} observer(s) × "
             f"{ds.sizes['eye']} eye(s); swept: {_e(', '.join(dims) or 'nothing')}. "
             f"{_e(_duration(ds))}</p>"),
            "<h2>Findings</h2><ul>" + "".join(f"<li>{_e(s)}</li>"
                                              for s in list(notes) + findings(ds, study))
            + "</ul>"]
    rows = check_rows(ds, study)
    if rows:
        failed = sum(r[2] != "pass" for r in rows)
        body.append(f"<h2>Checks</h2><p>{len(rows) - failed} of {len(rows)} passed.</p>"
                    + _table(["check", "configuration", "outcome", "why"], rows))
    body.append("<h2>Plots</h2>")
    for stem, caption in figures:
        data = base64.b64encode((plot_dir / f"{stem}.png").read_bytes()).decode()
        body.append(f'<figure><img alt="{_e(stem)}" src="data:image/png;base64,{data}">'
                    f"<figcaption>{_e(caption)} (<code>plots/{_e(stem)}.svg</code>)"
                    "</figcaption></figure>")
    body.append("<h2>Results per configuration</h2>" + _results_table(ds))
    body.append("<h2>Inputs</h2>" + _table(["input", "content digest"], _digests(ds, study)))
    body.append("<h2>Versions</h2>" + _table(["package", "version"], _versions(ds)))
    body.append(f"<h2>Study file</h2><pre>{_e(_study_text(study, out_dir))}</pre>")
    return _PAGE.format(title=_e(f"lfsim study {name}"), body="\n".join(body))


def _results_table(ds) -> str:
    dims = plots.config_dims(ds)
    ms = [m for m in metric_vars(ds) if not _claimed(m)]
    labels = plots.config_labels(ds)
    cols = {}
    for m in ms:
        mean, std = plots.spread(ds[m], dims)
        cols[m] = [np.atleast_1d(a.transpose(*dims).values.ravel() if dims else a.values)
                   for a in (mean, std)]
    per_cfg = [v for v in ("frames", "task_seconds") if v in ds]
    rows = []
    for k, lab in enumerate(labels):
        row = [lab] + [f"{_v(cols[m][0][k])} ± {_v(cols[m][1][k])}" if "observer" in ds[m].dims
                       else _v(cols[m][0][k]) for m in ms]
        row += [_v(np.atleast_1d(ds[v].transpose(*dims).values.ravel())[k]) for v in per_cfg]
        rows.append(row)
    return _table(["configuration"] + ms + per_cfg, rows)


def _duration(ds) -> str:
    parts = []
    if "task_seconds" in ds:
        t = np.nansum(ds["task_seconds"].values)
        parts.append(f"Tasks took {t:.1f} s in all")
        if "render_seconds" in ds:
            parts.append(f"{np.nansum(ds['render_seconds'].values):.1f} s of it rendering")
    for k in ("wall_seconds", "duration_seconds", "elapsed_seconds"):
        if k in ds.attrs:
            parts.append(f"the run {float(ds.attrs[k]):.1f} s wall-clock")
    return (", ".join(parts) + ".") if parts else "Run duration not recorded."


def _digests(ds, study) -> list[list[str]]:
    rows = [["brick store (content digest)", str(ds.attrs.get("store_digest", "not recorded"))],
            ["study (sha256 of its canonical JSON)",
             str(ds.attrs.get("study_digest", getattr(study, "digest", "not recorded")))]]
    if study is not None and hasattr(study, "display_for"):
        for label, config in zip(plots.config_labels(ds), study.configurations()):
            d = study.display_for(config).to_dict()
            text = json.dumps(d, sort_keys=True, separators=(",", ":"), default=str)
            rows.append([f"display dict of {label} (sha256)",
                         hashlib.sha256(text.encode()).hexdigest()])
    return rows


def _versions(ds) -> list[list[str]]:
    rows = [["lfsim", str(ds.attrs.get("lfsim_version", __version__))]]
    for p in PACKAGES:
        try:
            rows.append([p, version(p)])
        except PackageNotFoundError:
            rows.append([p, "not installed"])
    rows.append(["Dr.Jit backend", str(ds.attrs.get("backend", "not recorded"))])
    return rows


def _study_text(study, out_dir: Path) -> str:
    for p in (out_dir / "study.toml", getattr(study, "path", None)):
        if p is not None and Path(p).is_file():
            return Path(p).read_text("utf-8")
    return json.dumps(getattr(study, "document", {}), indent=2, default=str)


def _table(head, rows) -> str:
    h = "".join(f"<th>{_e(c)}</th>" for c in head)
    b = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{b}</tbody></table>"


def _e(x) -> str:
    return html.escape(str(x))


_PAGE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<link rel="icon" href="data:,">
<style>
body {{ font-family: sans-serif; max-width: 1100px; margin: 1em auto; padding: 0 1em; }}
table {{ border-collapse: collapse; margin: 0.5em 0; font-size: 0.85em; }}
th, td {{ border: 1px solid #bbb; padding: 0.2em 0.5em; text-align: left; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; }}
figcaption {{ font-size: 0.85em; color: #444; }}
pre {{ background: #f4f4f4; padding: 0.6em; overflow-x: auto; font-size: 0.8em; }}
</style></head>
<body>
{body}
</body></html>
"""
