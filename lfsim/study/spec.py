"""The study file: TOML -> a frozen, validated :class:`StudySpec` (schema in :mod:`lfsim.study`).

Everything that can be wrong is found here, before anything runs: unknown keys (in every table),
empty axes, zipped axes of unequal lengths, unknown metrics, transfer functions or presets, a
missing store, and every configuration's display, placement and diffuser are built once, so an
impossible display is a one-line :class:`LfsimError` naming the configuration.
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from .. import _params
from ..errors import LfsimError
from . import axes as ax
from .observers import Observers, parse as parse_observers

_TOP = {"name", "volume", "display", "render", "sweep", "observers", "metrics", "checks",
        "golden", "plugins", "scene"}
_VOLUME = {"store", "source", "brick", "tf", "placement"}
_DISPLAY = {"preset", "file", "set"}
_RENDER = {"resolution", "max_frames", "voxels_per_pixel", "step", "cache_mb", "lod", "timeout"}
_CHECK = {"metric", "min", "max", "over", "name"}
_GOLDEN = {"file", "sha256", "metrics", "atol"}
#: keys of the display TOML that a study may set or sweep
DISPLAY_KEYS = {"screen.width", "screen.height", "screen.pixel_size", "screen.fov_deg",
                "screen.angular_accuracy_deg", "projectors.count", "projectors.resolution",
                "projectors.layout", "projectors.distance", "projectors.spacing",
                "projectors.mirrors", "projectors.split", "projectors.lens_fov_deg",
                "observer.x", "observer.height", "observer.distance", "observer.h"}
OTHER_KEYS = {"diffuser.vertical_fwhm_deg", "diffuser.horizontal_fwhm_deg", "diffuser.profile",
              "tf", "placement.position", "placement.rotation_deg", "placement.scale",
              "placement.z", "render.voxels_per_pixel"}
AXIS_KEYS = DISPLAY_KEYS | OTHER_KEYS
DEFAULT_METRICS = ("psnr", "ssim", "flip")


@dataclass(frozen=True)
class RenderSpec:
    """Renderer settings of every task (``[render]``); ``resolution`` None: the display's."""

    resolution: tuple[int, int] | None = None
    max_frames: int = 50
    voxels_per_pixel: float = 1.0
    step: float = 1.0
    cache_mb: float = 600.0
    lod: str = "isotropic"
    timeout: float = 30.0


@dataclass(frozen=True)
class Check:
    """``metric >= min`` and/or ``metric <= max``, over every eye (``over='all'``) or on the mean
    over observers and eyes (``'mean'``), per configuration."""

    metric: str
    min: float | None = None
    max: float | None = None
    over: str = "all"
    name: str = ""

    @property
    def label(self) -> str:
        parts = ([f">= {self.min:g}"] if self.min is not None else []) + (
            [f"<= {self.max:g}"] if self.max is not None else [])
        return self.name or f"{'mean ' if self.over == 'mean' else ''}{self.metric} {' and '.join(parts)}"


@dataclass(frozen=True)
class Golden:
    """A golden reference: a results CSV of an earlier run and its sha256 content digest."""

    file: Path
    sha256: str
    metrics: tuple[str, ...]
    atol: dict


@dataclass(frozen=True)
class StudySpec:
    """A validated study. ``document`` is the parsed TOML with paths resolved (its canonical JSON
    is what ``study_digest`` hashes); ``dims`` the result dimensions before ``observer``."""

    name: str
    path: Path | None
    document: dict = field(repr=False)
    store: Path | None
    source: Path | None
    brick: int
    tf: str
    placement: dict | None
    display_base: dict = field(repr=False)
    display_set: dict = field(repr=False)
    render: RenderSpec
    dims: tuple
    observers: Observers = field(repr=False)
    metrics: tuple[str, ...]
    checks: tuple[Check, ...]
    golden: Golden | None
    plugins: tuple[str, ...]
    scene: object = None              # the Scene (``scene`` key) of every task, or None

    # -- derived -------------------------------------------------------------------------
    @property
    def digest(self) -> str:
        """sha256 of what determines the results: the document less its checks and golden
        reference (so a run can be re-checked against new thresholds with ``--resume --check``)."""
        doc = {k: v for k, v in self.document.items() if k not in ("checks", "golden", "name")}
        text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def shape(self) -> tuple[int, ...]:
        return ax.shape(self.dims)

    def configurations(self) -> list[dict]:
        return ax.configurations(self.dims)

    def outputs(self) -> dict[str, str]:
        """Dataset variable -> ``per`` of every metric output of the study."""
        from .metrics import get_metric

        return {o: get_metric(m).per for m in self.metrics for o in get_metric(m).outputs}

    # -- one configuration ---------------------------------------------------------------
    def display_for(self, config: dict):
        """The :class:`Display` of ``config``: base, then ``[display.set]``, then the axes."""
        from ..display_model.display import Display, angular_accuracy_for_pitch

        d = copy.deepcopy(self.display_base)
        given = {**self.display_set, **{k: v for k, v in config.items() if k in DISPLAY_KEYS}}
        derive = "projectors.count" in given       # the layout follows the count (module doc)
        if derive and "projectors.spacing" not in given:
            d.get("projectors", {}).pop("spacing", None)
        for k, v in given.items():
            section, key = k.split(".")
            d.setdefault(section, {})[key] = v
        if derive and d["projectors"].get("split") is True and \
                "screen.angular_accuracy_deg" not in given:
            d.get("screen", {}).pop("angular_accuracy_deg", None)     # derived from the pitch
        label = f"display of {_describe(config)}"
        display = Display.from_dict(d, source=label)
        if "projectors.count" in given and not display.split and "projectors.spacing" not in given:
            # a whole-screen row spans the full FOV from every screen point (presets' rule)
            t = math.tan(display.fov / 2)
            spacing = (display.screen_width + 2 * display.projector_distance * t) / display.projector_count
            d["projectors"]["spacing"] = spacing
            d["projectors"]["distance"] = display.projector_distance
            d["projectors"].pop("lens_fov_deg", None)
            if "screen.angular_accuracy_deg" not in given:
                d["screen"]["angular_accuracy_deg"] = angular_accuracy_for_pitch(
                    spacing / display.projector_distance)
            display = Display.from_dict(d, source=label)
        return display

    def tf_for(self, config: dict):
        return _load_tf(config.get("tf", self.tf), self.path)

    def placement_for(self, config: dict, display, shape, spacing):
        """The model placement of ``config`` (``placement.z`` moves the centre's depth)."""
        from ..display_model.placement import Placement

        keys = {k.split(".")[1]: v for k, v in config.items() if k.startswith("placement.")}
        if self.placement is None and not keys:
            return Placement.fit(display, shape, spacing)
        base = (Placement.fit(display, shape, spacing).to_dict() if self.placement is None
                else dict(self.placement))
        z = keys.pop("z", None)
        base.update(keys)
        if z is not None:
            base["position"] = [base["position"][0], base["position"][1], z]
        return Placement.from_dict(base, source=f"placement of {_describe(config)}")

    def diffuser_for(self, config: dict, display):
        from ..observer.diffuser import Diffuser

        kw = {k.split(".")[1]: v for k, v in config.items() if k.startswith("diffuser.")}
        try:
            return Diffuser.for_display(display, **kw)
        except LfsimError as e:
            raise LfsimError(f"diffuser of {_describe(config)}: {e}") from None

    def volume_shape(self) -> tuple[tuple, tuple]:
        """``(shape_zyx, spacing_xyz)`` of the volume (from the store or the source's header)."""
        if self.store is not None:
            from ..store.reader import BrickStore

            s = BrickStore(self.store)
            return tuple(s.layout.shape), tuple(s.manifest["source"]["spacing_xyz"])
        from ..volume.open import open_volume

        src = open_volume(str(self.source))
        return tuple(src.shape), tuple(src.spacing)


# -- loading ---------------------------------------------------------------------------------
def load_study(path) -> StudySpec:
    """Read and validate a study TOML (every configuration is built once; module docstring)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise LfsimError(f"study file {path} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise LfsimError(f"{path}: not valid TOML ({e})") from None
    return parse_study(doc, path)


def parse_study(doc: dict, path: Path | None = None) -> StudySpec:
    """A :class:`StudySpec` from the parsed TOML ``doc`` (paths relative to ``path``'s folder)."""
    where = str(path) if path else "study"
    _only(doc, _TOP, where)
    base = path.parent if path else Path(".")
    doc = copy.deepcopy(doc)
    plugins = tuple(_list_of_str(doc.get("plugins", []), f"{where}: plugins"))
    for mod in plugins:
        _import_plugin(mod, where)
    vol = _table(doc, "volume", where, required=True)
    _only(vol, _VOLUME, where, "volume.")
    store, source = _volume_paths(vol, base, where)
    disp = _table(doc, "display", where, required=True)
    _only(disp, _DISPLAY, where, "display.")
    display_base, display_set = _display(disp, base, where)
    render = _render(_table(doc, "render", where), where)
    dims = _sweep(_table(doc, "sweep", where), where)
    observers = parse_observers(_table(doc, "observers", where, required=True),
                                f"{where}: observers")
    metrics = tuple(_list_of_str(doc.get("metrics", list(DEFAULT_METRICS)), f"{where}: metrics"))
    scene = _scene(doc, vol, base, where)
    from .metrics import get_metric

    for m in metrics:
        get_metric(m)
    if not metrics:
        raise LfsimError(f"{where}: metrics is empty; name at least one (e.g. psnr)")
    doc["volume"] = {**vol, **({"store": str(store)} if store else {"source": str(source)})}
    spec = StudySpec(
        name=str(doc.get("name", path.stem if path else "study")), path=path, document=doc,
        store=store, source=source, brick=int(vol.get("brick", 32)),
        tf=str(vol.get("tf", scene.tf if scene and scene.tf else "moderately_opaque")),
        placement=vol.get("placement"),
        display_base=display_base, display_set=display_set, render=render, dims=dims,
        observers=observers, metrics=metrics, checks=(), golden=None, plugins=plugins,
        scene=scene)
    outputs = spec.outputs()
    checks = _checks(doc.get("checks", []), outputs, where)
    golden = _golden(doc.get("golden"), base, outputs, where)
    spec = StudySpec(**{**spec.__dict__, "checks": checks, "golden": golden})
    _build_every_configuration(spec)
    return spec


def _scene(doc: dict, vol: dict, base: Path, where: str):
    """The ``scene`` key (a scene file or table, :mod:`lfsim.display_model.scene`): the
    compositor, renderer switches and enhancer chain of every task; its TF unless
    ``volume.tf`` names one. ``doc['scene']`` becomes the resolved table, so the digest follows
    the file's content. Overlays are not drawn by studies: a cursor or meshes is an error."""
    if "scene" not in doc:
        return None
    from ..display_model.scene import scene_from

    scene = scene_from(doc["scene"], where, base)
    if scene.cursor is not None or scene.meshes:
        raise LfsimError(f"{where}: scene: a cursor or meshes are not drawn by studies; drop "
                         "them from the scene")
    if isinstance(scene.tf, dict) and "tf" not in vol:
        raise LfsimError(f"{where}: scene: a study names its transfer function by preset or "
                         "file: write tf = \"NAME_OR_FILE\" in the scene or volume.tf")
    doc["scene"] = scene.to_dict()
    return scene


def _build_every_configuration(spec: StudySpec) -> None:
    """Build each configuration's display, placement, diffuser and transfer function once."""
    from ..display_model.display import check_lit_from_observer

    shape, spacing = spec.volume_shape()
    for config in spec.configurations():
        display = spec.display_for(config)
        try:
            check_lit_from_observer(display)
        except LfsimError as e:
            raise LfsimError(f"display of {_describe(config)}: {e}") from None
        spec.placement_for(config, display, shape, spacing)
        spec.diffuser_for(config, display)
    for tf in {c.get("tf", spec.tf) for c in spec.configurations()}:
        _load_tf(tf, spec.path)


def _volume_paths(vol: dict, base: Path, where: str):
    if ("store" in vol) == ("source" in vol):
        raise LfsimError(f"{where}: [volume] needs exactly one of store (a brick store) or "
                         "source (a volume file to build one from)")
    key = "store" if "store" in vol else "source"
    p = Path(vol[key])
    p = p if p.is_absolute() else (base / p).resolve()
    if not p.exists():
        raise LfsimError(f"{where}: volume.{key} {p} does not exist")
    if key == "store":
        from ..store.reader import BrickStore

        BrickStore(p)                            # a damaged store fails here, not in a worker
    brick = vol.get("brick", 32)
    if not (isinstance(brick, int) and brick >= 4 and brick & (brick - 1) == 0):
        raise LfsimError(f"{where}: volume.brick must be a power of two >= 4 (got {brick!r})")
    if "brick" in vol and key == "store":
        raise LfsimError(f"{where}: volume.brick only applies to a source (the store has its own)")
    return (p, None) if key == "store" else (None, p)


def _display(disp: dict, base: Path, where: str):
    from ..display_model.display import PRESETS_DIR

    if ("preset" in disp) == ("file" in disp):
        raise LfsimError(f"{where}: [display] needs exactly one of preset or file")
    if "preset" in disp:
        p = PRESETS_DIR / f"{disp['preset']}.toml"
        if not p.is_file():
            from ..display_model.display import Display

            Display.preset(str(disp["preset"]))    # raises, listing the presets
    else:
        p = Path(disp["file"])
        p = p if p.is_absolute() else base / p
        if not p.is_file():
            raise LfsimError(f"{where}: display.file {p} does not exist")
    try:
        with p.open("rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise LfsimError(f"{p}: not valid TOML ({e})") from None
    raw.setdefault("name", p.stem)
    settings = _flatten(disp.get("set", {}), f"{where}: display.set")
    for k in settings:
        if k not in DISPLAY_KEYS:
            raise LfsimError(f"{where}: display.set key {k!r} is not a display key; expected one "
                             f"of {', '.join(sorted(DISPLAY_KEYS))}")
    return raw, settings


def _render(t: dict, where: str) -> RenderSpec:
    from ..display_model.lightfield import LOD_MODES

    p, d = _params.Params(t, where, "render."), RenderSpec()
    res = p.raw("resolution", None)
    if res is not None:
        if not (isinstance(res, list) and len(res) == 2):
            raise LfsimError(f"{p.key('resolution')}={res!r} must be [width, height] >= 1 px")
        res = tuple(_params.number(v, p.key("resolution"), lo=1, integer=True, unit="px")
                    for v in res)
    r = RenderSpec(resolution=res,
                   max_frames=p.number("max_frames", d.max_frames, lo=1, integer=True),
                   **{k: p.number(k, getattr(d, k), lo=0, lo_open=True)
                      for k in ("voxels_per_pixel", "step", "cache_mb", "timeout")},
                   lod=p.choice("lod", LOD_MODES, d.lod))
    p.report_unused()
    return r


def _sweep(t: dict, where: str) -> tuple:
    dims = []
    zips = t.get("zip", [])
    if isinstance(zips, dict):
        zips = [zips]
    if not isinstance(zips, list):
        raise LfsimError(f"{where}: sweep.zip must be [[sweep.zip]] tables")
    for key, raw in _flatten({k: v for k, v in t.items() if k != "zip"}, f"{where}: sweep").items():
        _axis_key(key, where)
        dims.append(ax.crossed(key, raw))
    for k, z in enumerate(zips):
        if not isinstance(z, dict):
            raise LfsimError(f"{where}: each [[sweep.zip]] must be a table")
        name = z.get("name", f"zip{k}")
        table = _flatten({a: v for a, v in z.items() if a != "name"}, f"{where}: sweep.zip")
        for key in table:
            _axis_key(key, where)
        dims.append(ax.zipped(str(name), table))
    keys = [a.key for d in dims for a in d.axes]
    names = [d.name for d in dims] + [a.name for d in dims for a in d.axes if len(d.axes) > 1]
    if len(set(keys)) != len(keys):
        raise LfsimError(f"{where}: an axis is swept twice; each key may appear once")
    if len(set(names)) != len(names) or {"observer", "eye"} & set(names):
        raise LfsimError(f"{where}: dimension names clash ({', '.join(names)}); rename a zip group")
    return tuple(dims)


def _axis_key(key: str, where: str) -> None:
    if key not in AXIS_KEYS:
        raise LfsimError(f"{where}: unknown sweep key {key!r}; expected one of "
                         f"{', '.join(sorted(AXIS_KEYS))}")


def _checks(raw, outputs: dict, where: str) -> tuple:
    if not isinstance(raw, list):
        raise LfsimError(f"{where}: checks must be [[checks]] tables")
    out = []
    for c in raw:
        _only(c, _CHECK, where, "checks.")
        m = c.get("metric")
        if m not in outputs:
            raise LfsimError(f"{where}: check on {m!r}, which no metric of the study fills; "
                             f"the study's variables: {', '.join(outputs)}")
        if "min" not in c and "max" not in c:
            raise LfsimError(f"{where}: check on {m!r} needs min and/or max")
        p = _params.Params(c, f"{where}: check on {m!r}", "checks.")
        out.append(Check(m, p.number("min", None), p.number("max", None),
                         p.choice("over", ("all", "mean"), "all"), p.string("name", "")))
    return tuple(out)


def _golden(raw, base: Path, outputs: dict, where: str):
    if raw is None:
        return None
    _only(raw, _GOLDEN, where, "golden.")
    if not {"file", "sha256"} <= set(raw):
        raise LfsimError(f"{where}: [golden] needs file and sha256 (its content digest)")
    p = Path(raw["file"])
    p = p if p.is_absolute() else base / p
    if not p.is_file():
        raise LfsimError(f"{where}: golden.file {p} does not exist")
    digest = hashlib.sha256(p.read_bytes()).hexdigest()
    if digest != raw["sha256"]:
        raise LfsimError(f"{where}: golden file {p} has sha256 {digest[:16]}..., not the "
                         f"recorded {str(raw['sha256'])[:16]}...; the reference changed: restore "
                         "it or record its new digest")
    metrics = tuple(_list_of_str(raw.get("metrics", ["psnr"]), f"{where}: golden.metrics"))
    atol = raw.get("atol", {})
    for m in metrics:
        if m not in outputs:
            raise LfsimError(f"{where}: golden metric {m!r} is not a variable of the study")
        _params.number(atol.get(m), f"{where}: golden.atol.{m}", lo=0)
    return Golden(p, digest, metrics, dict(atol))


# -- helpers --------------------------------------------------------------------------------
def _only(t: dict, allowed: set, where: str, prefix: str = "") -> None:
    """:func:`lfsim._params.reject_unknown` of table ``t`` at dotted path ``prefix``."""
    if not isinstance(t, dict):
        raise LfsimError(f"{where}: {prefix.rstrip('.') or 'the study'} must be a table")
    _params.reject_unknown(t, allowed, where, prefix=prefix)


def _table(doc: dict, key: str, where: str, required: bool = False) -> dict:
    if key not in doc:
        if required:
            raise LfsimError(f"{where}: missing [{key}] table")
        return {}
    if not isinstance(doc[key], dict):
        raise LfsimError(f"{where}: {key} must be a table [{key}]")
    return doc[key]


def _flatten(t: dict, where: str, prefix: str = "") -> dict:
    """``{'observer': {'h': [..]}}`` and ``{'observer.h': [..]}`` alike -> ``{'observer.h': [..]}``
    (a range table is a value, not a nested table)."""
    if not isinstance(t, dict):
        raise LfsimError(f"{where} must be a table")
    out = {}
    for k, v in t.items():
        if isinstance(v, dict) and not ax.is_range(v):
            out.update(_flatten(v, where, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def _list_of_str(v, where: str) -> list[str]:
    if not (isinstance(v, list) and all(isinstance(s, str) for s in v)):
        raise LfsimError(f"{where} must be a list of names (got {v!r})")
    return v


def _import_plugin(mod: str, where: str) -> None:
    try:
        importlib.import_module(mod)
    except ImportError as e:
        raise LfsimError(f"{where}: plugin module {mod!r} does not import ({e})") from None


def _load_tf(name: str, path: Path | None):
    from ..renderer.tf.transfer_function import TransferFunction

    p = Path(name)
    if path is not None and not p.is_absolute() and (path.parent / p).is_file():
        name = str(path.parent / p)
    return TransferFunction.load(name)


def _describe(config: dict) -> str:
    if not config:
        return "the base configuration"
    return "configuration " + ", ".join(f"{k}={v!r}" for k, v in config.items())
