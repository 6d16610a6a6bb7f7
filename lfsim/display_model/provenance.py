"""What a light field was rendered from: the record its EXR carries so it can be reproduced.

:class:`RenderRecord` holds everything but the display (which the EXR already stores in full as
``lfsim.display``): the placement, the transfer function's control points (not a preset name, so a
later edit of a preset cannot silently change what the file means), the renderer settings, the
store (path as given and its content digest from the manifest) and the lfsim version. It is written
as JSON to the ``lfsim.render`` attribute of every part (:mod:`.exr`), for example::

    {"lfsim_version": "0.1.0",
     "store": {"path": "embryo.lfs", "content_digest": "3f2a..."},
     "placement": {"position": [0.1, 0, 0], "rotation_deg": [0, 0, 0], "scale": 0.43},
     "transfer_function": {"type": "piecewise_linear", "name": "ct_bone", "extinction": [...], ...},
     "renderer": {"settings": {...RenderSettings...}, "working_set": {...WorkingSetSettings...},
                  "culling": true, "frames": 4, "overlay": null}}

``lfsim observe`` rebuilds the ideal-view renderer from it (:meth:`RenderRecord.render_settings`,
:meth:`RenderRecord.working_set`) and checks the store it is given against the digest.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from ..errors import LfsimError
from .placement import Placement

#: EXR header attribute holding the record as JSON
HEADER = "lfsim.render"
_KEYS = ("lfsim_version", "store", "placement", "transfer_function", "renderer")


@dataclass(frozen=True)
class RenderRecord:
    """How a light field was rendered (see the module docstring for the JSON shape).

    placement : Placement. tf : TransferFunction. store_path : the store as the renderer was given
    it. store_digest : the store manifest's ``content_digest`` (SHA-256 hex). renderer : ``{'settings':
    RenderSettings fields, 'working_set': WorkingSetSettings fields, 'culling': bool, 'frames':
    int, 'overlay': None or a JSON table of the cursor and meshes, 'scene': the scene (optional,
    :meth:`.scene.Scene.record`)}``. version : the lfsim that
    rendered it.
    """

    placement: Placement
    tf: Any                                       # TransferFunction (imported lazily)
    store_path: str
    store_digest: str
    renderer: dict = field(default_factory=dict)
    version: str = ""

    @classmethod
    def of(cls, store, placement, tf, settings, working_set, *, culling: bool = True,
           frames: int = 0, overlay: dict | str | None = None,
           scene: dict | None = None) -> RenderRecord:
        """The record of a render of ``store`` (a :class:`BrickStore`) with these settings
        (``RenderSettings``, ``WorkingSetSettings``); ``scene`` is
        :meth:`lfsim.display_model.scene.Scene.record` (compositor, enhancer chain, overlays)."""
        from .. import __version__

        return cls(placement, tf, str(store.path), str(store.manifest["content_digest"]),
                   {"settings": dataclasses.asdict(settings),
                    "working_set": dataclasses.asdict(working_set), "culling": bool(culling),
                    "frames": int(frames), "overlay": overlay,
                    **({} if scene is None else {"scene": scene})}, __version__)

    # -- JSON ------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"lfsim_version": self.version,
                "store": {"path": self.store_path, "content_digest": self.store_digest},
                "placement": self.placement.to_dict(), "transfer_function": self.tf.to_dict(),
                "renderer": self.renderer}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, source: str) -> RenderRecord:
        """Parse the ``lfsim.render`` attribute; anything malformed is a one-line
        :class:`LfsimError` naming ``source``."""
        from ..renderer.tf.transfer_function import TransferFunction

        try:
            d = json.loads(text)
        except (TypeError, ValueError) as e:
            raise LfsimError(f"{source}: the {HEADER} header is not valid JSON ({e}); "
                             "re-render the light field with lfsim lightfield") from None
        if not isinstance(d, dict) or set(d) != set(_KEYS):
            got = sorted(d) if isinstance(d, dict) else type(d).__name__
            raise LfsimError(f"{source}: the {HEADER} header must hold exactly the keys "
                             f"{', '.join(_KEYS)} (got {got}); re-render the light field")
        store, renderer = d["store"], d["renderer"]
        if (not isinstance(store, dict) or not isinstance(store.get("path"), str)
                or not isinstance(store.get("content_digest"), str)):
            raise LfsimError(f"{source}: {HEADER}.store must hold a path and a content_digest "
                             f"string (got {store!r})")
        if not isinstance(renderer, dict):
            raise LfsimError(f"{source}: {HEADER}.renderer must be a table (got {renderer!r})")
        try:
            tf = TransferFunction.from_dict(d["transfer_function"])
        except LfsimError as e:
            raise LfsimError(f"{source}: {HEADER}.transfer_function: {e}") from None
        return cls(Placement.from_dict(d["placement"], f"{source}: {HEADER}.placement"), tf,
                   store["path"], store["content_digest"], renderer, str(d["lfsim_version"]))

    # -- the renderer it describes ---------------------------------------------------------
    def render_settings(self):
        """The :class:`RenderSettings` of the render (defaults where the record has none)."""
        from ..renderer.kernel.raycaster import RenderSettings

        return RenderSettings.from_dict(self.renderer.get("settings", {}))

    def working_set(self):
        """The :class:`WorkingSetSettings` of the render (defaults where the record has none)."""
        from ..renderer.octree.working_set import WorkingSetSettings

        d = self.renderer.get("working_set", {})
        try:
            return WorkingSetSettings(**d)
        except TypeError as e:
            raise LfsimError(f"{HEADER}.renderer.working_set: {e}") from None

    def scene(self):
        """The :class:`~.scene.Scene` of the render (an empty scene for a record without one: a
        light field rendered before scenes, plain DVR)."""
        from .scene import Scene

        d = self.renderer.get("scene")
        return Scene() if d is None else Scene.from_record(d, f"{HEADER}.renderer.scene")

    @property
    def culling(self) -> bool:
        return bool(self.renderer.get("culling", True))
