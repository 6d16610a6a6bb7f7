"""Out-of-bounds reads in kernels are detected, every time (issue 18).

These tests run with Dr.Jit's debug mode (the ``jit_debug`` fixture of ``tests/conftest.py``):
every gather checks its index, and an out-of-range one returns 0 and logs ``drjit.gather():
out-of-bounds read ...`` to stderr, which the conftest hook turns into a test failure. They check
that mechanism (the flag is on, the message appears for a past-the-end gather, also inside a loop
kernel, and a test that reads past the end fails), that the pre-integration lookup, whose last
cell ``[u_{N−2}, u_{N−1}]`` is where an off-by-one would read node ``N``, stays in bounds at and
beyond both table ends, and that the ray caster's gathers (octree index, atlas, tables) stay in
bounds for rays that start inside, graze and miss the volume.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import drjit as dr
import numpy as np
import pytest

from lfsim.renderer import PreintegratedTF, TransferFunction


pytestmark = pytest.mark.usefixtures("jit_debug")


def test_debug_mode_is_on():
    assert dr.flag(dr.JitFlag.Debug)


def test_past_the_end_gather_is_reported(m, capfd):
    table = m.Float(np.arange(10, dtype=np.float32))
    out = dr.gather(m.Float, table, m.UInt32([0, 9, 10]))
    dr.eval(out)
    assert "out-of-bounds" in capfd.readouterr().err
    np.testing.assert_array_equal(np.array(out), [0, 9, 0])


def test_past_the_end_gather_in_a_loop_kernel_is_reported(m, capfd):
    table = m.Float(np.arange(10, dtype=np.float32))

    def body(i, acc):
        return i + 1, acc + dr.gather(m.Float, table, i)

    _, acc = dr.while_loop((m.UInt32(0), m.Float(0)), lambda i, acc: i < 11, body)
    dr.eval(acc)
    assert "out-of-bounds" in capfd.readouterr().err
    assert float(np.array(acc)[0]) == 45.0


def test_a_test_that_reads_past_the_end_fails(tmp_path):
    """End to end: the conftest fixture fails a test whose kernel reads one element too far."""
    shutil.copy(Path(__file__).parents[1] / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_oob.py").write_text(
        "import drjit as dr\nfrom drjit.llvm import Float, UInt32\n\n"
        "def test_reads_past_the_end():\n"
        "    dr.eval(dr.gather(Float, Float([1.0, 2.0]), dr.arange(UInt32, 3)))\n\n"
        "def test_reads_in_bounds():\n"
        "    dr.eval(dr.gather(Float, Float([1.0, 2.0]), dr.arange(UInt32, 2)))\n")
    p = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA",
                        str(tmp_path)], cwd=tmp_path, capture_output=True, text=True, check=False,
                       env=dict(os.environ, LFSIM_JIT_DEBUG="1"))
    assert p.returncode == 1, p.stdout + p.stderr
    assert "Dr.Jit out-of-bounds access" in p.stdout, p.stdout
    assert "PASSED test_oob.py::test_reads_in_bounds" in p.stdout
    assert "test_reads_past_the_end" in p.stdout and "1 passed" in p.stdout, p.stdout


@pytest.mark.parametrize("resolution", [2, 3, 64])
def test_preintegration_lookup_stays_in_bounds(m, capfd, resolution):
    """Segments ending at u = 0, u = 1 exactly, just inside and beyond both ends: no table read
    falls outside the N-node tables, and the end values come back (not the 0 of a bad read)."""
    tf = TransferFunction.from_dict({"extinction": [[0.0, 3.0], [1.0, 7.0]],
                                     "color": [[0.0, 0.5, 0.5, 0.5]],
                                     "importance": [[0.0, 0.2], [1.0, 0.6]],
                                     "refraction": [[0.0, 1.2], [1.0, 1.4]]})
    ptf = PreintegratedTF.bind(tf, resolution=resolution, value_range=(0.0, 1.0))
    u0 = np.array([0.5, 1.0, 1.0, 2.0, 0.0, -1.0, 0.999999, 1.0])
    u1 = np.array([1.0, 1.0, 1.5, 1.0, 0.0, 0.0, 1.0, 0.999999])
    ca, alpha, imp, ior = ptf.segment(m.Float(u0), m.Float(u1), m.Float(1e-3))
    dr.eval(ca, alpha, imp, ior)
    assert "out-of-bounds" not in capfd.readouterr().err
    imp, ior = np.array(imp), np.array(ior)
    np.testing.assert_allclose(imp[[1, 2, 3]], 0.6, rtol=1e-5)       # held end value beyond u = 1
    np.testing.assert_allclose(ior[[1, 2, 3]], 1.4, rtol=1e-5)
    np.testing.assert_allclose(imp[[4, 5]], 0.2, rtol=1e-5)


@pytest.mark.parametrize("level", [0, "root"])
def test_ray_caster_reads_stay_in_bounds(m, capfd, neghip_store, level):
    """One frame with cameras inside, at the corner of and beside the volume (rays that start in
    a brick, graze its faces and edges, and miss), with the finest and the one-brick cut: no
    gather of the octree index, the atlas or the tables leaves its array."""
    from lfsim.renderer.camera import PinholeCamera
    from lfsim.renderer.incore import full_cut_keys, load_cut
    from lfsim.renderer.kernel.raycaster import RayCaster
    from lfsim.renderer.rays import VolumeGeometry

    store = neghip_store
    level = store.layout.levels - 1 if level == "root" else level
    geometry = VolumeGeometry.centred(store.layout.shape)
    cut = load_cut(store, full_cut_keys(store.layout, level), m)
    tf = PreintegratedTF.bind(TransferFunction.preset("transparent"), value_range=store.value_range)
    images = []
    for position in ((0.0, 0.0, 0.1), (0.5, 0.5, 0.5), (0.0, 0.0, 1.5), (0.9, 0.0, 0.0)):
        cam = PinholeCamera(position=position, width=16, height=12, fov_y_deg=90.0)
        out = RayCaster().render(cam.rays(m), cut.index, cut.atlas, tf, geometry)
        images.append(np.asarray(out.rgba.w))
    assert "out-of-bounds" not in capfd.readouterr().err
    assert max(float(i.max()) for i in images) > 0.05          # the frames did hit the volume
