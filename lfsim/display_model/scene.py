"""Scene files: the transfer function, compositor, renderer switches, enhancer chain and overlays of
a render in one TOML file, so the illustrative tools (SPEC §4) are reachable from every command.

A scene file (``--scene SCENE.toml`` on ``render``, ``lightfield``, ``observe``; the ``scene``
key of a study, the ``[scene]`` table of a sequence); every key is optional::

    tf = "mri_head"                # a preset, a TOML file (relative to the scene file) or a table
    compositor = "mimda"           # "dvr" (front-to-back, Eq. 2) or "mimda" (Eq. 3)
    gamma = 0.8                    # MImDA importance weight in [0, 1); only with "mimda"
    refraction = false             # RenderSettings.refraction (continuous refraction, SPEC §3)
    multilevel = true              # RenderSettings.multilevel (blend with the parent level)

    [shading]                      # Blinn-Phong weights of RenderSettings
    ambient = 0.2                  # also diffuse, specular (>= 0), shininess (> 0),
    light = [0, 0, 1]              # light (towards the light, display frame; absent: headlight)

    [[enhancer]]                   # the chain, in order; every pose in display metres
    type = "clip_plane"            # clip_plane, probe, band_picker, view_layer,
    normal = [0, 1, 0]             # multilevel_shading, pass_through (lfsim.renderer.enhancers)
    point = [0, 0.02, 0]

    [cursor]                       # a 3D cursor overlay (display metres)
    position = [0, 0, 0.05]
    size = 0.06
    depth_clips_volume = false

    [[mesh]]                       # surface meshes (lfsim.display_model.meshes)
    source = "skull.stl"           # relative to the scene file
    frame = "model"                # or "display"; color, opacity, occludes, scale, translate

Precedence: the code's defaults < the scene < the command line's flags and ``-D scene.KEY=VALUE``
overrides (:meth:`Scene.with_overrides`, :meth:`Scene.apply_flags`: ``--tf`` replaces ``tf``,
``--cursor`` the cursor, ``--mesh`` the meshes); what they replaced is listed in
:attr:`Scene.overridden` and recorded with the render. Unknown keys, out-of-range values and a bool where a number belongs are one-line
:class:`LfsimError` naming the file and the dotted key.

The module sits in :mod:`lfsim.display_model`, the lowest layer that knows both the renderer's
pieces (TF, compositor, enhancers) and the display's overlays (cursor, meshes); the renderer layer
must not import from here.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .._params import REQUIRED, Params
from ..errors import LfsimError

COMPOSITORS = ("dvr", "mimda")
_SHADING = ("ambient", "diffuse", "specular", "shininess", "light")
_MESH_FRAMES = ("display", "model")


@dataclass(frozen=True)
class Scene:
    """What to render besides the volume, camera and display (module docstring for the keys).

    tf : a preset name, a TOML path (absolute once loaded) or a TF table; None: the command's
        default. compositor : ``'dvr'`` or ``'mimda'``; gamma : MImDA's γ in [0, 1).
    refraction, multilevel : RenderSettings switches (None: the default). shading : the
        RenderSettings Blinn–Phong fields given. enhancers : enhancer configurations (dicts with a
        ``type``), in chain order. cursor : ``{'position', 'size', 'depth_clips_volume'}`` or None.
    meshes : mesh tables (``source`` absolute once loaded). overridden : what flags replaced.
    """

    tf: Any = None
    compositor: str = "dvr"
    gamma: float = 0.5
    refraction: bool | None = None
    multilevel: bool | None = None
    shading: dict = field(default_factory=dict)
    enhancers: tuple = ()
    cursor: dict | None = None
    meshes: tuple = ()
    overridden: tuple = field(default=(), compare=False)

    # -- reading -----------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, overrides: dict | None = None) -> Scene:
        """A scene TOML file; relative paths in it (TF file, meshes) are relative to the file.
        ``overrides`` (dotted keys, ``-D scene.KEY=VALUE``) are set before validation and listed
        in :attr:`overridden`."""
        path = Path(path)
        try:
            d = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise LfsimError(f"scene file {path} not found; the shipped scenes are in "
                             "experiments/scenes/") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
            raise LfsimError(f"scene file {path} cannot be read as TOML: "
                             f"{str(e).splitlines()[0]}") from None
        return cls.from_dict(d, str(path), base=path.parent).with_overrides(overrides)

    @classmethod
    def from_dict(cls, d: dict, source: str = "scene", *, base: str | Path | None = None,
                  path: str = "") -> Scene:
        """A scene from a dict with the TOML keys, fully validated (``base``: the folder relative
        paths are taken from; ``path``: the dotted path of the table in ``source``, e.g.
        ``"scene."`` for a sequence's ``[scene]``)."""
        p = Params(d, source, path)
        base = Path(base) if base is not None else None
        compositor = p.choice("compositor", COMPOSITORS, "dvr")
        if "gamma" in p and compositor != "mimda":
            raise LfsimError(f"{p.key('gamma')} needs compositor = \"mimda\" (DVR has no γ)")
        scene = cls(
            tf=_tf(p, base),
            compositor=compositor,
            gamma=p.number("gamma", 0.5, lo=0, hi=1, hi_open=True),
            refraction=p.boolean("refraction", None),
            multilevel=p.boolean("multilevel", None),
            shading=_shading(p.table("shading", {})),
            enhancers=tuple(_enhancer(p, i, e) for i, e in enumerate(_list(p, "enhancer"))),
            cursor=_cursor(p.table("cursor")) if "cursor" in p else p.raw("cursor", None),
            meshes=tuple(_mesh(p, i, m, base) for i, m in enumerate(_list(p, "mesh"))))
        p.report_unused()
        scene.render_settings()                    # combinations (refraction needs stackless)
        return scene

    def to_dict(self) -> dict:
        """The TOML keys of this scene: ``Scene.from_dict(s.to_dict()) == s``."""
        out: dict[str, Any] = {"compositor": self.compositor}
        if self.tf is not None:
            out["tf"] = self.tf
        if self.compositor == "mimda":
            out["gamma"] = self.gamma
        for name in ("refraction", "multilevel"):
            if getattr(self, name) is not None:
                out[name] = getattr(self, name)
        if self.shading:
            out["shading"] = {k: list(v) if isinstance(v, tuple) else v
                              for k, v in self.shading.items()}
        if self.enhancers:
            out["enhancer"] = [_lists(e) for e in self.enhancers]
        if self.cursor is not None:
            out["cursor"] = _lists(self.cursor)
        if self.meshes:
            out["mesh"] = [_lists(m) for m in self.meshes]
        return out

    # -- flags over the scene ----------------------------------------------------------------
    def with_overrides(self, overrides: dict | None) -> Scene:
        """This scene with the dotted keys of ``overrides`` set on its :meth:`to_dict` (paths in
        it are absolute already; :func:`lfsim._overrides.apply_overrides`), validated again and
        listed in :attr:`overridden` as ``KEY (-D)``."""
        if not overrides:
            return self
        from .._overrides import apply_overrides

        source = "-D scene.*"
        d = apply_overrides(self.to_dict(), overrides, source)
        return replace(Scene.from_dict(d, source), overridden=self.overridden + tuple(
            f"{k} (-D)" for k in overrides))

    def apply_flags(self, args) -> Scene:
        """This scene with the command line's flags replacing its keys: ``--tf`` the TF,
        ``--cursor`` (with ``--cursor-size``, ``--overlay-depth``) the cursor, ``--mesh`` the
        meshes. A flag left at its default (None, an empty list) leaves the scene's key."""
        changes, named = {}, []
        if getattr(args, "tf", None) is not None:
            changes["tf"] = args.tf
            named.append("tf (--tf)")
        if getattr(args, "cursor", None) is not None:
            changes["cursor"] = {"position": tuple(float(c) for c in args.cursor),
                                 "size": float(getattr(args, "cursor_size", 0.06)),
                                 "depth_clips_volume": bool(getattr(args, "overlay_depth", False))}
            named.append("cursor (--cursor)")
        elif getattr(args, "overlay_depth", False) and self.cursor is not None:
            changes["cursor"] = {**self.cursor, "depth_clips_volume": True}
            named.append("cursor.depth_clips_volume (--overlay-depth)")
        if getattr(args, "mesh", None):
            changes["meshes"] = ()                 # the command draws the flag's meshes instead
            named.append("meshes (--mesh)")
        return replace(self, **changes, overridden=self.overridden + tuple(named))

    # -- the objects the renderers take ------------------------------------------------------
    def transfer_function(self, overrides: dict | None = None, default: str = "moderately_opaque"):
        """The :class:`TransferFunction` (``default`` preset when the scene names none), with
        ``-D tf.*`` ``overrides`` applied to it."""
        from ..renderer.tf.transfer_function import TransferFunction

        if isinstance(self.tf, dict):
            from .._overrides import apply_overrides

            d = apply_overrides(self.tf, overrides, "scene tf")
            return TransferFunction.from_dict(d, name=str(d.get("name", "scene")))
        return TransferFunction.load(default if self.tf is None else self.tf, overrides)

    def render_settings(self, base=None):
        """``base`` (a :class:`RenderSettings`, default the defaults) with the scene's refraction,
        multilevel and shading keys."""
        from ..renderer.kernel.raycaster import RenderSettings

        changes = {k: v for k, v in (("refraction", self.refraction),
                                     ("multilevel", self.multilevel)) if v is not None}
        try:
            return replace(base or RenderSettings(), **changes, **self.shading)
        except LfsimError as e:
            raise LfsimError(f"scene: {e}") from None

    def compositor_object(self, early_termination: float = 0.99):
        """None (the ray caster's front-to-back default) or :class:`MImDA` with γ."""
        if self.compositor == "dvr":
            return None
        from ..renderer.kernel.mimda import MImDA

        return MImDA(self.gamma, early_termination)

    def chain(self) -> tuple:
        """The enhancer chain, in order (:func:`lfsim.renderer.enhancers.chain_from_config`)."""
        from ..renderer.enhancers import chain_from_config

        return chain_from_config([_lists_to_tuples(e) for e in self.enhancers])

    def overlay(self):
        """The cursor as an :class:`~.overlays.Overlay`, or None."""
        if self.cursor is None:
            return None
        from .overlays import Overlay, cursor

        return Overlay(cursor(self.cursor["position"], size=self.cursor["size"]))

    @property
    def overlay_depth(self) -> bool:
        return bool(self.cursor and self.cursor["depth_clips_volume"])

    def mesh_overlays(self) -> list:
        """The meshes as :class:`~.meshes.MeshOverlay` (files loaded now)."""
        import numpy as np

        from .meshes import MeshOverlay

        out = []
        for m in self.meshes:
            transform = np.diag([m["scale"]] * 3 + [1.0])
            transform[:3, 3] = m["translate"]
            out.append(MeshOverlay(m["source"], frame=m["frame"], transform=transform,
                                   color=tuple(m["color"]), opacity=m["opacity"],
                                   occludes=m["occludes"]))
        return out

    def record(self, tf) -> dict:
        """What a render record stores: :meth:`to_dict` with the TF's control points (``tf``, the
        :class:`TransferFunction` used) and the keys flags replaced."""
        return {**self.to_dict(), "tf": tf.to_dict(), "overridden": list(self.overridden)}

    @classmethod
    def from_record(cls, d: dict, source: str) -> Scene:
        """Inverse of :meth:`record` (``overridden`` kept)."""
        if not isinstance(d, dict):
            raise LfsimError(f"{source} must be a table (got {type(d).__name__})")
        d = dict(d)
        overridden = tuple(d.pop("overridden", ()))
        return replace(cls.from_dict(d, source), overridden=overridden)


def scene_from(value, source: str, base: Path | None = None) -> Scene:
    """A scene from a spec's ``scene`` key (in file ``source``): a file name (relative to
    ``base``) or a table (its keys named ``scene.KEY`` in messages)."""
    if isinstance(value, str):
        path = Path(value)
        return Scene.load(path if path.is_absolute() or base is None else base / path)
    if isinstance(value, dict):
        return Scene.from_dict(value, source, base=base, path="scene.")
    raise LfsimError(f"{source}: scene={value!r} must be a scene file name or a table")


# -- readers of the tables ---------------------------------------------------------------------
def _tf(p: Params, base: Path | None):
    from ..renderer.tf.transfer_function import TransferFunction

    if "tf" not in p:
        p.raw("tf", None)
        return None
    value = p.raw("tf")
    try:
        if isinstance(value, dict):
            TransferFunction.from_dict(value)
            return value
        if not isinstance(value, str):
            raise LfsimError(f"must be a preset name, a TOML file or a table (got {value!r})")
        if value not in TransferFunction.presets() and base is not None \
                and not Path(value).is_absolute():
            value = str((base / value).resolve())
        TransferFunction.load(value)
    except LfsimError as e:
        raise LfsimError(f"{p.key('tf')}: {e}") from None
    return value


def _shading(t: Params) -> dict:
    out = {k: t.number(k, lo=0) for k in ("ambient", "diffuse", "specular") if k in t}
    if "shininess" in t:
        out["shininess"] = t.number("shininess", lo=0, lo_open=True)
    if "light" in t:
        out["light"] = t.vector("light", 3, nonzero=True, unit="(towards the light)")
    t.report_unused()
    return out


def _list(p: Params, key: str) -> list:
    value = p.raw(key, [])
    if not isinstance(value, list):
        raise LfsimError(f"{p.key(key)} must be an array of tables (write [[{key}]])")
    return value


def _enhancer(p: Params, i: int, config) -> dict:
    from ..renderer.enhancers import from_config, registered

    where = f"{p.key('enhancer')}[{i}]"
    kind = config.get("type") if isinstance(config, dict) else config
    if not isinstance(config, dict) or kind not in registered():
        raise LfsimError(f"{where}.type={kind!r} must be one of {', '.join(registered())}")
    try:
        from_config(_lists_to_tuples(config))            # validated by the tool itself
    except (LfsimError, TypeError, ValueError) as e:
        raise LfsimError(f"{where} ({config['type']}): {e}") from None
    return {k: _tuple(v) for k, v in config.items()}


def _cursor(t: Params) -> dict:
    out = {"position": t.vector("position", 3, unit="metres"),
           "size": t.number("size", 0.06, lo=0, lo_open=True, unit="metres"),
           "depth_clips_volume": t.boolean("depth_clips_volume", False)}
    t.report_unused()
    return out


def _mesh(p: Params, i: int, table, base: Path | None) -> dict:
    t = Params(table, p.source, f"{p.path}mesh[{i}].")
    source = t.string("source", REQUIRED)
    path = Path(source) if base is None or Path(source).is_absolute() else (base / source).resolve()
    if not path.is_file():
        raise LfsimError(f"{t.key('source')}={source!r}: no such mesh file ({path})")
    out = {"source": str(path), "frame": t.choice("frame", _MESH_FRAMES, "display"),
           "color": t.vector("color", 3, (0.85, 0.85, 0.8), lo=0, hi=1),
           "opacity": t.number("opacity", 1.0, lo=0, hi=1, lo_open=True),
           "occludes": t.boolean("occludes", True),
           "scale": t.number("scale", 1.0, lo=0, lo_open=True),
           "translate": t.vector("translate", 3, (0.0, 0.0, 0.0), unit="metres")}
    t.report_unused()
    return out


def _tuple(v):
    return tuple(_tuple(x) for x in v) if isinstance(v, (list, tuple)) else v


_lists_to_tuples = lambda d: {k: _tuple(v) for k, v in d.items()}  # noqa: E731


def _list_of(v):
    return [_list_of(x) for x in v] if isinstance(v, (list, tuple)) else v


def _lists(d: dict) -> dict:
    return {k: _list_of(v) for k, v in d.items()}
