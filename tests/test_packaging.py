"""``pip install lfsim`` could publish this (issue 14): the sdist carries the demo volume with its
notices, the display and TF presets, the scene files and FORMAT.md; the wheel the presets (the
package data the code loads); the metadata has classifiers, keywords, an SPDX license and
version ranges, not exact pins.

Built offline (``python -m build --no-isolation``, the venv's setuptools) from a copy of the
source files, so the shared checkout gets no ``build/`` or ``*.egg-info`` from the test.
"""

from __future__ import annotations

import email
import importlib.util
import shutil
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow,      # about 15 s: setuptools copies every file twice
              pytest.mark.skipif(importlib.util.find_spec("build") is None,
                                 reason="needs the 'build' package (pip install build)")]

#: what a user of the sdist needs beside the code (``lfsim-0.1.0/`` prefix left off)
SDIST_MUST_HOLD = ["FORMAT.md", "README.md", "MANIFEST.in", "data/embryo/embryo.slc",
                   "data/embryo/README.md", "data/embryo/VTKData_Copyright.txt",
                   "data/embryo/pyvista_vtk-data_LICENSE_Apache-2.0.txt",
                   "lfsim/display_model/presets/holovizio72.toml",
                   "lfsim/display_model/presets/small.toml",
                   "lfsim/renderer/tf/presets/moderately_opaque.toml",
                   "lfsim/renderer/tf/presets/mri_head.toml", "lfsim/cli.py"]


@pytest.fixture(scope="module")
def dist(tmp_path_factory):
    """``(sdist members, wheel members, wheel METADATA)`` of a build of the source files."""
    src = tmp_path_factory.mktemp("src")
    skip = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for name in ("pyproject.toml", "README.md", "FORMAT.md", "MANIFEST.in"):
        shutil.copy2(ROOT / name, src / name)
    for folder in ("lfsim", "data/embryo", "experiments/scenes"):
        if (ROOT / folder).is_dir():
            shutil.copytree(ROOT / folder, src / folder, ignore=skip)
    out = tmp_path_factory.mktemp("dist")
    r = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--sdist", "--wheel",
                        "-o", str(out), str(src)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "License classifiers are deprecated" not in r.stdout + r.stderr
    assert "`project.license` as a TOML table is deprecated" not in r.stdout + r.stderr
    (sdist,), (wheel,) = out.glob("*.tar.gz"), out.glob("*.whl")
    with tarfile.open(sdist) as t:
        members = {m.name.split("/", 1)[1] for m in t.getmembers() if "/" in m.name}
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        meta = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    return members, names, email.message_from_string(meta)


def test_sdist_holds_the_demo_data_presets_and_format(dist):
    members, _, _ = dist
    missing = [f for f in SDIST_MUST_HOLD if f not in members]
    assert not missing, missing
    assert {f"experiments/scenes/{p.name}" for p in (ROOT / "experiments/scenes").glob("*.toml")
            } <= members
    assert not any("__pycache__" in m or m.endswith(".pyc") for m in members)
    # the demo volume arrives whole (not a Git LFS pointer, not truncated)
    assert (ROOT / "data/embryo/embryo.slc").stat().st_size > 1_000_000


def test_wheel_holds_the_presets_the_code_loads(dist):
    _, names, _ = dist
    for folder in ("lfsim/display_model/presets", "lfsim/renderer/tf/presets"):
        shipped = {f"{folder}/{p.name}" for p in (ROOT / folder).glob("*.toml")}
        assert shipped and shipped <= names, shipped - names
    assert any(n.endswith("licenses/data/embryo/VTKData_Copyright.txt") for n in names)


def test_metadata_classifiers_license_and_ranges(dist):
    _, _, meta = dist
    classifiers = meta.get_all("Classifier")
    assert "Programming Language :: Python :: 3.11" in classifiers
    assert any(c.startswith("Topic :: Scientific/Engineering") for c in classifiers)
    assert not any(c.startswith("License ::") for c in classifiers)   # PEP 639: SPDX instead
    assert meta["License-Expression"] == "BSD-3-Clause"
    assert "light field" in meta["Keywords"]
    requires = [Requirement(r) for r in meta.get_all("Requires-Dist")]
    pinned = [str(r) for r in requires if any(s.operator in ("==", "===") for s in r.specifier)]
    assert not pinned, pinned
    by_name = {r.name.lower(): r.specifier for r in requires if r.marker is None}
    # the frozen-kernel API: one Dr.Jit minor series, and the Mitsuba that pins it
    assert "1.5.3" in by_name["drjit"] and "1.6.0" not in by_name["drjit"]
    assert "3.9.4" in by_name["mitsuba"] and "3.10.0" not in by_name["mitsuba"]
    # no link out of the project (it has no public home yet)
    assert meta.get_all("Project-URL") is None
