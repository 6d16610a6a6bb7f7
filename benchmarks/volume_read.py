"""Memory and time of streamed region reads of VTK-written files (prints JSON).

Writes one ``N³`` uint8 volume (smooth values, so it compresses like a scan) as ``.vti`` (raw
appended, zlib, LZ4, base64 inline) and ``.mhd`` with VTK, then, in a fresh process per file,
opens it with :func:`lfsim.volume.open.open_volume` and reads it in z-slabs of 16 slices; for
contrast, ``pyvista.read`` loads the zlib file whole. Reports the peak resident memory of the
open and of the reads, each above the resident memory before it (``VmHWM``, reset through
``/proc/self/clear_refs``: Linux), their times, and whether the voxels equal the written volume.

    python benchmarks/volume_read.py [--n 384]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import hashlib, json, sys, time
import numpy as np
import pyvista as pv
from lfsim.volume.open import open_volume

def peak_reset():  # resident memory now (MiB), and the peak (VmHWM) reset to it
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
    return hwm()

def hwm():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return int(line.split()[1]) / 1024

path, digest, how = sys.argv[1], sys.argv[2], sys.argv[3]
h, out = hashlib.sha256(), {"how": how}
base = peak_reset()
t0 = time.perf_counter()
if how == "whole":  # the contrast: pyvista.read loads every voxel
    h.update(np.asarray(pv.read(path).point_data["v"]))
    out.update(load_s=time.perf_counter() - t0, peak_mib=hwm() - base)
else:
    src = open_volume(path)
    out.update(open_s=time.perf_counter() - t0, open_peak_mib=hwm() - base)
    base = peak_reset()
    t0 = time.perf_counter()
    nz, ny, nx = src.shape
    for z in range(0, nz, 16):
        h.update(src.read(slice(z, z + 16), slice(0, ny), slice(0, nx)))
    out.update(read_s=time.perf_counter() - t0, read_peak_mib=hwm() - base,
               slab_mib=16 * ny * nx / 2**20,
               slabbed_by_pread=getattr(src, "_raw", None) is not None)
out["same"] = h.hexdigest() == digest
print(json.dumps(out))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=384)
    n = ap.parse_args().n
    import hashlib

    import numpy as np
    import pyvista as pv
    import vtk

    z, y, x = np.mgrid[0:n, 0:n, 0:n].astype(np.float32) / n
    vol = (127.5 * (1 + np.sin(7 * x) * np.cos(5 * y) * np.sin(3 * z))).astype(np.uint8)
    del x, y, z
    digest = hashlib.sha256(vol.tobytes()).hexdigest()
    img = pv.ImageData(dimensions=(n, n, n))
    img.point_data["v"] = vol.ravel()
    out = {"n": n, "volume_mib": vol.nbytes / 2**20, "files": {}}
    with tempfile.TemporaryDirectory() as tmp:
        cases = {}
        for name, mode, comp in [("appended_raw", "Appended", "None"),
                                 ("appended_zlib", "Appended", "ZLib"),
                                 ("appended_lz4", "Appended", "LZ4"),
                                 ("inline_base64_zlib", "Binary", "ZLib")]:
            w = vtk.vtkXMLImageDataWriter()
            w.SetInputData(img)
            w.SetFileName(str(Path(tmp) / f"{name}.vti"))
            getattr(w, f"SetDataModeTo{mode}")()
            w.EncodeAppendedDataOff()
            getattr(w, f"SetCompressorTypeTo{comp}")()
            w.Write()
            cases[f"{name}.vti"] = Path(tmp) / f"{name}.vti"
        w = vtk.vtkMetaImageWriter()
        w.SetInputData(img)
        w.SetFileName(str(Path(tmp) / "v.mhd"))
        w.SetCompression(False)
        w.Write()
        cases["raw.mhd"] = Path(tmp) / "v.mhd"
        del img, vol
        runs = [(name, path, "slabs") for name, path in cases.items()]
        runs.append(("appended_zlib.vti (pyvista.read, whole)", cases["appended_zlib.vti"],
                     "whole"))
        for name, path, how in runs:
            r = subprocess.run([sys.executable, "-c", CHILD, str(path), digest, how],
                               capture_output=True, text=True, check=True)
            out["files"][name] = {"file_mib": sum(p.stat().st_size for p in Path(tmp).glob(
                path.stem + ".*")) / 2**20, **json.loads(r.stdout)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
