"""Perceived quality as a CI gate: thresholds and golden references -> pass/fail and JUnit XML.

A :class:`~.spec.Check` is held per configuration: ``over='all'`` needs every eye's value within
the bounds (a missing value, NaN, fails: nothing was measured), ``over='mean'`` the mean over
observers and eyes. A golden reference (a ``results.csv`` of an earlier run, its sha256 checked
when the study is read) is held per configuration and metric: every eye within ``atol`` of the
reference's value. Each of these is one JUnit ``testcase``; ``lfsim study --check`` and
``lfsim observe --min-psnr ...`` exit with status 1 when any fails.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class CheckResult:
    """One JUnit test case: ``classname`` groups (the check), ``name`` the case (the configuration
    or the eye), ``message`` says what failed (empty when it passed)."""

    classname: str
    name: str
    passed: bool
    message: str = ""


def bounds_message(values: np.ndarray, lo, hi, labels) -> str:
    """Why ``values`` (one per label) break ``[lo, hi]``: the worst one named; empty if none."""
    v = np.asarray(values, np.float64).ravel()
    bad = np.isnan(v)
    if lo is not None:
        bad |= v < lo
    if hi is not None:
        bad |= v > hi
    if not bad.any():
        return ""
    k = int(np.flatnonzero(bad)[0])
    if not np.isnan(v).any():
        gap = np.where(bad, np.maximum((lo - v) if lo is not None else -np.inf,
                                       (v - hi) if hi is not None else -np.inf), -np.inf)
        k = int(np.argmax(gap))
    what = "no value (nothing measured)" if math.isnan(v[k]) else f"{v[k]:.6g}"
    return f"{int(bad.sum())} of {v.size} out of bounds; worst {labels[k]}: {what}"


def evaluate_checks(ds, spec) -> list[CheckResult]:
    """Every check and golden comparison of ``spec`` on the finished Dataset ``ds``."""
    cdims = list(ds.attrs["config_dims"]) if "config_dims" in ds.attrs else []
    configs = _config_points(ds, cdims)
    out = []
    for check in spec.checks:
        var = ds[check.metric]
        for point, label in configs:
            v = var.isel(point).values
            labels = _eye_labels(ds, var.isel(point).dims)
            if check.over == "mean":
                v, labels = np.array([np.nanmean(v) if np.isfinite(v).any() else np.nan]), ["mean"]
            msg = bounds_message(v, check.min, check.max, labels)
            out.append(CheckResult(check.label, label, not msg, msg))
    if spec.golden is not None:
        out += _golden(ds, spec.golden, cdims, configs)
    return out


def _golden(ds, golden, cdims, configs) -> list[CheckResult]:
    import pandas as pd

    ref = pd.read_csv(golden.file)
    keys = cdims + ["observer", "eye"]
    missing = [k for k in keys + list(golden.metrics) if k not in ref.columns]
    if missing:
        return [CheckResult(f"golden {golden.file.name}", "columns", False,
                            f"the golden file lacks column(s) {', '.join(missing)}")]
    here = ds[list(golden.metrics)].to_dataframe().reset_index()
    for k in keys:                                        # compare keys as text (CSV round trip)
        here[k], ref[k] = here[k].astype(str), ref[k].astype(str)
    merged = here.merge(ref, on=keys, how="left", suffixes=("", "_golden"))
    out = []
    for m in golden.metrics:
        for point, label in configs:
            sel = np.ones(len(merged), bool)
            for d, i in point.items():
                sel &= merged[d].to_numpy() == str(ds[d].values[i])
            rows = merged[sel]
            diff = np.abs(rows[m].to_numpy(float) - rows[f"{m}_golden"].to_numpy(float))
            labels = [f"observer {o} eye {e}" for o, e in zip(rows["observer"], rows["eye"])]
            msg = bounds_message(diff, None, golden.atol[m], labels)
            out.append(CheckResult(f"golden {m} within {golden.atol[m]:g}", label, not msg,
                                   msg and f"|{m} - golden| {msg}"))
    return out


def _config_points(ds, cdims) -> list[tuple[dict, str]]:
    """``({dim: index}, label)`` of every configuration, C order."""
    shape = tuple(ds.sizes[d] for d in cdims)
    out = []
    for flat in range(int(np.prod(shape)) if shape else 1):
        idx = np.unravel_index(flat, shape) if shape else ()
        point = {d: int(i) for d, i in zip(cdims, idx)}
        label = ", ".join(f"{d}={ds[d].values[i]}" for d, i in point.items()) or "base"
        out.append((point, label))
    return out


def _eye_labels(ds, dims) -> list[str]:
    if dims == ("observer", "eye"):
        return [f"observer {o} eye {e}" for o in ds["observer"].values for e in ds["eye"].values]
    if dims == ("observer",):
        return [f"observer {o}" for o in ds["observer"].values]
    return ["configuration"]


def write_junit(path, suite: str, results: list[CheckResult]) -> Path:
    """A JUnit XML file of ``results`` (one ``testsuite``), written atomically."""
    from .._atomic import atomic_write

    root = ET.Element("testsuites")
    failures = sum(not r.passed for r in results)
    ts = ET.SubElement(root, "testsuite", name=suite, tests=str(len(results)),
                       failures=str(failures), errors="0")
    for r in results:
        case = ET.SubElement(ts, "testcase", classname=r.classname, name=r.name)
        if not r.passed:
            ET.SubElement(case, "failure", message=r.message).text = r.message
    tree = ET.ElementTree(root)
    ET.indent(tree)
    return atomic_write(Path(path), lambda tmp: tree.write(tmp, encoding="utf-8",
                                                            xml_declaration=True))


def summary(results: list[CheckResult]) -> str:
    failed = [r for r in results if not r.passed]
    if not failed:
        return f"all {len(results)} checks passed"
    first = failed[0]
    return (f"{len(failed)} of {len(results)} checks failed; first: {first.classname} "
            f"[{first.name}]: {first.message}")
