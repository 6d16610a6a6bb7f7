"""lfsim's out-of-core renderer vs VTK's CPU ray caster, same volume, view and transfer function
(prints JSON).

VTK is a benchmark-only dependency here (the ``vtk`` wheel that pyvista brings); it renders
off-screen (EGL or OSMesa, whatever the wheel picks) with ``vtkFixedPointVolumeRayCastMapper``.

Matching the two
----------------
*Placement.* lfsim's :meth:`VolumeGeometry.centred` puts voxel ``i``'s centre at
``M (i + 0.5)`` (``M`` the voxel-to-world matrix); VTK's image data has its points at
``origin + i · spacing``, so ``spacing = diag M`` and ``origin = M (0.5, 0.5, 0.5)``.

*Camera.* Same position, focal point, view-up, and VTK's (vertical) ``ViewAngle`` = lfsim's
``fov_y_deg``. VTK's image rows go bottom-up; they are flipped before comparing.

*Transfer function.* lfsim integrates the extinction ``τ(u)`` (per model unit, longest edge = 1;
with ``size = 1`` that is one world metre) and the colour ``c(u)``, emission ``τ c`` (SPEC §3).
VTK's scalar opacity ``α(x)`` is the opacity of a slab ``ScalarOpacityUnitDistance = d`` thick
(VTK corrects it to its step ``Δ`` as ``1 − (1 − α)^(Δ/d)``), so ``α(x) = 1 − exp(−τ(u(x)) d)``,
``x = lo + u (hi − lo)`` with the store's ``value_range``; VTK interpolates ``α`` linearly
between points, so the TF is tabulated on ``--tf-points`` points (not just its control points).
Colour: the same ``c(u)`` table. Shading: Blinn–Phong with lfsim's ambient / diffuse / specular /
shininess and VTK's default headlight.

*Sampling.* VTK: ``AutoAdjustSampleDistances`` off (it would lower the sampling rate to meet an
interactive frame rate), ``SampleDistance`` one level-0 voxel, ``ImageSampleDistance`` 1 (one ray
per pixel), trilinear interpolation, 2 threads. lfsim: its defaults (one voxel of the leaf's
level per step, 1 voxel per pixel level of detail, pre-integration, early termination at 0.99).

*Quality.* ``psnr_db`` / ``ssim`` compare the timed (shaded) images; the two shading models
differ (VTK's fixed-point mapper lights quantised gradient directions from shading tables), so
``psnr_unshaded_db`` also compares both unshaded (lfsim ambient 1, VTK ``ShadeOff``), which
checks placement, camera, sampling and transfer function alone.

Steady frame
------------
VTK: ``RenderWindow.Render()`` after the first (which builds its gradient tables): the whole
volume is cast every frame, nothing is carried over. lfsim: ``VolumeRenderer.frame`` (working-set
update + kernel, synchronised) after :meth:`converge` (the cut no longer changes and nothing is
loading): the working set of that view, replayed frozen kernel. Neither time includes reading
the image back to NumPy. Repeats of the two (and of all sizes) are interleaved; medians and the
ratio of the best times are reported (on a shared machine the best is the least disturbed).

Usage::

    python benchmarks/vtk_compare.py [--volume data/embryo/embryo.slc] [--tf moderately_opaque]
        [--sizes 256x144,512x288,1024x576] [--repeats 5] [--out benchmarks/results/x.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def vtk_scene(volume: np.ndarray, geometry, tf, value_range, settings, camera, *, points: int):
    """A VTK render window (off-screen) showing ``volume`` as lfsim would: returns
    ``(render_window, renderer)``."""
    import vtk
    from vtk.util import numpy_support

    m = np.asarray(geometry.voxel_to_world, float)
    image = vtk.vtkImageData()
    image.SetDimensions(*volume.shape[::-1])
    image.SetSpacing(*np.diag(m)[:3])
    image.SetOrigin(*(m[:3, :3] @ np.full(3, 0.5) + m[:3, 3]))
    image.GetPointData().SetScalars(numpy_support.numpy_to_vtk(
        np.ascontiguousarray(volume).ravel(), deep=True))

    lo, hi = value_range
    u = np.linspace(0.0, 1.0, points)
    d = geometry.voxel_size                      # one voxel: α stays well below 1 per point
    alpha = 1.0 - np.exp(-tf.evaluate("extinction", u).ravel() * d)
    colour = tf.evaluate("color", u).reshape(points, 3)
    opacity, colours = vtk.vtkPiecewiseFunction(), vtk.vtkColorTransferFunction()
    for x, a, c in zip(lo + u * (hi - lo), alpha, colour):
        opacity.AddPoint(float(x), float(a))
        colours.AddRGBPoint(float(x), *(float(v) for v in c))
    prop = vtk.vtkVolumeProperty()
    prop.SetScalarOpacity(opacity)
    prop.SetScalarOpacityUnitDistance(d)
    prop.SetColor(colours)
    prop.SetInterpolationTypeToLinear()
    prop.ShadeOn()
    prop.SetAmbient(settings.ambient)
    prop.SetDiffuse(settings.diffuse)
    prop.SetSpecular(settings.specular)
    prop.SetSpecularPower(settings.shininess)

    mapper = vtk.vtkFixedPointVolumeRayCastMapper()
    mapper.SetInputData(image)
    mapper.SetAutoAdjustSampleDistances(0)
    mapper.SetSampleDistance(d)
    mapper.SetImageSampleDistance(1.0)
    mapper.SetNumberOfThreads(os.cpu_count() or 1)
    actor = vtk.vtkVolume()
    actor.SetMapper(mapper)
    actor.SetProperty(prop)

    renderer = vtk.vtkRenderer()
    renderer.SetBackground(*settings.background)
    renderer.AddVolume(actor)
    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.AddRenderer(renderer)
    window.SetSize(camera.width, camera.height)
    cam = renderer.GetActiveCamera()
    cam.SetPosition(*camera.position)
    cam.SetFocalPoint(*camera.target)
    cam.SetViewUp(*camera.up)
    cam.SetViewAngle(camera.fov_y_deg)
    renderer.ResetCameraClippingRange()
    return window, renderer


def unshaded_pair(case, settings) -> tuple[np.ndarray, np.ndarray]:
    """lfsim (ambient 1, no diffuse or specular, on the converged cut) and VTK (``ShadeOff``)
    images of a case: the transfer function and placement alone, without the shading models."""
    from dataclasses import replace

    from lfsim.renderer import RayCaster

    r, w, h = case["renderer"], *case["size"]
    caster = RayCaster(replace(settings, ambient=1.0, diffuse=0.0, specular=0.0))
    out = caster.render(case["rays"], r.ws.index, r.ws.cache.atlas, r.ptf, r.geometry)
    prop = case["window"].GetRenderers().GetFirstRenderer().GetVolumes().GetLastProp() \
        .GetProperty()
    prop.ShadeOff()
    case["window"].Render()
    theirs = vtk_image(case["window"])
    prop.ShadeOn()
    return out.image(w, h)[..., :3], theirs


def vtk_image(window) -> np.ndarray:
    """The window's RGB as ``(H, W, 3)`` float in [0, 1], row 0 at the top."""
    import vtk
    from vtk.util import numpy_support

    grab = vtk.vtkWindowToImageFilter()
    grab.SetInput(window)
    grab.SetInputBufferTypeToRGB()
    grab.ReadFrontBufferOff()
    grab.Update()
    out = grab.GetOutput()
    w, h, _ = out.GetDimensions()
    rgb = numpy_support.vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, 3)
    return rgb[::-1].astype(np.float32) / 255.0


VOLUMES = REPO.parent / "shared" / "data" / "volumes"


def volume_path(name: str) -> Path:
    """A volume file, or the name of one of the shared real volumes (``VOLUMES/NAME/NAME.npy``)."""
    path = Path(name)
    return path if path.exists() or path.suffix else VOLUMES / name / f"{name}.npy"


def build_store(path: Path, empty_below: float | None) -> tuple[Path, np.ndarray]:
    """An lfsim store of the volume at ``path`` in a temp dir, and its voxels ``(z, y, x)``."""
    from lfsim.store import BuildParams, preprocess
    from lfsim.volume import open_volume

    src = open_volume(volume_path(str(path)))
    out = Path(tempfile.mkdtemp()) / "volume.lfs"
    preprocess(src, out, BuildParams(empty_below=empty_below))
    return out, src.read(slice(None), slice(None), slice(None))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--volume", default=str(REPO / "data" / "embryo" / "embryo.slc"),
                    help="a volume file (any format lfsim opens), or a shared volume's name")
    ap.add_argument("--empty-below", type=float, default=12.0,
                    help="preprocessing: bricks entirely below this are empty (embryo: 12)")
    ap.add_argument("--tf", default="moderately_opaque")
    ap.add_argument("--sizes", default="256x144,512x288,1024x576")
    ap.add_argument("--eye", default="0.3,0.25,1.6")
    ap.add_argument("--fov-y", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--tf-points", type=int, default=256)
    ap.add_argument("--out", default=None, help="also write the JSON here")
    args = ap.parse_args()

    from lfsim import backend
    from lfsim.observer import psnr, ssim
    from lfsim.renderer import (PinholeCamera, RenderSettings, TransferFunction, View,
                                VolumeRenderer)

    m = backend.array_module()
    tf = TransferFunction.load(args.tf)
    store, volume = build_store(Path(args.volume), args.empty_below)
    settings = RenderSettings()
    eye = tuple(float(v) for v in args.eye.split(","))
    cases = []
    for size in args.sizes.split(","):
        w, h = (int(v) for v in size.split("x"))
        camera = PinholeCamera(position=eye, target=(0, 0, 0), fov_y_deg=args.fov_y,
                               width=w, height=h)
        r = VolumeRenderer(store, tf, settings=settings, module=m)
        rays, views = camera.rays(m), [View.of_camera(camera)]
        frames = r.converge(rays, views, max_frames=200)
        r.frame(rays, views)                                 # steady from here on
        window, _ = vtk_scene(volume, r.geometry, tf, r.store.value_range, settings, camera,
                              points=args.tf_points)
        window.Render()                                      # VTK's first frame builds tables
        cases.append({"size": [w, h], "renderer": r, "rays": rays, "views": views,
                      "window": window, "frames_to_converge": len(frames),
                      "lfsim_ms": [], "vtk_ms": []})
    for _ in range(args.repeats):                            # interleaved: sizes and renderers
        for c in cases:
            t0 = time.perf_counter()
            c["window"].Render()
            t1 = time.perf_counter()
            frame = c["renderer"].frame(c["rays"], c["views"])
            t2 = time.perf_counter()
            c["vtk_ms"].append((t1 - t0) * 1e3)
            c["lfsim_ms"].append((t2 - t1) * 1e3)
            c["last"] = frame
    results = []
    for c in cases:
        w, h = c["size"]
        mine = c["last"].output.image(w, h)[..., :3]
        theirs = vtk_image(c["window"])
        lf, vt = statistics.median(c["lfsim_ms"]), statistics.median(c["vtk_ms"])
        flat_mine, flat_theirs = unshaded_pair(c, settings)
        results.append({
            "size": c["size"], "lfsim_ms_median": round(lf, 2), "vtk_ms_median": round(vt, 2),
            "lfsim_over_vtk_time": round(lf / vt, 3),
            "lfsim_over_vtk_time_best": round(min(c["lfsim_ms"]) / min(c["vtk_ms"]), 3),
            "lfsim_ms": [round(v, 2) for v in c["lfsim_ms"]],
            "vtk_ms": [round(v, 2) for v in c["vtk_ms"]],
            "psnr_db": round(float(psnr(mine, theirs, data_range=1.0)), 2),
            "ssim": round(float(ssim(mine, theirs, data_range=1.0)), 4),
            "psnr_unshaded_db": round(float(psnr(flat_mine, flat_theirs, data_range=1.0)), 2),
            "frames_to_converge": c["frames_to_converge"],
            "working_set_bricks": c["last"].stats.working_set_bricks,
            "samples": int(np.asarray(c["last"].output.samples, np.int64).sum())})
        c["renderer"].close()
    import vtk

    doc = {"benchmark": "vtk_compare", "backend": backend.current(), "volume": args.volume,
           "tf": args.tf, "eye": list(eye), "fov_y_deg": args.fov_y, "repeats": args.repeats,
           "vtk": vtk.vtkVersion.GetVTKVersion(), "threads": os.cpu_count(),
           "machine": os.uname().nodename, "load_avg": [round(v, 2) for v in os.getloadavg()],
           "results": results}
    text = json.dumps(doc, indent=1)
    if args.out:
        Path(args.out).write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
