"""Render a sequence frame by frame, the way an interactive session would, and measure it.

Per displayed frame (the stages)::

    frame time t ──► poses (keyframes, tracker) ──► renderer: model / tools / TF for this frame
                 ──► ONE renderer.frame(): the working set refines once, the loader keeps
                     reading in its thread (frames never wait for the disk)
                 ──► optional quincunx reconstruction (1 of 4 sub-frames rendered, SPEC §5)
                 ──► the shown view on the host ──► stats line; PNG / video frame
    every k-th frame: PSNR against a converged render of the same poses (a second renderer with
    its own working set, so the interactive one is not disturbed; not counted in the timings)

Timings per frame (ms): ``frame_ms`` the displayed frame's own work (poses, working set, kernel,
reconstruction; the images stay on the device, :class:`~lfsim.renderer.DeviceImages`);
``interval_ms`` wall time since the last frame ended, including writing PNG/video and the
reference render (the frame-to-frame time of this run); ``render_ms`` the ray-casting kernel's
(from the renderer's stage timings; with ``overlap`` the kernel runs during the working-set
update, so it is null and ``wait_ms`` is the wait for the kernel after the update). RSS is the
process's resident set (``/proc/self/statm``), peak RSS from ``getrusage``.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import drjit as dr
import numpy as np
from scipy.spatial.transform import Rotation

from .. import backend
from ..errors import LfsimError
from ..renderer.images import DeviceImages
from .interpolate import (
    blend_tf,
    blend_tools,
    camera_poses,
    model_poses,
    positions,
    stepwise,
)
from .spec import CameraPose, ModelPose, SequenceSpec


# =============================================================================================
# Poses of every frame
# =============================================================================================
@dataclass(frozen=True)
class FrameState:
    """What one displayed frame shows: time (s), model pose, camera (desktop), tools, TF, and
    the observer's eye (light field; display metres) or None."""

    time: float
    model: ModelPose
    camera: CameraPose | None
    tools: tuple
    tf: object
    eye: tuple | None = None


def frame_states(spec: SequenceSpec) -> list[FrameState]:
    """Keyframe tracks sampled at the frame times, then the tracker's devices on top."""
    t = spec.times()
    tr = spec.tracks
    models = (model_poses(tr["model"], t, spec.interpolation) if "model" in tr
              else [ModelPose()] * len(t))
    default_cam = CameraPose(fov_y_deg=spec.camera["fov_y_deg"])
    cams = (camera_poses(tr["camera"], t, spec.interpolation) if "camera" in tr
            else [default_cam] * len(t)) if spec.mode == "desktop" else [None] * len(t)
    tools = [stepwise(tr["tools"], x, blend_tools) if "tools" in tr else () for x in t]
    tfs = [stepwise(tr["tf"], x, blend_tf) if "tf" in tr else spec.tf for x in t]
    eyes = ([tuple(e) for e in positions([k.time for k in tr["eye"]],
                                          [k.value for k in tr["eye"]], t, spec.interpolation)]
            if "eye" in tr else [None] * len(t))
    if spec.tracker is not None:
        models, cams, tools = _tracked(spec, t, models, cams, tools)
    return [FrameState(float(t[i]), models[i], cams[i], tools[i], tfs[i], eyes[i])
            for i in range(len(t))]


def _tracked(spec, t, models, cams, tools):
    """Tracker devices drive their targets: positions ``origin + scale · p``; the model takes the
    orientation; the camera looks along the device's −z with its +y up; a tool takes the position
    as its ``centre``/``point`` and the device's −z as its ``axis``/``normal``."""
    m = spec.tracker
    for dev, target in m.devices.items():
        p, q, _ = m.log[dev].at(t)
        p = np.asarray(m.origin) + m.scale * p
        rot = Rotation.from_quat(q)
        fwd, up = rot.apply([0.0, 0.0, -1.0]), rot.apply([0.0, 1.0, 0.0])
        if target == "model":
            models = [ModelPose(tuple(p[i]), tuple(q[i]), models[i].scale) for i in range(len(t))]
        elif target == "camera":
            cams = [CameraPose(tuple(p[i]), tuple(p[i] + fwd[i]), tuple(up[i]), cams[i].fov_y_deg)
                    for i in range(len(t))]
        else:
            n = int(target[5:])
            tools = [_pose_tool(tools[i], n, p[i], fwd[i]) for i in range(len(t))]
    return models, cams, tools


def _pose_tool(chain: tuple, n: int, position, direction) -> tuple:
    tool = dict(chain[n])
    for key in ("centre", "point"):
        if key in tool or key in _fields(tool["type"]):
            tool[key] = [float(c) for c in position]
    for key in ("axis", "normal"):
        if key in tool or key in _fields(tool["type"]):
            tool[key] = [float(c) for c in direction]
    return chain[:n] + (tool,) + chain[n + 1:]


def _fields(name: str) -> set:
    from ..renderer.enhancers._registry import _REGISTRY
    return set(_REGISTRY[name].__dataclass_fields__)


# =============================================================================================
# The renderers of the two modes
# =============================================================================================
class _Desktop:
    """A :class:`VolumeRenderer` and a pinhole camera per frame."""

    def __init__(self, spec: SequenceSpec, store, module):
        from ..renderer.renderer import VolumeRenderer

        self.spec, self.store, self.m = spec, store, module
        self.size = (spec.camera["width"], spec.camera["height"])
        self.renderer = VolumeRenderer(store, spec.tf, settings=spec.render,
                                       working_set=spec.working_set, module=module,
                                       overlap=spec.overlap)
        self.n_images = 1

    def pose(self, state: FrameState) -> None:
        from ..display_model.lightfield import placement_geometry
        self.renderer.set_geometry(placement_geometry(self.store, _placement(state.model, 1.0)))

    def rays(self, state: FrameState):
        from ..renderer.camera import PinholeCamera
        from ..renderer.octree.cut import View
        c = state.camera
        cam = PinholeCamera(c.position, c.target, c.up, c.fov_y_deg, *self.size)
        return cam.rays(self.m), [View.of_camera(cam)]

    def close(self):
        self.renderer.close()


class _LightField:
    """A :class:`LightFieldRenderer` (its Eq. 1 rays are fixed; the model moves)."""

    def __init__(self, spec: SequenceSpec, store, module):
        from ..display_model.lightfield import LightFieldRenderer

        self.lf = LightFieldRenderer(store, spec.display, spec.tf, views=spec.views,
                                     resolution=spec.resolution, settings=spec.render,
                                     working_set=spec.working_set, module=module,
                                     overlap=spec.overlap)
        self.renderer, self.store = self.lf.renderer, store
        self.default_scale = self.lf.placement.scale
        self.size = self.lf.batch.resolution
        self.n_images = len(self.lf.views)

    def pose(self, state: FrameState) -> None:
        self.lf.set_placement(_placement(state.model, self.default_scale))

    def rays(self, state: FrameState):
        return self.lf.rays, self.lf.cut_views

    def close(self):
        self.lf.close()


def _placement(pose: ModelPose, default_scale: float):
    from ..display_model.placement import Placement
    rot = Rotation.from_quat(pose.quaternion).as_euler("xyz", degrees=True)
    return Placement(pose.position, tuple(float(a) for a in rot),
                     pose.scale if pose.scale is not None else default_scale)


# =============================================================================================
# The run
# =============================================================================================
class SequenceRun:
    """Renders the frames of ``spec`` one by one (:meth:`frames` yields ``(index, image, stats)``).

    images are ``(n_images, H, W, 4)`` float32 (desktop: one image; light field: every view).
    """

    def __init__(self, spec: SequenceSpec, module=None):
        from ..renderer.kernel.reconstruction import Lattice, QuincunxReconstructor
        from ..store.reader import BrickStore

        self.spec = spec
        self.m = module or backend.array_module()
        self.store = BrickStore(spec.store)
        self.states = frame_states(spec)
        kind = _Desktop if spec.mode == "desktop" else _LightField
        self.view = kind(spec, self.store, self.m)
        self.reference = None                      # the converged renderer, made when first used
        w, h = self.view.size
        self.recon = None
        if spec.reconstruction is not None:
            self.lattice = Lattice(w, h, self.view.n_images)
            self.recon = QuincunxReconstructor(self.lattice, spec.reconstruction, self.m)
        self._tools, self._tf, self._model = (), spec.tf, None
        self._cached = {}                          # light field: sub-frame rays
        # dr.freeze keys its recordings on the geometry's and the enhancers' identity and
        # Python values: a model or tool that moves every frame would record anew each frame
        # (recordings pile up) and a recycled id() could replay a stale one. Freeze only when
        # nothing but the camera moves (camera rays are array arguments).
        moving = {(s.model, repr(s.tools), id(s.tf)) for s in self.states}
        self.view.renderer.caster.freeze = len(moving) == 1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self):
        self.view.close()
        if self.reference is not None:
            self.reference.close()

    # -- one displayed frame ----------------------------------------------------------------
    def render(self, i: int):
        """Frame ``i``: ``(images, Frame)``."""
        state = self.states[i]
        r = self.view.renderer
        if state.model != self._model:
            self.view.pose(state)
            self._model = state.model
        if state.tools != self._tools:             # same chain, same kernel: only when changed
            from ..renderer.enhancers._registry import chain_from_config
            r.set_enhancers(chain_from_config(list(state.tools)))
            self._tools = state.tools
        if state.tf is not self._tf:
            r.set_transfer_function(state.tf)
            self._tf = state.tf
        rays, views = self.view.rays(state)
        w, h = self.view.size
        n = self.view.n_images
        if self.recon is None:
            frame = r.frame(rays, views)
            return frame.output.images(n, w, h), frame
        k = i % 4
        frame = r.frame(self._sub_rays(rays, k), views)
        image = self.recon.step(k, frame.output.rgba)
        return DeviceImages(image, n, h, w), frame

    def _sub_rays(self, rays, k: int):
        """Sub-frame ``k`` of ``rays``; the light field's rays are fixed, so its four sub-frames
        are gathered and evaluated once."""
        if self.spec.mode == "desktop":
            return self.lattice.rays(rays, k)
        if k not in self._cached:
            sub = self.lattice.rays(rays, k)
            dr.eval(sub.origin, sub.direction)
            self._cached[k] = sub
        return self._cached[k]

    def _synced_reference(self):
        """The reference renderer (own working set) with the interactive one's model, tools and
        transfer function."""
        from ..renderer.renderer import VolumeRenderer

        if self.reference is None:
            self.reference = VolumeRenderer(self.store, self.spec.tf,
                                            settings=self.spec.render,
                                            working_set=self.spec.working_set, module=self.m)
            self.reference.caster.freeze = self.view.renderer.caster.freeze
        ref = self.reference
        ref.set_geometry(self.view.renderer.geometry)
        ref.set_enhancers(self.view.renderer.caster.chain.enhancers)
        ref.set_transfer_function(self.view.renderer.tf)
        return ref

    def converged(self, i: int) -> np.ndarray:
        """The converged render of frame ``i``'s poses (full resolution, no reconstruction)."""
        ref = self._synced_reference()
        rays, views = self.view.rays(self.states[i])
        w, h = self.view.size
        n = self.view.n_images
        frame = ref.converge(rays, views, max_frames=200)[-1]
        return frame.output.image(w, h * n).reshape(n, h, w, 4)

    def eye_views(self, i: int, images: np.ndarray):
        """``(predicted, ideal)`` ``(H, W, 3)`` views of frame ``i``'s eye: the analytic
        prediction from the projector images (:func:`lfsim.observer.quality.perceived_views`)
        and the volume seen directly (:func:`lfsim.observer.ideal.ideal_views`, converged)."""
        from ..observer import ProjectorImages
        from ..observer.eye import EyeCamera
        from ..observer.ideal import ideal_views
        from ..observer.quality import perceived_views

        e, display = self.spec.eye, self.spec.display
        cam = EyeCamera(self.states[i].eye, resolution=(e["width"], e["height"]),
                        fov_x_deg=e["fov_x_deg"])
        predicted = perceived_views(display, ProjectorImages.of(images), [cam])[0]
        ideal = ideal_views(self._synced_reference(), [cam], display.screen_size)[0]
        return predicted, ideal

    def frames(self):
        """Yield ``(i, images, stats, shown)`` for every frame: images a
        :class:`~lfsim.renderer.DeviceImages`,
        stats one JSON-able dict, shown
        the ``(H, W, 3)`` image to look at (desktop: the image; light field: the middle view, or
        with an eye the predicted view beside the ideal one)."""
        every = self.spec.psnr_every
        last_end = time.perf_counter()
        for i in range(len(self.states)):
            t0 = time.perf_counter()
            images, frame = self.render(i)
            dr.sync_thread()                       # the reconstruction's kernel is in the time
            t1 = time.perf_counter()
            s = frame.stats
            stats = {"frame": i, "time_s": round(self.states[i].time, 6),
                     "subframe": (i % 4) if self.recon is not None else None,
                     "frame_ms": round((t1 - t0) * 1e3, 3),
                     # None where it has no time of its own: overlapped, the kernel runs
                     # during the working-set update, and wait_ms is the wait for it after
                     **{f"{k}_ms": _ms(frame.timings_ms.get(k))
                        for k in ("render", "working_set", "wait")},
                     "working_set_stages_ms": {k: round(v, 3) for k, v in s.timings_ms.items()},
                     "bricks": {"requested": s.requested, "loaded": s.loaded, "missing": s.holes,
                                "pending": s.pending, "resident": s.resident,
                                "working_set": s.working_set_bricks},
                     "rss_mb": round(rss_bytes() / 2**20, 2)}
            if every and i % every == 0:
                ref = self.converged(i)
                stats["psnr_db"] = psnr(images.numpy(), ref)
            shown = images.view(images.count // 2)[..., :3]
            if self.states[i].eye is not None:
                predicted, ideal = self.eye_views(i, images)
                stats["eye"] = {"position": [round(c, 6) for c in self.states[i].eye],
                                "psnr_db": psnr(predicted, ideal)}
                shown = np.concatenate([predicted, ideal], axis=1)
            t2 = time.perf_counter()
            yield i, images, stats, shown
            stats["interval_ms"] = round((time.perf_counter() - last_end) * 1e3, 3) \
                if i else round((t2 - t0) * 1e3, 3)
            last_end = time.perf_counter()


def _ms(value) -> float | None:
    return None if value is None else round(value, 3)


def psnr(image: np.ndarray, reference: np.ndarray) -> float | None:
    """PSNR (dB) of the RGB channels in [0, 1]; None when identical (infinite)."""
    a = np.clip(np.asarray(image, np.float64)[..., :3], 0, 1)
    b = np.clip(np.asarray(reference, np.float64)[..., :3], 0, 1)
    mse = float(np.mean((a - b) ** 2))
    return None if mse == 0 else round(10 * np.log10(1.0 / mse), 3)


def rss_bytes() -> int:
    """Resident set size now (bytes)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


# =============================================================================================
# The command's run: outputs checked first, written under a temporary name, renamed at the end
# =============================================================================================
def run_sequence(spec: SequenceSpec, out, *, video=None, save_frames: bool | None = None,
                 progress: bool = False, module=None) -> dict:
    """Render ``spec`` into folder ``out`` (must not exist; its parent must): ``frames.jsonl``,
    ``stats.json``, ``frames/NNNNN.png`` (``save_frames``), and ``video`` (H.264). On any error
    nothing is left: the folder is built under a temporary name and renamed when complete."""
    from .._atomic import temp_sibling
    from ..display_model.contact_sheet import save_png, to_srgb8
    from .video import check_video_path, write_video

    out = Path(out)
    if out.exists():
        raise LfsimError(f"output {out} already exists; remove it or choose another folder")
    if not out.parent.is_dir():
        raise LfsimError(f"output folder {out.parent} does not exist; create it first")
    if video is not None:
        video = check_video_path(video)
        if video.exists():
            raise LfsimError(f"--video {video} already exists; remove it or choose another name")
    save_frames = spec.save_frames if save_frames is None else save_frames
    tmp = temp_sibling(out)
    tmp.mkdir()
    lines = []
    try:
        if save_frames:
            (tmp / "frames").mkdir()
        with SequenceRun(spec, module) as run:
            def shown():
                it = run.frames()
                if progress:
                    from tqdm import tqdm
                    it = tqdm(it, total=len(run.states), unit="frame")
                for i, images, stats, image in it:
                    rgb8 = to_srgb8(image)
                    if save_frames:
                        save_png(tmp / "frames" / f"{i:05d}.png", rgb8)
                    lines.append(stats)
                    yield rgb8
            if video is not None:
                write_video(shown(), video, spec.fps)
            else:
                for _ in shown():
                    pass
            summary = summarise(spec, lines, repr(run.view.renderer))
        with open(tmp / "frames.jsonl", "w") as f:
            f.writelines(json.dumps(s) + "\n" for s in lines)
        (tmp / "stats.json").write_text(json.dumps(summary, indent=1) + "\n")
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if video is not None and video.exists() and not out.exists():
            video.unlink()
        raise
    return summary


def summarise(spec: SequenceSpec, lines: list[dict], renderer: str = "") -> dict:
    """The run in one table: medians of the timings, PSNR over the sampled frames, RSS."""
    def med(key, skip=1):
        v = [s[key] for s in lines[skip:] if s.get(key) is not None]
        return round(float(np.median(v)), 3) if v else None
    sampled = [(s["frame"], s["psnr_db"]) for s in lines if "psnr_db" in s]
    return {"frames": len(lines), "fps_target": spec.fps, "mode": spec.mode,
            "reconstruction": None if spec.reconstruction is None else
            {"type": "quincunx", "low": spec.reconstruction.low,
             "high": spec.reconstruction.high},
            "median_frame_ms": med("frame_ms"), "median_interval_ms": med("interval_ms"),
            "median_render_ms": med("render_ms"), "overlap": spec.overlap,
            "fps_frame_to_frame": (round(1e3 / med("frame_ms"), 2) if med("frame_ms") else None),
            "psnr_db": {str(i): p for i, p in sampled},
            "bricks_loaded": int(sum(s["bricks"]["loaded"] for s in lines)),
            "max_missing": int(max(s["bricks"]["missing"] for s in lines)),
            "rss_mb": {str(i): lines[i]["rss_mb"] for i in (9, 99, 999) if i < len(lines)},
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 2),
            "backend": backend.current(),
            "renderer": renderer}
