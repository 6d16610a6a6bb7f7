"""Smoke tests of every script in benchmarks/ and experiments/: each answers ``--help``, and each
that can run on the CPU in seconds runs at a tiny size, exits 0 and (benchmarks) prints one JSON
document. They catch a script broken by an API change; the numbers are not checked.

Times on the shared 2-core CPU (load ~10, LLVM): the ``--help`` runs ~0.1 s each and the fast runs
2-9 s each, 86 s of wall time together (24 s of CPU); the ``slow`` ones 7-20 s each, 86 s
together. Help only: mutation.py
(minutes of test runs), preprocess.py (GB-sized stores), study.py (37 s at --size tiny),
experiments/demo.py and error_breakdown.py (run by test_demo.py and
test_error_breakdown_experiment.py), demo_broken.py (28 s; needs the demo's display).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(p.relative_to(REPO).as_posix() for d in ("benchmarks", "experiments")
                 for p in (REPO / d).glob("*.py") if p.name != "__init__.py")

STORE = "{store}"           # replaced by the path of a small neghip brick store
# script -> arguments of a tiny run (neghip 66³ and the 'small' display wherever a script takes them)
FAST = {
    "benchmarks/visibility.py": ["--repeats", "1"],
    "benchmarks/render_kernel.py": ["--width", "16", "--height", "12", "--repeat", "1",
                                    "--presets", "transparent"],
    "benchmarks/meshes.py": ["--display", "small", "--size", "16x12", "--subdiv", "1",
                             "--repeats", "1"],
    "benchmarks/zoom.py": ["--factors", "2", "--region", "16", "--reads", "1"],
    "benchmarks/volume_read.py": ["--n", "32"],
    "benchmarks/faults_kill.py": ["--volume", "neghip", "--kills", "1", "--workers", "1"],
    "benchmarks/faults_corrupt.py": ["--volume", "neghip", "--brick", "8", "--trials", "1",
                                     "--size", "16x12"],
    "benchmarks/hpo_lod.py": ["--volume", "neghip", "--display", "small", "--views", "0",
                              "--size", "8x6", "--repeat", "1", "--placements", "fit"],
    "benchmarks/render.py": ["--store", STORE, "--size", "16x12", "--repeats", "1",
                             "--tf", "transparent"],
    "benchmarks/render_profile.py": ["--store", STORE, "--size", "16x12", "--repeats", "1",
                                     "--tf", "transparent"],
    "benchmarks/vtk_compare.py": ["--volume", "neghip", "--sizes", "16x12", "--repeats", "1",
                                  "--tf-points", "16"],
    "benchmarks/culling.py": ["--volume", "neghip", "--brick", "8", "--size", "16x12",
                              "--invisible-frames", "1", "--cache-mb", "600"],
}
SLOW = {
    "benchmarks/observer.py": ["--width", "32", "--height", "18", "--batch", "1",
                               "--repeats", "1"],
    "benchmarks/lightfield.py": ["--volume", "neghip", "--display", "small", "--size", "8x6",
                                 "--repeat", "1", "--brick", "16"],
    "benchmarks/mirror_split.py": ["--size", "8x6", "--image", "8x6", "--eye", "16x9",
                                   "--mitsuba-eye", "8x5", "--repeats", "1"],
    "benchmarks/illustrative.py": ["--store", STORE, "--size", "16x12", "--repeats", "1"],
    "benchmarks/sequence.py": ["--store", STORE, "--size", "16x9", "--lf-size", "8x6",
                               "--lf-views", "0", "--frames", "2", "--psnr-every", "1",
                               "--rss-frames", "0"],
}
GALLERY = ["--volume", "neghip", "--size", "16", "--only", "probe"]
# cluster.py starts several MPI jobs (tests/cluster runs the same code paths at tiny sizes)
HELP_ONLY = {"benchmarks/mutation.py", "benchmarks/preprocess.py", "benchmarks/study.py",
             "benchmarks/cluster.py",
             "experiments/demo.py", "experiments/error_breakdown.py", "experiments/demo_broken.py"}


def _run(script: str, args: list[str], timeout: float = 300) -> subprocess.CompletedProcess:
    # experiments/* import each other as the ``experiments`` package: run them as modules
    cmd = ([sys.executable, "-m", script[:-3].replace("/", ".")] if script.startswith("experiments/")
           else [sys.executable, script])
    env = {**os.environ, "LFSIM_BACKEND": os.environ.get("LFSIM_BACKEND", "llvm")}
    out = subprocess.run(cmd + args, cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, f"{' '.join(cmd + args)} exited {out.returncode}:\n{out.stderr[-3000:]}"
    return out


def test_every_script_is_covered():
    covered = set(FAST) | set(SLOW) | HELP_ONLY | {"experiments/gallery.py"}
    assert covered == set(SCRIPTS), "add the new script to a list above"


@pytest.mark.parametrize("script", SCRIPTS)
def test_help(script):
    assert "usage:" in _run(script, ["--help"], timeout=120).stdout


@pytest.fixture(scope="module")
def store_path(neghip_store) -> str:
    return str(neghip_store.path)


def _tiny(script, args, store_path):
    out = _run(script, [store_path if a == STORE else a for a in args])
    json.loads(out.stdout)               # one JSON document, nothing else on stdout


@pytest.mark.parametrize("script", FAST)
def test_tiny_run_prints_json(script, volumes_dir, store_path):
    _tiny(script, FAST[script], store_path)


@pytest.mark.slow
@pytest.mark.parametrize("script", SLOW)
def test_tiny_run_prints_json_slow(script, volumes_dir, store_path):
    _tiny(script, SLOW[script], store_path)


@pytest.mark.slow
def test_gallery_writes_its_sheet_and_record(volumes_dir, tmp_path):
    _run("experiments/gallery.py", GALLERY + ["--out", str(tmp_path)])
    assert (tmp_path / "gallery.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    record = json.loads((tmp_path / "gallery.json").read_text())
    assert "probe" in [r["row"] for r in record["rows"]] and record["volume"] == "neghip"
