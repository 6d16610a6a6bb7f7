"""Surface meshes (OBJ, PLY, STL, GLB/glTF; loaded by trimesh) drawn with the volume by depth.

An implant, a segmentation surface or a pointer inside a CT: a :class:`MeshOverlay` is a triangle
mesh with a colour, an opacity and one choice, per mesh, of how it meets the volume:

* ``occludes=True``: the mesh is solid. Its first hit along a ray, at distance ``t_mesh``, becomes
  that ray's ``t_max`` in the volume ray caster (the same per-lane cut as SPEC §5 "Overlay ...
  optionally their depth clips the volume rays"): the volume in front of the mesh is composited
  *over* the mesh colour, the volume behind it is hidden.
* ``occludes=False``: the mesh shines through (SPEC §5's default for overlays): its colour, times
  its opacity, is laid over the volume image whatever the depth.

Compositing, premultiplied RGBA per ray (``A over B = A + (1 - A_alpha) B``)::

    pixel = S over (V[0, t_occ] over O)

``O``: the first occluding surface (``(c a, a)``; ``0`` and ``t_occ = inf`` where none), ``S``: the
shine-through surfaces in front of it, front to back, ``V[0, t_occ]``: the volume cast with
``t_max = t_occ``. Surfaces behind an occluding one are hidden (meshes are depth-tested against
each other). A translucent shine-through mesh is met at every surface the ray crosses (a closed
one twice, entering and leaving: alpha ``1 - (1 - opacity)^2``), up to ``layers`` surfaces; a
translucent *occluding* mesh still ends the ray at its first surface (the volume behind it is
hidden, the mesh shows with its opacity over black). Shading is the overlays' flat colour times a
headlight, ``c (ambient + (1 - ambient) |n . d|)`` with the facet normal ``n`` (:mod:`.overlays`).

Frames. ``frame='display'``: vertices are display metres (SPEC §1 screen frame; the desktop
renderer's world metres). ``frame='model'``: vertices are in the placement's model frame (the
volume's box centred at the origin, longest side 1, :mod:`.placement`), so the mesh moves with the
volume; a surface in voxel index coordinates ``(x, y, z)`` (e.g. marching cubes of the same
volume, with its axes reversed to ``x, y, z``) takes ``transform=index_to_model(shape, spacing)``.
``transform`` (4x4, applied first) maps the file's coordinates into the frame, e.g. millimetres to
metres.

Ray tracing: Mitsuba 3 (already the observer's renderer), not trimesh's ray module. Mitsuba builds
its BVH in C++ and intersects on the rays' own backend (``llvm_ad_rgb`` or ``cuda_ad_rgb``, OptiX
on the GPU), taking the very Dr.Jit arrays of a :class:`.rays.RayBatch` or a camera's ``Rays``
without a copy to the host; trimesh's intersector is CPU/NumPy only and needs ``embreex`` or
``rtree`` besides (neither is a dependency). Measured on this 2-core CPU
(``benchmarks/meshes.py``: all 72 views of ``holovizio72`` at 160x120, 1.38 M Eq. 1 rays, a
5120-triangle sphere): Mitsuba 80-140 ms per trace with depth and shading, trimesh + Embree
383-415 ms for the first hits alone (plus copying the rays to NumPy), the same hit or miss on
every ray. trimesh loads, validates and hands over the triangles. The light field's rays are
Eq. 1's (``RayBatch.origin``/``direction``), so a mesh is drawn with the multiple-centre-of-
projection geometry of the volume, pixel for pixel.

The Mitsuba *observer* scene (:mod:`lfsim.observer.scene`) needs no mesh geometry: it predicts what
an eye sees of the projector images, and those already contain the mesh. The *ideal* view
(:func:`lfsim.observer.ideal.ideal_views`) traces the meshes along the eye's rays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..backend import mitsuba_variant_of, module_of
from ..errors import LfsimError
from .overlays import Mesh, Overlay
from .placement import Placement

#: file suffixes trimesh loads for us, and the format named in messages
FORMATS = {".obj": "OBJ", ".ply": "PLY", ".stl": "STL", ".glb": "GLB", ".gltf": "glTF"}
FRAMES = ("display", "model")


# -- loading -----------------------------------------------------------------------------------
def load_mesh(path) -> Any:
    """A ``trimesh.Trimesh`` from an OBJ, PLY, STL, GLB or glTF file (a scene is concatenated).

    Raises a one-line :class:`LfsimError` for a missing file, an unknown suffix, a file trimesh
    cannot parse, a mesh without triangles and non-finite vertices.
    """
    import trimesh

    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise LfsimError(f"mesh {path}: unknown format {path.suffix or '(no suffix)'!r}; "
                         f"use {', '.join(FORMATS.values())} ({', '.join(FORMATS)})")
    if not path.is_file():
        raise LfsimError(f"mesh file {path} not found")
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 -- trimesh raises many types (ValueError, KeyError...)
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise LfsimError(f"mesh {path}: not a readable {fmt} file ({msg})") from None
    return checked_mesh(mesh, str(path))


def checked_mesh(mesh, source: str = "mesh") -> Any:
    """``mesh`` (a ``trimesh.Trimesh``) if it has triangles and finite vertices, else
    :class:`LfsimError` naming ``source``."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise LfsimError(f"{source}: expected a triangle mesh (trimesh.Trimesh), got "
                         f"{type(mesh).__name__}; pass a file or trimesh.Trimesh")
    if len(mesh.faces) == 0 or len(mesh.vertices) < 3:
        raise LfsimError(f"{source}: the mesh is empty ({len(mesh.vertices)} vertices, "
                         f"{len(mesh.faces)} triangles); export it with its faces")
    bad = ~np.isfinite(np.asarray(mesh.vertices)).all(axis=1)
    if bad.any():
        raise LfsimError(f"{source}: {int(bad.sum())} vertices are NaN or infinite (first: "
                         f"vertex {int(np.argmax(bad))}); repair the mesh")
    return mesh


# -- one mesh ----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)            # identity: the transform is an array
class MeshOverlay:
    """A surface mesh drawn with the volume (module docstring).

    Parameters
    ----------
    source : str, Path or trimesh.Trimesh
        The mesh file (OBJ, PLY, STL, GLB, glTF) or an in-memory mesh.
    frame : {'display', 'model'}
        Frame of the (transformed) vertices: display metres or the placement's model frame.
    transform : (4, 4) array_like, optional
        Affine map from the file's coordinates into ``frame`` (applied first; default identity).
    color : (r, g, b)
        Linear RGB in [0, 1].
    opacity : float
        In (0, 1]; the mesh's alpha.
    occludes : bool
        True: solid, its depth clips the volume rays. False: shines through the volume.
    """

    source: Any
    frame: str = "display"
    transform: Any = None
    color: tuple[float, float, float] = (0.85, 0.85, 0.8)
    opacity: float = 1.0
    occludes: bool = True
    mesh: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.frame not in FRAMES:
            raise LfsimError(f"mesh frame {self.frame!r} must be one of {', '.join(FRAMES)}")
        m = np.eye(4) if self.transform is None else np.asarray(self.transform, dtype=np.float64)
        if m.shape != (4, 4) or not np.isfinite(m).all():
            raise LfsimError(f"mesh transform must be a finite 4x4 matrix (got shape {m.shape})")
        object.__setattr__(self, "transform", m)
        if not isinstance(self.occludes, (bool, np.bool_)):
            raise LfsimError(f"mesh occludes must be True or False (got {self.occludes!r})")
        if isinstance(self.source, (str, Path)):
            mesh = load_mesh(self.source)
        else:
            mesh = checked_mesh(self.source, "mesh")
        object.__setattr__(self, "mesh", mesh)
        self.glyph()                                    # validates colour and opacity now

    @property
    def name(self) -> str:
        return Path(self.source).name if isinstance(self.source, (str, Path)) else "trimesh"

    def vertices(self, placement=None) -> np.ndarray:
        """Vertices in display metres, (V, 3) float64. A ``'model'`` mesh needs ``placement``: a
        :class:`Placement` or the 4x4 model -> display matrix itself (e.g. an oriented volume's)."""
        m = self.transform
        if self.frame == "model":
            if placement is None:
                raise LfsimError(f"mesh {self.name} is in the model frame: give the volume's "
                                 "placement, or use frame='display'")
            m = model_matrix(placement) @ m
        v = np.asarray(self.mesh.vertices, dtype=np.float64)
        return v @ m[:3, :3].T + m[:3, 3]

    def glyph(self, placement=None) -> Mesh:
        """The :class:`.overlays.Mesh` glyph in display metres (identity placement if none)."""
        v = self.vertices(placement if placement is not None or self.frame == "display"
                          else Placement(scale=1.0))
        return Mesh(vertices=v, faces=np.asarray(self.mesh.faces), colour=tuple(self.color),
                    alpha=float(self.opacity))

    def to_dict(self) -> dict:
        """JSON-able description (what a render record stores)."""
        return {"source": str(self.source) if isinstance(self.source, (str, Path)) else None,
                "frame": self.frame, "transform": self.transform.tolist(),
                "color": [float(c) for c in self.color], "opacity": float(self.opacity),
                "occludes": bool(self.occludes), "vertices": len(self.mesh.vertices),
                "triangles": len(self.mesh.faces)}

    def __repr__(self) -> str:
        return (f"MeshOverlay({self.name}, {len(self.mesh.faces)} triangles, frame={self.frame}, "
                f"color={tuple(self.color)}, opacity={self.opacity:g}, "
                f"{'occludes' if self.occludes else 'shines through'})")


# -- several meshes, traced together --------------------------------------------------------------
@dataclass
class MeshHits:
    """Per ray (Dr.Jit arrays of the rays' module): ``front`` (Array4f, premultiplied RGBA of the
    shine-through surfaces in front of the first occluder), ``occluder`` (Array4f, that surface's
    RGBA, 0 where none) and ``t`` (Float, metres along the ray to it, ``inf`` where none: the
    volume's ``t_max``)."""

    front: Any
    occluder: Any
    t: Any

    def images(self, n_views: int, resolution: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """``(front, occluder)`` as ``(n_views, n_y, n_x, 4)`` float32 in lane order."""
        nx, ny = resolution

        def img(a):
            out = np.stack([np.asarray(c) for c in a], axis=-1)
            if out.shape[0] != n_views * nx * ny:
                raise LfsimError(f"{out.shape[0]} rays do not make {n_views} views of {nx}x{ny}")
            return out.reshape(n_views, ny, nx, 4).astype(np.float32, copy=False)
        return img(self.front), img(self.occluder)


class MeshSet:
    """Meshes placed in display metres and bound to Mitsuba for tracing.

    Parameters
    ----------
    meshes : sequence of MeshOverlay
    placement : the volume's :class:`Placement` or 4x4 model -> display matrix (needed by
        ``'model'`` meshes).
    ambient : shading floor in [0, 1]. layers : surfaces followed per ray (>= 1).
    """

    def __init__(self, meshes, placement=None, *, ambient: float = 0.3,
                 layers: int = 4):
        self.meshes = tuple(meshes)
        for m in self.meshes:
            if not isinstance(m, MeshOverlay):
                raise LfsimError(f"meshes must be MeshOverlay objects (got {type(m).__name__})")
        self.placement = placement
        self.overlay = Overlay(tuple(m.glyph(placement) for m in self.meshes), ambient=ambient,
                               layers=layers)
        self._occludes: dict = {}

    @property
    def occludes(self) -> bool:
        """Whether any mesh clips the volume (then :meth:`trace`'s ``t`` is a useful ``t_max``)."""
        return any(m.occludes for m in self.meshes)

    def __bool__(self) -> bool:
        return bool(self.meshes)

    def __repr__(self) -> str:
        body = "".join(f"\n  {m!r}," for m in self.meshes)
        return f"MeshSet({self.placement!r}, meshes=[{body}\n])"

    def to_list(self) -> list[dict]:
        return [m.to_dict() for m in self.meshes]

    def trace(self, rays=None, *, origin=None, direction=None) -> MeshHits:
        """Intersect the meshes with ``rays`` (``.origin``/``.direction``: a :class:`.RayBatch`
        or renderer ``Rays``) or explicit Array3f ``origin``/``direction`` (m, unit vectors)."""
        import drjit as dr

        o, d = (rays.origin, rays.direction) if rays is not None else (origin, direction)
        m, n = module_of(o), dr.width(o)
        if not self.meshes:
            zero = m.Array4f(dr.zeros(m.Float, n))
            return MeshHits(zero, m.Array4f(zero), dr.full(m.Float, math.inf, n))
        variant = mitsuba_variant_of(o)
        mi, scene, table = self.overlay._bind(variant)
        if variant not in self._occludes:
            occ = np.array([mesh.occludes for mesh in self.meshes], np.uint32)
            self._occludes[variant] = mi.UInt32(occ)
        front, occluder, t = _trace(mi, scene, table, self._occludes[variant], mi.Point3f(o),
                                    mi.Vector3f(d), self.overlay)
        conv = (lambda a: m.Array4f(*(m.Float(dr.detach(c)) for c in a)))
        return MeshHits(conv(front), conv(occluder), m.Float(dr.detach(t)))


def compose(volume_rgba, front, occluder):
    """``front over (volume over occluder)``, premultiplied RGBA (..., 4) NumPy arrays; the volume
    must have been cast with ``t_max = MeshHits.t`` where meshes occlude."""
    volume_rgba, front, occluder = (np.asarray(a, np.float32) for a in (volume_rgba, front,
                                                                        occluder))
    if not volume_rgba.shape == front.shape == occluder.shape or volume_rgba.shape[-1] != 4:
        raise LfsimError(f"volume and mesh images must have the same shape (..., 4) (got "
                         f"{volume_rgba.shape}, {front.shape}, {occluder.shape})")
    under = volume_rgba + (1.0 - volume_rgba[..., 3:4]) * occluder
    return front + (1.0 - front[..., 3:4]) * under


def render_view(renderer, rays, views, meshes: MeshSet | None, *, frames: int = 0,
                max_frames: int = 100, t_max=None) -> tuple[np.ndarray, list]:
    """Render ``rays`` (a camera's ``Rays``, row by row, ``rays.width`` wide) with ``renderer``
    (a :class:`~lfsim.renderer.renderer.VolumeRenderer`) and composite ``meshes`` by depth.

    ``frames`` > 0 renders that many frames, 0 until the working set converges. ``t_max``
    (optional per-lane Float, m) is a further cut, e.g. an overlay's depth; the nearer one wins.
    Returns the ``(H, W, 4)`` premultiplied RGBA image and the frames.
    """
    import drjit as dr

    hits = meshes.trace(rays) if meshes else None
    if hits is not None and meshes.occludes:
        t_max = hits.t if t_max is None else dr.minimum(t_max, hits.t)
    if frames:
        out = [renderer.frame(rays, views, t_max=t_max) for _ in range(int(frames))]
    else:
        out = renderer.converge(rays, views, max_frames=max_frames, t_max=t_max)
    w = rays.width
    h = dr.width(rays.direction) // w
    image = out[-1].output.image(w, h)
    if hits is not None:
        front, occluder = hits.images(1, (w, h))
        image = compose(image, front[0], occluder[0])
    return image, out


def meshes_from_record(record, placement: Placement | None) -> MeshSet | None:
    """The meshes a light field was rendered with, from its :class:`.provenance.RenderRecord`
    (``renderer.overlay.meshes``, as :meth:`MeshOverlay.to_dict` wrote them), re-loaded from their
    files; ``None`` when the record has none. So ``lfsim observe`` draws them in the ideal view."""
    overlay = (record.renderer.get("overlay") if record is not None else None) or {}
    specs = overlay.get("meshes", []) if isinstance(overlay, dict) else []
    out = []
    for d in specs:
        if not isinstance(d, dict) or not isinstance(d.get("source"), str):
            raise LfsimError(f"the light field's render record holds a mesh without a file "
                             f"({d!r}); re-render it with lfsim lightfield --mesh FILE")
        out.append(MeshOverlay(d["source"], frame=d.get("frame", "display"),
                               transform=d.get("transform"), color=tuple(d.get("color", (1, 1, 1))),
                               opacity=d.get("opacity", 1.0), occludes=d.get("occludes", True)))
    return mesh_set(out, placement)


def model_matrix(placement) -> np.ndarray:
    """The 4x4 model -> display matrix of a :class:`Placement`, or ``placement`` itself if it is
    one (checked: finite, 4x4)."""
    if isinstance(placement, Placement):
        return placement.model_to_display()
    m = np.asarray(placement, dtype=np.float64)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        raise LfsimError(f"a mesh placement is a Placement or a finite 4x4 model -> display "
                         f"matrix (got {type(placement).__name__} of shape {m.shape})")
    return m


def mesh_set(meshes, placement=None) -> MeshSet | None:
    """``None`` for no meshes, a :class:`MeshSet` as it is, else a new one from the sequence."""
    if meshes is None or isinstance(meshes, MeshSet):
        return meshes or None
    meshes = tuple(meshes)
    return MeshSet(meshes, placement) if meshes else None


# -- the command line's --mesh FILE[:key=value...] ----------------------------------------------
_SPEC_KEYS = ("frame", "color", "opacity", "occludes", "scale", "translate")


def parse_mesh_spec(text: str) -> MeshOverlay:
    """``FILE[:frame=display|model][:color=R,G,B][:opacity=A][:occludes=yes|no][:scale=S]
    [:translate=X,Y,Z]`` -> :class:`MeshOverlay`; ``scale`` then ``translate`` make the transform
    (e.g. ``scale=0.001`` for a file in millimetres, into display metres)."""
    path, *opts = str(text).split(":")
    kw: dict = {}
    scale, shift = 1.0, np.zeros(3)
    for opt in opts:
        key, sep, value = opt.partition("=")
        if not sep or key not in _SPEC_KEYS:
            raise LfsimError(f"--mesh {text}: option {opt!r} is not key=value with a key of "
                             f"{', '.join(_SPEC_KEYS)}")
        try:
            if key == "frame":
                kw["frame"] = value
            elif key == "color":
                kw["color"] = _numbers(value, 3)
            elif key == "opacity":
                kw["opacity"] = float(value)
            elif key == "occludes":
                if value.lower() not in ("yes", "no", "true", "false", "1", "0"):
                    raise ValueError
                kw["occludes"] = value.lower() in ("yes", "true", "1")
            elif key == "scale":
                scale = float(value)
                if not (math.isfinite(scale) and scale > 0):
                    raise ValueError
            else:
                shift = np.array(_numbers(value, 3))
        except ValueError:
            raise LfsimError(f"--mesh {text}: bad value in {opt!r} (frame=display|model, "
                             "color=R,G,B, opacity=A, occludes=yes|no, scale=S > 0, "
                             "translate=X,Y,Z)") from None
    m = np.eye(4)
    m[:3, :3] *= scale
    m[:3, 3] = shift
    return MeshOverlay(path, transform=m, **kw)


def _numbers(text: str, n: int) -> tuple:
    v = tuple(float(x) for x in text.split(","))
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ValueError
    return v


# -- tracing ------------------------------------------------------------------------------------
def _trace(mi, scene, table, occludes, o, d, overlay: Overlay):
    """Follow up to ``overlay.layers`` surfaces per ray: shine-through ones are composited front
    to back into ``front``; the first occluding one ends the ray (its RGBA and distance)."""
    import drjit as dr

    glyph_of, colour, alpha, _, _ = table
    front, occluder = mi.Vector4f(0.0), mi.Vector4f(0.0)
    t_occ = dr.full(mi.Float, math.inf, dr.width(o))
    ray, active = mi.Ray3f(o, d), mi.Bool(True)
    for _ in range(overlay.layers):
        # ---- next surface, its mesh and shaded colour --------------------------------------------
        si = scene.ray_intersect(ray, active)
        active &= si.is_valid()
        g = dr.gather(mi.UInt32, glyph_of, dr.reinterpret_array(mi.UInt32, si.shape), active)
        a = dr.select(active, dr.gather(mi.Float, alpha, g, active), 0.0)
        shade = overlay.ambient + (1.0 - overlay.ambient) * dr.abs(dr.dot(si.n, d))
        c = dr.gather(mi.Color3f, colour, g, active) * shade * a
        rgba = mi.Vector4f(c.x, c.y, c.z, a)
        solid = active & (dr.gather(mi.UInt32, occludes, g, active) == 1)
        # ---- an occluder ends the ray; a shine-through surface is laid under what is in front ----
        occluder = dr.select(solid, rgba, occluder)
        t_occ = dr.select(solid, dr.dot(si.p - o, d), t_occ)     # exact t from the first origin
        front += dr.select(active & ~solid, (1.0 - front.w) * rgba, 0.0)
        active &= ~solid & (front.w < 1.0 - 1e-6)
        ray = si.spawn_ray(d)
    return front, occluder, t_occ
