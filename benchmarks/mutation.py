"""Mutation testing of the physics and store modules: do the tests catch plausible bugs?

Two parts, both run in a scratch copy of ``lfsim/`` and ``tests/`` (the working tree is never
touched; the copy is imported first through ``PYTHONPATH``):

1. **Named mutations** (``--named``, cheap, deterministic): the bugs planted by issue 18, each an
   exact text replacement in one module plus the test files that should catch it. Each is applied
   alone, its tests run, and it is *killed* when they fail. The unmutated copy must pass first.
2. **Tool run** (``--tool MODULE ...``, slow): ``cosmic-ray`` (``pip install cosmic-ray``, a
   benchmark-only dependency) generates every mutant of the given modules and runs the tests
   mapped to each module (``TESTS`` below, ``-x``, fail fast), on a seeded uniform sample of
   ``--sample`` mutants per module (cosmic-ray generates ~1000 for one of these modules).
   ``score`` = killed / sampled, where mutants that time out or that cosmic-ray could not run
   (``incompetent``) count as killed; ``score_competent`` leaves those out. Mutants inside type
   annotations of a module with ``from __future__ import annotations`` are dropped before sampling
   (``excluded_annotations``): such annotations are never evaluated, so ``float | None`` →
   ``float * None`` is equivalent by construction, not a gap in the tests. A mutant that makes
   the code raise (``float | float``: TypeError) fails its tests and counts as killed, as it
   would in any tool. Survivors are listed by line and operator. Before mutating, the exact test
   command is run on the unmutated copy (``cosmic-ray baseline``) and must pass.

Prints JSON and writes it to ``--out`` (default ``benchmarks/results/mutation_cpu.json``)::

    LFSIM_BACKEND=llvm .venv/bin/python benchmarks/mutation.py --named
    LFSIM_BACKEND=llvm .venv/bin/python benchmarks/mutation.py --named \
        --tool lfsim/store/bricking.py lfsim/renderer/tf/preintegration.py --sample 50

Not part of the default test run: a tool run over one module takes minutes to tens of minutes.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import platform
import random
import shlex
import shutil
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PYTEST = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-m", "not slow"]

#: test files that cover each module (the tool run's test command)
TESTS = {
    "lfsim/renderer/tf/preintegration.py": [
        "tests/renderer/tf/test_preintegration_quadrature.py",
        "tests/renderer/test_bounds.py::test_preintegration_lookup_stays_in_bounds",
        "tests/renderer/tf/test_preintegration.py"],
    "lfsim/store/bricking.py": ["tests/store/test_bricking.py", "tests/store/test_quantisation.py"] + [
        f"tests/store/test_build.py::test_{t}" for t in (
            "8bit_error_within_half_a_step", "uint8_bricks_reassemble_the_level_exactly",
            "apron_equals_neighbour_interior", "empty_filtering_keeps_every_brick_above_threshold",
            "summary_ranges_and_occupancy", "constant_bricks_are_not_divided_by",
            "downsample2_is_the_box_filter", "lossless_pyramid_matches_reference")],
    "lfsim/renderer/kernel/mimda.py": ["tests/renderer/kernel/test_mimda.py"],
    "lfsim/display_model/resolution.py": ["tests/display_model/test_resolution.py",
                                          "tests/display_model/test_resolution_mutants.py"],
    "lfsim/observer/diffuser.py": ["tests/observer/test_diffuser.py", "tests/observer/test_diffuser_mutants.py"],
    "lfsim/observer/metrics.py": ["tests/observer/test_metrics.py"],
}


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str           # module, relative to the repository
    old: str            # exact text, must occur once
    new: str
    effect: str


#: issue 18's planted bugs (the survivors and the two weak kills)
NAMED = [
    Mutation("preintegration_epsilon_1e-3", "lfsim/renderer/tf/preintegration.py",
             "EPSILON = 1e-4 ", "EPSILON = 1e-3 ",
             "segment averages of 1e-4 < |Δu| ≤ 1e-3 become point values (τ off by 0.144)"),
    Mutation("preintegration_lookup_past_the_end", "lfsim/renderer/tf/preintegration.py",
             "dr.minimum(dr.floor(x), float(n - 2))", "dr.minimum(dr.floor(x), float(n - 1))",
             "u = 1 reads node N, one past the table"),
    Mutation("bricking_scale_span_over_254", "lfsim/store/bricking.py",
             "scale = span / np.float32(255)", "scale = span / np.float32(254)",
             "8-bit steps 0.4 % larger, code 255 never used"),
    Mutation("diffuser_lobe_twice_as_wide", "lfsim/observer/diffuser.py",
             "return (2.0 * math.tan(math.radians(self.horizontal_fwhm_deg) / 2),",
             "return (4.0 * math.tan(math.radians(self.horizontal_fwhm_deg) / 2),",
             "the screen behaves as if the horizontal FWHM Φ were 2Φ"),
    Mutation("flip_reference_and_test_swapped", "lfsim/observer/metrics.py",
             "err, _, _ = flip_evaluator.evaluate(np.clip(r / s, 0, None).astype(np.float32),\n"
             "                                        np.clip(t / s, 0, None).astype(np.float32),",
             "err, _, _ = flip_evaluator.evaluate(np.clip(t / s, 0, None).astype(np.float32),\n"
             "                                        np.clip(r / s, 0, None).astype(np.float32),",
             "FLIP of a test image against the wrong reference"),
    Mutation("ssim_data_range_from_test_image", "lfsim/observer/metrics.py",
             "structural_similarity(t, r, data_range=_range(r, data_range),",
             "structural_similarity(t, r, data_range=_range(t, data_range),",
             "SSIM's dynamic range taken from the image under test"),
]
#: beyond the issue's list: the second guards it asked for
NAMED += [
    Mutation("display_footprint_phi_not_halved", "lfsim/display_model/lightfield.py",
             "2.0 * math.tan(display.phi / 2.0), \"screen\"", "2.0 * math.tan(display.phi), \"screen\"",
             "the renderer's s(z) grows with tan Φ instead of tan(Φ/2)"),
]
#: test files each named mutation is judged by (every file that covers its module)
NAMED_TESTS = {
    "lfsim/display_model/lightfield.py": ["tests/display_model/test_footprint_independent.py"],
    "lfsim/observer/diffuser.py": TESTS["lfsim/observer/diffuser.py"] + ["tests/observer/test_analytic.py"],
}


def make_scratch() -> Path:
    """Copy ``lfsim/`` and ``tests/`` (no caches) into a temporary directory; link ``data/``."""
    root = Path(tempfile.mkdtemp(prefix="lfsim-mutation-"))
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    for d in ("lfsim", "tests"):
        shutil.copytree(REPO / d, root / d, ignore=ignore)
    (root / "data").symlink_to(REPO / "data")
    shutil.copy(REPO / "pyproject.toml", root / "pyproject.toml")
    return root


def scratch_env(root: Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(root), LFSIM_BACKEND=os.environ.get("LFSIM_BACKEND", "llvm"))
    env.setdefault("LFSIM_SHARED_VOLUMES", str(REPO.parent / "shared" / "data" / "volumes"))
    return env


def run_tests(root: Path, tests: list[str], timeout: float) -> tuple[str, float, str]:
    """``('passed' | 'failed' | 'timeout', seconds, last line of output)``."""
    t0 = time.perf_counter()
    try:
        p = subprocess.run(PYTEST + tests, check=False, cwd=root, env=scratch_env(root), capture_output=True,
                           text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", time.perf_counter() - t0, ""
    lines = (p.stdout + p.stderr).strip().splitlines()
    return ("passed" if p.returncode == 0 else "failed"), time.perf_counter() - t0, \
        (lines[-1] if lines else "")


def check_scratch_is_imported(root: Path) -> None:
    out = subprocess.run([sys.executable, "-c", "import lfsim; print(lfsim.__file__)"], check=False, cwd=root,
                         env=scratch_env(root), capture_output=True, text=True).stdout.strip()
    if not out.startswith(str(root)):
        sys.exit(f"mutation: the scratch copy is not imported first (got {out})")


def run_named(root: Path, timeout: float, only=None) -> dict:
    results, baselines = [], {}
    for mut in [m for m in NAMED if not only or m.name in only]:
        tests = [t for t in NAMED_TESTS.get(mut.path) or TESTS[mut.path] if (root / t.split("::")[0]).exists()]
        path = root / mut.path
        original = path.read_text()
        if original.count(mut.old) != 1:
            results.append({"name": mut.name, "status": "not applicable (text not found once)"})
            continue
        key = tuple(tests)
        if key not in baselines:
            baselines[key] = run_tests(root, tests, timeout)[0]
        base = baselines[key]
        if base != "passed":
            results.append({"name": mut.name, "status": f"baseline {base}", "tests": tests})
            continue
        path.write_text(original.replace(mut.old, mut.new))
        try:
            outcome, seconds, last = run_tests(root, tests, timeout)
        finally:
            path.write_text(original)
        results.append({"name": mut.name, "module": mut.path, "effect": mut.effect, "tests": tests,
                        "status": "survived" if outcome == "passed" else "killed",
                        "seconds": round(seconds, 1), "pytest": last})
        print(f"{mut.name}: {results[-1]['status']} ({last})", file=sys.stderr)
    killed = sum(r["status"] == "killed" for r in results)
    return {"mutations": results, "killed": killed, "total": len(results)}


def annotation_spans(source: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """``((row, col), (end_row, end_col))`` of every annotation when the module defers them.

    Rows from 1, columns in characters (as cosmic-ray's parso positions; ``ast`` gives UTF-8
    byte offsets). Empty when annotations are evaluated (no ``from __future__ import
    annotations``): a mutant there raises at import and is a fair kill.
    """
    tree = ast.parse(source)
    if not any(isinstance(n, ast.ImportFrom) and n.module == "__future__"
               and any(a.name == "annotations" for a in n.names) for n in tree.body):
        return []
    lines = source.splitlines()

    def char_col(row: int, byte_col: int) -> int:
        return len(lines[row - 1].encode()[:byte_col].decode())

    spans = []
    for node in ast.walk(tree):
        anns = [node.returns] if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) else []
        anns += [node.annotation] if isinstance(node, (ast.arg, ast.AnnAssign)) else []
        spans += [((a.lineno, char_col(a.lineno, a.col_offset)),
                   (a.end_lineno, char_col(a.end_lineno, a.end_col_offset))) for a in anns if a is not None]
    return spans


def run_tool(root: Path, module: str, timeout: float, sample: int, seed: int) -> dict:
    """cosmic-ray over one module with its mapped tests; returns counts and the survivors.

    ``sample`` > 0 keeps that many of the generated mutants, drawn uniformly with ``seed``
    (cosmic-ray makes ~1000 for a 170-line numeric module, most of them operator swaps): an
    unbiased estimate of the score at a fraction of the time.
    """
    if shutil.which("cosmic-ray", path=str(Path(sys.executable).parent)) is None:
        return {"module": module, "status": "cosmic-ray not installed (pip install cosmic-ray)"}
    tests = [t for t in TESTS[module] if (root / t.split("::")[0]).exists()]
    base, _, last = run_tests(root, tests, timeout)
    if base != "passed":                         # every mutant would look killed
        return {"module": module, "tests": tests, "status": f"baseline {base}: {last}"}
    cfg, db = root / f"cr-{Path(module).stem}.toml", root / f"cr-{Path(module).stem}.sqlite"
    cmd = shlex.join(PYTEST + tests)
    cfg.write_text(f'[cosmic-ray]\nmodule-path = "{module}"\ntimeout = {timeout}\n'
                   f'excluded-modules = []\ntest-command = "{cmd}"\n\n'
                   '[cosmic-ray.distributor]\nname = "local"\n')
    cr = str(Path(sys.executable).parent / "cosmic-ray")
    env, t0 = scratch_env(root), time.perf_counter()
    # the test command exactly as cosmic-ray runs it must pass on the unmutated copy, else every
    # mutant would count as killed
    base = subprocess.run([cr, "baseline", str(cfg)], cwd=root, env=env, check=False,
                          capture_output=True, text=True)
    if base.returncode != 0:
        return {"module": module, "tests": tests, "status": "cosmic-ray baseline failed: "
                + (base.stdout + base.stderr).strip().splitlines()[-1][:300]}
    subprocess.run([cr, "init", str(cfg), str(db)], cwd=root, env=env, check=True, capture_output=True)
    with sqlite3.connect(db) as con:                 # keep a seeded uniform sample of the mutants
        # job ids are random UUIDs: order by the mutation itself so that a seed picks the same set
        rows = con.execute("SELECT job_id, start_pos_row, start_pos_col FROM mutation_specs ORDER BY "
                           "start_pos_row, start_pos_col, operator_name, occurrence").fetchall()
        spans = annotation_spans((root / module).read_text())
        in_annotation = {j for j, r, c in rows if any(a <= (r, c) < b for a, b in spans)}
        jobs = [j for j, _, _ in rows if j not in in_annotation]
        generated = len(rows)
        con.executemany("DELETE FROM mutation_specs WHERE job_id = ?", [(j,) for j in in_annotation])
        con.executemany("DELETE FROM work_items WHERE job_id = ?", [(j,) for j in in_annotation])
        if 0 < sample < len(jobs):
            drop = sorted(set(jobs) - set(random.Random(seed).sample(jobs, sample)))
            for table in ("mutation_specs", "work_items"):
                con.executemany(f"DELETE FROM {table} WHERE job_id = ?", [(j,) for j in drop])
    subprocess.run([cr, "exec", str(cfg), str(db)], cwd=root, env=env, check=True, capture_output=True)
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome
    with use_db(str(db), WorkDB.Mode.open) as work_db:
        done = work_db.completed_work_items
    counts: dict[str, int] = {}
    survivors = []
    for item, result in done:
        key = result.test_outcome.value if result.worker_outcome == WorkerOutcome.NORMAL \
            else result.worker_outcome.value
        counts[key] = counts.get(key, 0) + 1
        if result.worker_outcome == WorkerOutcome.NORMAL and result.test_outcome == TestOutcome.SURVIVED:
            spec = item.mutations[0]
            survivors.append(f"{module}:{spec.start_pos[0]} {spec.operator_name} #{spec.occurrence}")
    total = len(done)
    survived = len(survivors)
    return {"module": module, "tests": tests, "generated": generated,
            "excluded_annotations": len(in_annotation), "sampled": total,
            "sample_seed": seed if 0 < sample < len(jobs) else None, "survived": survived,
            "killed": total - survived, "score": round((total - survived) / total, 4) if total else None,
            # the same without mutants that do not even run (TypeError etc.: cosmic-ray's
            # "incompetent"), the stricter figure
            "score_competent": round(counts.get("killed", 0) / max(
                1, counts.get("killed", 0) + survived), 4),
            "outcomes": counts, "survivors": survivors, "seconds": round(time.perf_counter() - t0, 1)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--named", action="store_true", help="apply the named (issue 18) mutations")
    ap.add_argument("--only", nargs="*", metavar="NAME", help="named mutations to apply (default all)")
    ap.add_argument("--tool", nargs="*", default=[], choices=sorted(TESTS), metavar="MODULE",
                    help="run cosmic-ray over these modules")
    ap.add_argument("--sample", type=int, default=60, help="mutants per module (0: all)")
    ap.add_argument("--seed", type=int, default=18)
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per test run")
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "mutation_cpu.json")
    ap.add_argument("--keep", action="store_true", help="keep the scratch copy")
    args = ap.parse_args(argv)
    if not args.named and not args.tool:
        ap.error("give --named and/or --tool MODULE ...")
    root = make_scratch()
    try:
        check_scratch_is_imported(root)
        report = {"backend": os.environ.get("LFSIM_BACKEND", "llvm"), "host": platform.node(),
                  "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        if args.named:
            report["named"] = run_named(root, args.timeout, args.only)
        if args.tool:
            report["tool"] = {"name": "cosmic-ray", "modules": [run_tool(root, m, args.timeout, args.sample, args.seed)
                                                                for m in args.tool]}
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    text = json.dumps(report, indent=2, ensure_ascii=False)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
