"""The sequence file: what moves over time, and how the frames are rendered.

A TOML file (paths relative to it)::

    store = "embryo.lfs"          # brick store (or --store on the command line)
    mode = "desktop"              # or "lightfield"
    fps = 30.0                    # displayed frames per second
    duration = 2.0                # seconds (default: the last keyframe's time)
    interpolation = "linear"      # positions: "linear" or "catmull_rom"; rotations: slerp
    reconstruction = "none"       # or "quincunx" (SPEC §5; thresholds in [quincunx])
    psnr_every = 10               # PSNR against a converged render at every k-th frame (0: never)
    save_frames = false           # DIR/frames/NNNNN.png
    overlap = false               # update the working set during the kernel (one frame behind)
    tf = "moderately_opaque"      # initial transfer function: preset name or a table
    scene = "clip.toml"           # a scene file (lfsim.display_model.scene) or a [scene] table

    [camera]                      # desktop image: width, height, fov_y_deg (vertical, default 30)
    [display]                     # lightfield: preset, resolution = [W, H], views = [...]
    [render]                      # RenderSettings keys;  [working_set]: WorkingSetSettings keys
    [quincunx]                    # low, high: the ΔQ thresholds (colour units)

    [[keyframe]]                  # any subset of the tracks, at a time in seconds
    time = 0.0
    model = { position = [0, 0, 0], rotation_deg = [0, 0, 0], scale = 1.0 }  # or quaternion
    camera = { position = [0, 0, 2], target = [0, 0, 0], up = [0, 1, 0], fov_y_deg = 30 }
    tools = [ { type = "probe", centre = [0, 0, 0], radius = 0.1 } ]   # the enhancer chain
    tf = "transparent"            # preset name or control points
    eye = [0.1, 0.0, 1.5]         # lightfield, all projectors: an observer's eye (display m)

    [eye]                         # the eye's image: width, height, fov_x_deg (horizontal; default
                                  # just wide enough for the screen)

    [tracker]                     # a 6-DOF log (lfsim.sequence.tracker) mapped onto the tracks
    file = "log.csv"
    map = { wand = "model", stylus = "tool:0", head = "camera" }
    origin = [0, 0, 0]            # metres added to every tracked position, after ``scale``
    scale = 1.0

Conventions: metres, seconds, degrees; quaternions ``[x, y, z, w]`` (scipy's order) of unit
norm; ``rotation_deg`` the :class:`~lfsim.display_model.placement.Placement` Euler angles about
the fixed x, then y, then z axes (``R = Rz Ry Rx``). In desktop mode the model is placed in the
camera's world (default: centred, longest edge 1 m); in light-field mode in display metres
(default: the display's fitted placement). A track holds before its first and after its last key.
A field of view is named by its axis: ``fov_y_deg`` vertical (the desktop camera, as
:class:`~lfsim.renderer.camera.PinholeCamera`), ``fov_x_deg`` horizontal (the eye, as
:class:`~lfsim.observer.eye.EyeCamera`). The old key ``fov_deg`` (vertical in ``[camera]`` and
camera keys, horizontal in ``[eye]``) is still read, with a :class:`DeprecationWarning` naming its
axis; giving it beside the new key is an error.

Everything is read and validated before anything is rendered or written; a misspelt key, a
non-increasing time, a bad quaternion or an unknown preset is one :class:`LfsimError` naming the
key.

The scene (``scene = "FILE"`` or a ``[scene]`` table, :mod:`lfsim.display_model.scene`) gives the
initial transfer function, the renderer switches (refraction, multilevel, shading) and the enhancer
chain; the sequence's own keys win over it (``tf``, ``[render]``, and keyframe ``tools``, which
replace the scene's chain from their first keyframe on: the scene's chain is the tools track's key
at time 0 when no keyframe at 0 gives one). A sequence renders with front-to-back compositing and
without overlays: a scene with ``compositor = "mimda"``, a cursor or meshes is an error here.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import _params
from ..camera import _UNSET, deprecated_fov
from ..errors import LfsimError

_TOP = {"store", "mode", "fps", "duration", "interpolation", "reconstruction", "psnr_every",
        "save_frames", "overlap", "tf", "camera", "display", "render", "working_set", "quincunx",
        "keyframe", "tracker", "eye", "scene"}
_TRACKS = ("model", "camera", "tools", "tf", "eye")
MODES = ("desktop", "lightfield")
INTERPOLATIONS = ("linear", "catmull_rom")


# =============================================================================================
# Records
# =============================================================================================
@dataclass(frozen=True)
class ModelPose:
    """position (m), quaternion ``[x, y, z, w]``, scale (m per model unit; None: the mode's
    default)."""

    position: tuple = (0.0, 0.0, 0.0)
    quaternion: tuple = (0.0, 0.0, 0.0, 1.0)
    scale: float | None = None


@dataclass(frozen=True, init=False)
class CameraPose:
    """Desktop camera: position, target, up (m) and ``fov_y_deg``, the **vertical** field of
    view in degrees (:class:`~lfsim.renderer.camera.PinholeCamera`'s; default 30). ``fov_deg`` is
    its deprecated name, as a keyword and as an attribute (both warn)."""

    position: tuple = (0.0, 0.0, 2.0)
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 1.0, 0.0)
    fov_y_deg: float = 30.0

    def __init__(self, position=(0.0, 0.0, 2.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0),
                 fov_y_deg=None, *, fov_deg=_UNSET):
        fov_y_deg = deprecated_fov(fov_deg, "y", "CameraPose", fov_y_deg=fov_y_deg)
        for k, v in (("position", position), ("target", target), ("up", up),
                     ("fov_y_deg", 30.0 if fov_y_deg is None else fov_y_deg)):
            object.__setattr__(self, k, v)

    @property
    def fov_deg(self) -> float:
        """Deprecated: the vertical field of view (:attr:`fov_y_deg`)."""
        warnings.warn("CameraPose.fov_deg is the vertical field of view; read fov_y_deg "
                      "(fov_deg is deprecated)", DeprecationWarning, stacklevel=2)
        return self.fov_y_deg


@dataclass(frozen=True)
class Key:
    time: float
    value: Any


@dataclass(frozen=True)
class TrackerMapping:
    """A tracker log and what each device drives: ``'model'``, ``'camera'`` or ``'tool:N'``."""

    file: Path
    devices: dict
    origin: tuple = (0.0, 0.0, 0.0)
    scale: float = 1.0
    log: dict = field(default_factory=dict)      # device -> tracker.DeviceTrack


@dataclass(frozen=True)
class SequenceSpec:
    path: Path | None
    store: Path | None
    mode: str
    fps: float
    duration: float
    interpolation: str
    reconstruction: Any                   # None or ReconstructionSettings
    psnr_every: int
    save_frames: bool
    tf: Any                               # initial TransferFunction
    camera: dict                          # width, height, fov_y_deg (vertical)
    display: Any                          # Display (lightfield) or None
    eye: dict | None                      # the eye image (width, height, fov_x_deg) or None
    resolution: tuple | None
    views: tuple | None
    render: Any                           # RenderSettings
    working_set: Any                      # WorkingSetSettings
    tracks: dict = field(default_factory=dict)    # name -> tuple[Key, ...]
    tracker: TrackerMapping | None = None
    scene: Any = None                     # the Scene it was built with, or None
    #: the working set for frame i + 1 is updated while frame i's kernel runs
    #: (:class:`~lfsim.renderer.renderer.VolumeRenderer`'s ``overlap``)
    overlap: bool = False

    @property
    def n_frames(self) -> int:
        return max(1, round(self.duration * self.fps))

    def times(self) -> np.ndarray:
        """Seconds of every displayed frame, ``i / fps``."""
        return np.arange(self.n_frames) / self.fps


# =============================================================================================
# Loading
# =============================================================================================
def load_sequence(path, *, store=None, scene=None) -> SequenceSpec:
    """Read and validate a sequence file; ``store`` overrides its ``store`` key, ``scene`` (a
    scene file, ``--scene``) its ``scene`` key."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise LfsimError(f"sequence file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise LfsimError(f"cannot read sequence file {path}: {e}") from None
    if scene is not None:
        doc["scene"] = str(Path(scene).resolve())
    return parse_sequence(doc, path, store=store)


def parse_sequence(doc: dict, path: Path | None = None, *, store=None) -> SequenceSpec:
    """Validate a sequence document already read from TOML (:func:`load_sequence` without the
    file): ``doc`` is the parsed table, ``path`` the file it came from (relative paths in it
    resolve against its folder, and messages name it; default: the current folder, named
    "sequence"), ``store`` overrides its ``store`` key. Bad input: a one-line
    :class:`~lfsim.errors.LfsimError` naming the key."""
    from ..renderer.kernel.raycaster import RenderSettings
    from ..renderer.kernel.reconstruction import ReconstructionSettings
    from ..renderer.octree.working_set import WorkingSetSettings

    where = str(path) if path else "sequence"
    base = path.parent if path else Path(".")
    _unknown(doc, _TOP, where)
    scene = _scene(doc, base, where)
    mode = _choice(doc.get("mode", "desktop"), MODES, f"{where}: mode")
    fps = _number(doc.get("fps", 30.0), f"{where}: fps", lo=0.0, lo_open=True)
    interpolation = _choice(doc.get("interpolation", "linear"), INTERPOLATIONS,
                            f"{where}: interpolation")
    recon = _choice(doc.get("reconstruction", "none"), ("none", "quincunx"),
                    f"{where}: reconstruction")
    q = _table(doc.get("quincunx", {}), f"{where}: [quincunx]")
    _unknown(q, {"low", "high"}, f"{where}: [quincunx]")
    if q and recon != "quincunx":
        raise LfsimError(f"{where}: [quincunx] is set but reconstruction = {recon!r}; "
                         "set reconstruction = \"quincunx\" or drop [quincunx]")
    reconstruction = ReconstructionSettings(**q) if recon == "quincunx" else None
    psnr_every = _integer(doc.get("psnr_every", 10), f"{where}: psnr_every", lo=0)
    save_frames = _bool(doc.get("save_frames", False), f"{where}: save_frames")
    overlap = _bool(doc.get("overlap", False), f"{where}: overlap")
    tf = (scene.transfer_function() if "tf" not in doc and scene is not None and scene.tf
          is not None else parse_tf(doc.get("tf", "moderately_opaque"), f"{where}: tf"))
    render = RenderSettings.from_dict(_table(doc.get("render", {}), f"{where}: [render]"))
    if scene is not None:                      # defaults < scene < [render]
        given = _table(doc.get("render", {}), f"{where}: [render]")
        render = dataclasses.replace(scene.render_settings(), **{
            k: tuple(v) if isinstance(v, list) else v for k, v in given.items()})
    ws = _table(doc.get("working_set", {}), f"{where}: [working_set]")
    _unknown(ws, set(WorkingSetSettings.__dataclass_fields__), f"{where}: [working_set]")
    working_set = WorkingSetSettings(**ws)
    camera, display, resolution, views = _view_setup(doc, mode, where)
    tracks = _keyframes(doc.get("keyframe", []), mode, where, camera["fov_y_deg"])
    if scene is not None and scene.enhancers:  # the scene's chain holds until keyframe tools
        keys = tracks.get("tools", ())
        if not keys or keys[0].time > 0:
            tracks["tools"] = (Key(0.0, tuple(dict(e) for e in scene.enhancers)), *keys)
    eye = _eye_image(doc.get("eye"), "eye" in tracks, views, where)
    tracker = _tracker(doc.get("tracker"), base, where)
    _check_tool_targets(tracker, tracks, where)
    last = max((k[-1].time for k in tracks.values()), default=0.0)
    duration = _number(doc.get("duration", last if last > 0 else 1.0), f"{where}: duration",
                       lo=0.0, lo_open=True)
    store_path = Path(store) if store is not None else (
        base / doc["store"] if "store" in doc else None)
    if store_path is None:
        raise LfsimError(f"{where}: no brick store: set store = \"PATH\" or pass --store")
    if not store_path.exists():
        raise LfsimError(f"{where}: store {store_path} does not exist")
    return SequenceSpec(path=path, store=store_path, mode=mode, fps=fps, duration=duration,
                        interpolation=interpolation, reconstruction=reconstruction,
                        psnr_every=psnr_every, save_frames=save_frames, tf=tf, camera=camera,
                        display=display, eye=eye, resolution=resolution, views=views,
                        render=render,
                        working_set=working_set, tracks=tracks, tracker=tracker, scene=scene,
                        overlap=overlap)


def _scene(doc: dict, base: Path, where: str):
    """The ``scene`` key as a :class:`~lfsim.display_model.scene.Scene` (None when absent)."""
    if "scene" not in doc:
        return None
    from ..display_model.scene import scene_from

    scene = scene_from(doc["scene"], where, base)
    unsupported = [what for what, on in (("compositor = \"mimda\"", scene.compositor != "dvr"),
                                         ("a cursor", scene.cursor is not None),
                                         ("meshes", bool(scene.meshes))) if on]
    if unsupported:
        raise LfsimError(f"{where}: scene: {', '.join(unsupported)} is not rendered by sequences "
                         "(front-to-back, no overlays); drop it from the scene")
    return scene


def parse_tf(value, where: str):
    """A transfer function from a preset name or a table of control points."""
    from ..renderer.tf.transfer_function import TransferFunction

    if isinstance(value, str):
        if value not in TransferFunction.presets():
            raise LfsimError(f"{where}: unknown transfer-function preset {value!r}; known: "
                             f"{', '.join(TransferFunction.presets())}")
        return TransferFunction.preset(value)
    if isinstance(value, dict):
        return TransferFunction.from_dict(value, name=str(value.get("name", "keyframe")))
    raise LfsimError(f"{where}: a transfer function is a preset name or a table of control "
                     f"points, got {value!r}")


def _view_setup(doc, mode, where):
    cam = _table(doc.get("camera", {}), f"{where}: [camera]")
    _unknown(cam, {"width", "height", "fov_y_deg"}, f"{where}: [camera]", old={"fov_deg"})
    camera = {"width": _integer(cam.get("width", 160), f"{where}: camera.width", lo=2),
              "height": _integer(cam.get("height", 90), f"{where}: camera.height", lo=2),
              "fov_y_deg": _fov(cam, "y", f"{where}: [camera]", f"{where}: camera.", 30.0)}
    disp = _table(doc.get("display", {}), f"{where}: [display]")
    if mode == "desktop":
        if disp:
            raise LfsimError(f"{where}: [display] applies to mode = \"lightfield\"")
        return camera, None, None, None
    from ..display_model.display import Display, available_presets

    _unknown(disp, {"preset", "resolution", "views"}, f"{where}: [display]")
    preset = disp.get("preset", "holovizio72")
    if preset not in available_presets():
        raise LfsimError(f"{where}: unknown display preset {preset!r}; known: "
                         f"{', '.join(available_presets())}")
    display = Display.preset(preset)
    resolution = None
    if "resolution" in disp:
        r = disp["resolution"]
        if not (isinstance(r, list) and len(r) == 2):
            raise LfsimError(f"{where}: display.resolution must be [W, H] (got {r!r})")
        resolution = tuple(_integer(v, f"{where}: display.resolution", lo=2) for v in r)
    views = None
    if "views" in disp:
        v = disp["views"]
        if not (isinstance(v, list) and v):
            raise LfsimError(f"{where}: display.views must be a non-empty list of projector "
                             f"indices (got {v!r})")
        views = tuple(_integer(i, f"{where}: display.views", lo=0,
                               hi=display.projector_count - 1) for i in v)
    return camera, display, resolution, views


# =============================================================================================
# Keyframes
# =============================================================================================
def _keyframes(frames, mode: str, where: str, fov_y_deg: float) -> dict:
    """The tracks of ``[[keyframe]]``; a camera key without its own field of view takes
    ``[camera]``'s ``fov_y_deg``."""
    if not isinstance(frames, list):
        raise LfsimError(f"{where}: keyframes are [[keyframe]] tables")
    tracks: dict = {name: [] for name in _TRACKS}
    parse = {**_PARSE, "camera": lambda d, w: _camera(d, w, fov_y_deg)}
    last = -math.inf
    for i, kf in enumerate(frames):
        w = f"{where}: keyframe {i + 1}"
        kf = _table(kf, w)
        _unknown(kf, {"time", *_TRACKS}, w)
        if "time" not in kf:
            raise LfsimError(f"{w}: missing time (seconds)")
        t = _number(kf["time"], f"{w}: time", lo=0.0)
        if t <= last:
            raise LfsimError(f"{w}: time {t:g} s is not after the previous keyframe's "
                             f"{last:g} s; keyframe times must increase")
        last = t
        if "eye" in kf and mode != "lightfield":
            raise LfsimError(f"{w}: eye keys apply to mode = \"lightfield\" (the predicted "
                             "view of an observer of the display)")
        if "camera" in kf and mode != "desktop":
            raise LfsimError(f"{w}: camera keys apply to mode = \"desktop\" (the light field's "
                             "rays are the display's)")
        for name in _TRACKS:
            if name in kf:
                tracks[name].append(Key(t, parse[name](kf[name], f"{w}: {name}")))
    return {k: tuple(v) for k, v in tracks.items() if v}


def _model(d, w) -> ModelPose:
    d = _table(d, w)
    _unknown(d, {"position", "rotation_deg", "quaternion", "scale"}, w)
    if "rotation_deg" in d and "quaternion" in d:
        raise LfsimError(f"{w}: give rotation_deg or quaternion, not both")
    q = (0.0, 0.0, 0.0, 1.0)
    if "quaternion" in d:
        q = quaternion(d["quaternion"], f"{w}.quaternion")
    elif "rotation_deg" in d:
        from scipy.spatial.transform import Rotation
        q = tuple(Rotation.from_euler("xyz", _vector(d["rotation_deg"], 3, f"{w}.rotation_deg"),
                                      degrees=True).as_quat())
    scale = _number(d["scale"], f"{w}.scale", lo=0.0, lo_open=True) if "scale" in d else None
    return ModelPose(_vector(d.get("position", (0, 0, 0)), 3, f"{w}.position"), q, scale)


def _camera(d, w, fov_y_deg: float | None = None) -> CameraPose:
    d = _table(d, w)
    _unknown(d, {"position", "target", "up", "fov_y_deg"}, w, old={"fov_deg"})
    c = CameraPose(**{k: _vector(d[k], 3, f"{w}.{k}") for k in ("position", "target", "up")
                      if k in d}, fov_y_deg=_fov(d, "y", w, f"{w}.", fov_y_deg))
    from ..renderer.camera import PinholeCamera
    PinholeCamera(c.position, c.target, c.up, c.fov_y_deg, 2, 2)   # degenerate views fail here
    return c


def _tools(d, w) -> tuple:
    from ..renderer.enhancers._registry import chain_from_config
    if not isinstance(d, list):
        raise LfsimError(f"{w}: tools are a list of enhancer tables (type = ...)")
    try:
        chain_from_config(d)
    except (TypeError, ValueError) as e:
        raise LfsimError(f"{w}: {e}") from None
    return tuple(dict(t) for t in d)


def _eye(d, w) -> tuple:
    from ..observer.eye import check_eye_positions
    return tuple(float(c) for c in check_eye_positions(_vector(d, 3, w))[0])


def _eye_image(d, tracked: bool, views, where: str):
    if d is None and not tracked:
        return None
    w = f"{where}: [eye]"
    if not tracked:
        raise LfsimError(f"{w} is set but no keyframe has an eye position; add eye = [x, y, z]")
    if views is not None:
        raise LfsimError(f"{where}: the eye's predicted view needs every projector's image; "
                         "drop display.views")
    d = _table(d or {}, w)
    _unknown(d, {"width", "height", "fov_x_deg"}, w, old={"fov_deg"})
    return {"width": _integer(d.get("width", 160), f"{w}.width", lo=2),
            "height": _integer(d.get("height", 90), f"{w}.height", lo=2),
            "fov_x_deg": _fov(d, "x", w, f"{w}.", None)}


_PARSE = {"model": _model, "camera": _camera, "tools": _tools, "tf": parse_tf, "eye": _eye}


# =============================================================================================
# Tracker mapping
# =============================================================================================
def _tracker(t, base: Path, where: str):
    if t is None:
        return None
    w = f"{where}: [tracker]"
    t = _table(t, w)
    _unknown(t, {"file", "map", "origin", "scale"}, w)
    if "file" not in t or "map" not in t:
        raise LfsimError(f"{w}: needs file = \"log.csv\" and map = {{ DEVICE = \"model\" }}")
    devices = _table(t["map"], f"{w}.map")
    if not devices:
        raise LfsimError(f"{w}.map is empty; map at least one device to model, camera or tool:N")
    for dev, target in devices.items():
        ok = target in ("model", "camera") or (
            isinstance(target, str) and target.startswith("tool:") and target[5:].isdigit())
        if not ok:
            raise LfsimError(f"{w}.map: device {dev!r} -> {target!r}; targets are 'model', "
                             "'camera' or 'tool:N' (N: index in the keyframes' tools)")
    if list(devices.values()).count("model") > 1 or list(devices.values()).count("camera") > 1:
        raise LfsimError(f"{w}.map: one device at most may drive the model, one the camera")
    f = base / t["file"]
    if not f.is_file():
        raise LfsimError(f"{w}: tracker log {f} does not exist")
    from .tracker import check_devices, read_log

    log = read_log(f)
    check_devices(log, devices, w)
    return TrackerMapping(f, dict(devices), _vector(t.get("origin", (0, 0, 0)), 3, f"{w}.origin"),
                          _number(t.get("scale", 1.0), f"{w}.scale", lo=0.0, lo_open=True), log)


def _check_tool_targets(tracker, tracks: dict, where: str) -> None:
    for dev, target in (tracker.devices.items() if tracker else ()):
        if target.startswith("tool:"):
            n = int(target[5:])
            keys = tracks.get("tools", ())
            if not keys or any(len(k.value) <= n for k in keys):
                raise LfsimError(f"{where}: [tracker] device {dev!r} drives tool {n}, but not "
                                 f"every keyframe's tools list has a tool {n} (count from 0)")


# =============================================================================================
# Value checks (one line each, naming the key)
# =============================================================================================
def quaternion(q, w: str) -> tuple:
    """A unit quaternion ``[x, y, z, w]`` (norm within 1e-3 of 1, then normalised)."""
    v = np.asarray(_vector(q, 4, w))
    n = float(np.linalg.norm(v))
    if abs(n - 1.0) > 1e-3:
        raise LfsimError(f"{w}: quaternion {list(q)} has norm {n:.4g}; give a unit quaternion "
                         "[x, y, z, w]")
    return tuple(float(c) for c in v / n)


_FOV_AXES = {"x": "the horizontal field of view", "y": "the vertical field of view"}


def _fov(d: dict, axis: str, table: str, prefix: str, default):
    """The field of view along ``axis`` (``"x"``, ``"y"``) in degrees, in (0, 180), from the key
    ``fov_{axis}_deg`` of ``d`` or its deprecated name ``fov_deg`` (warns; both: an error);
    ``default`` when neither is given. ``table`` names ``d`` in the warning, ``prefix`` its keys in
    a bad value's message."""
    key = _params.renamed_key(d, "fov_deg", f"fov_{axis}_deg", table, _FOV_AXES[axis])
    if key is None:
        return default
    return _number(d[key], f"{prefix}{key}", lo=0.0, hi=180.0, lo_open=True, hi_open=True)


def _unknown(d: dict, known: set, w: str, old: set = frozenset()) -> None:
    """:func:`lfsim._params.reject_unknown`: the keys of ``d`` not in ``known``, named in ``w``
    (``old``: deprecated names, still read but not listed as accepted)."""
    _params.reject_unknown([k for k in d if k not in old], known, w)


def _table(d, w: str) -> dict:
    if not isinstance(d, dict):
        raise LfsimError(f"{w} must be a table, got {d!r}")
    return d


def _choice(v, options, w: str) -> str:
    if v not in options:
        raise LfsimError(f"{w} {v!r} must be one of {', '.join(options)}")
    return v


def _bool(v, w: str) -> bool:
    return _params.boolean(v, w)


def _number(v, w: str, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    return _params.number(v, w, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)


def _integer(v, w: str, lo=None, hi=None) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or (lo is not None and v < lo) \
            or (hi is not None and v > hi):
        raise LfsimError(f"{w} = {v!r} must be an integer in [{lo}, {hi if hi is not None else 'inf'}]")
    return int(v)


def _vector(v, n: int, w: str) -> tuple:
    if not (isinstance(v, (list, tuple)) and len(v) == n and all(
            isinstance(c, (int, float)) and not isinstance(c, bool) and math.isfinite(c)
            for c in v)):
        raise LfsimError(f"{w} must be {n} finite numbers (got {v!r})")
    return tuple(float(c) for c in v)
