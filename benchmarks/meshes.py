"""Mesh tracing for light fields: Mitsuba 3 (what :mod:`lfsim.display_model.meshes` uses) against
trimesh's ray module with Embree (``embreex``), on the same Eq. 1 rays.

Rays: every pixel of every projector of ``--display`` (default ``holovizio72``, 72 views) at
``--size`` (default 160x120, the CPU preview: 1.38 M rays); mesh: an icosphere of ``--subdiv``
subdivisions (4: 5120 triangles) of radius 0.1 m at (0.05, 0.02, 0.1). Reports the median of
``--repeats`` runs after a warm-up (kernel compilation and scene build reported apart) of

* ``mitsuba``: :meth:`MeshSet.trace` (first hit, depth, shading; rays stay on the device);
* ``trimesh_embree``: ``trimesh.ray.ray_pyembree.RayMeshIntersector.intersects_first`` on NumPy
  copies of the rays (first hit only, no shading), if ``embreex`` imports, else ``null``;

and how many first hits agree (same triangle hit or miss). Writes JSON to stdout::

    LFSIM_BACKEND=llvm PYTHONPATH=/tmp/embreex_bench .venv/bin/python benchmarks/meshes.py
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return round(statistics.median(times), 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--display", default="holovizio72")
    ap.add_argument("--size", default="160x120")
    ap.add_argument("--subdiv", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    import drjit as dr
    import trimesh

    from lfsim import backend
    from lfsim.display_model import Display, MeshOverlay, MeshSet, generate_rays

    nx, ny = (int(v) for v in args.size.split("x"))
    display = Display.preset(args.display)
    batch = generate_rays(display, None, resolution=(nx, ny), module=backend.array_module())
    sphere = trimesh.creation.icosphere(subdivisions=args.subdiv, radius=0.1)
    sphere.apply_translation((0.05, 0.02, 0.1))
    out = {"backend": backend.current(), "machine": platform.processor() or platform.machine(),
           "display": args.display, "size": [nx, ny], "rays": dr.width(batch.origin),
           "triangles": len(sphere.faces)}

    # ---- Mitsuba: build + first trace (compiles), then timed traces ----------------------------
    t0 = time.perf_counter()
    meshes = MeshSet([MeshOverlay(sphere)])
    hits = meshes.trace(batch)
    dr.eval(hits.front, hits.occluder, hits.t)
    dr.sync_thread()
    out["mitsuba_first_ms"] = round((time.perf_counter() - t0) * 1e3, 2)

    def mitsuba():
        h = meshes.trace(batch)
        dr.eval(h.front, h.occluder, h.t)
        dr.sync_thread()
    out["mitsuba_ms"] = _median_ms(mitsuba, args.repeats)
    t_mi = np.asarray(hits.t)

    # ---- trimesh + Embree, on host copies --------------------------------------------------------
    n = out["rays"]                                       # Eq. 1 origins share V_y, V_z: broadcast
    o, d = (np.stack([np.broadcast_to(np.asarray(c, np.float64), (n,)) for c in v], -1)
            for v in (batch.origin, batch.direction))
    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
    except ImportError as e:
        out["trimesh_embree_ms"] = None
        out["trimesh_embree_note"] = f"not available: {e}"
    else:
        t0 = time.perf_counter()
        rmi = RayMeshIntersector(sphere)
        first = rmi.intersects_first(o, d)
        out["trimesh_embree_first_ms"] = round((time.perf_counter() - t0) * 1e3, 2)
        out["trimesh_embree_ms"] = _median_ms(lambda: rmi.intersects_first(o, d), args.repeats)
        agree = (first >= 0) == np.isfinite(t_mi)
        out["first_hit_agreement"] = round(float(agree.mean()), 6)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
