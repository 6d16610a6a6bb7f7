"""Overlay: surface objects (3D cursor, tool glyphs, text labels) drawn over the volume (SPEC §5).

Glyphs are small frozen records placed in display space (metres, ``(x, y, z)``): :class:`Sphere`
(the probe), :class:`Box` (cursor arms), :class:`Quad` (the clip plane), :class:`Mesh` (any
triangle mesh, e.g. a ``trimesh.Trimesh`` via :meth:`Mesh.from_mesh`) and :class:`Label` (text on a
quad facing the viewers, ``+z``). :class:`Overlay` loads them into a Mitsuba 3 scene and intersects
them with the *same* rays as the volume (a :class:`.rays.RayBatch` or renderer ``Rays``), so the
overlay has the light field's multiple-centre-of-projection geometry (Eq. 1) for free. (SPEC §5
says "rasterised"; a projector's Eq. 1 rays do not share one centre of projection, so a pinhole
rasteriser could not match the volume pixel for pixel, while ray casting does.)

Shading is flat colour times a headlight: ``c (ambient + (1 - ambient) |n . d|)``; the result is
premultiplied RGBA ``(c shade alpha, alpha)``. A label's alpha is its glyph coverage (rasterised
with Pillow); where it is 0, and behind translucent glyphs, the ray goes on to the next surface:
up to ``layers`` surfaces are composited front to back.

Compositing (:func:`composite_overlay`):

* default, no depth test: the overlay is laid *over* the volume image (it shines through);
* depth-combined: the volume is cast with ``t_max = overlay_t_max(...)`` (the distance of the
  first surface with alpha >= ``depth_alpha``, ``inf`` where none), then laid over the overlay, so
  the overlay's depth clips the volume rays. Not with refraction: a bent ray no longer runs along
  the straight ray the overlay was intersected with. Translucent glyphs in front of that surface
  are composited behind the clipped volume (an approximation).

Backends: Mitsuba's ``llvm_ad_rgb``/``cuda_ad_rgb`` variant is chosen from the rays' backend.
Its arrays (``drjit.llvm.ad``) wrap the same JIT variables as ``drjit.llvm``: converting in and
out is a type change without a copy (measured: 40 us for 10 M floats, same variable index).
Per-glyph colours, alphas and the label atlas are data (gathered by shape id), not kernel
literals, so a new :class:`Overlay` with moved, recoloured or relabelled glyphs reuses the kernel
(tested). Building its scene takes about 2 ms, but releasing the previous scene after a large
trace makes Mitsuba flush Dr.Jit's memory cache: 150-350 ms after 4 x 800x600 rays on 2 cores
(``dr.flush_malloc_cache()`` alone costs the same). Keep an Overlay while its glyphs stand still.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from ..backend import mitsuba_variant_of, module_of
from .._params import number
from ..errors import LfsimError
from ..renderer._device import aligned


# -- glyphs ----------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Glyph:
    """What every glyph has: ``colour`` (linear RGB in [0, 1]) and ``alpha`` (in (0, 1]),
    keyword-only. Subclasses add their geometry and ``shape(mi)``, the Mitsuba shape dict (or
    ``mi.Mesh``) in display metres."""

    colour: tuple[float, float, float] = (1.0, 0.85, 0.2)
    alpha: float = 1.0

    def __post_init__(self) -> None:
        c = _vec(self, "colour", 3)
        if not all(0.0 <= x <= 1.0 for x in c):
            raise LfsimError(f"{type(self).__name__}.colour must be RGB in [0, 1] (got {c})")
        number(self.alpha, f"{type(self).__name__}.alpha", lo=0, hi=1, lo_open=True)

    def mask(self) -> np.ndarray | None:
        """Coverage texture (H, W) in [0, 1] over the glyph's uv square, or None (uniform)."""
        return None


@dataclass(frozen=True)
class Sphere(Glyph):
    """A sphere (the probe's glyph): ``center`` (m), ``radius`` (m, > 0). Exact intersection."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        _vec(self, "center", 3)
        _positive(self, "radius")

    def shape(self, mi) -> dict:
        return {"type": "sphere", "center": list(self.center), "radius": float(self.radius)}


@dataclass(frozen=True)
class Box(Glyph):
    """An axis-aligned box: ``center`` (m) and edge lengths ``size`` ``(x, y, z)`` (m, > 0)."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    size: tuple[float, float, float] = (0.01, 0.01, 0.01)

    def __post_init__(self) -> None:
        super().__post_init__()
        _vec(self, "center", 3)
        if min(_vec(self, "size", 3)) <= 0:
            raise LfsimError(f"Box.size must be three lengths > 0 m (got {self.size})")

    def shape(self, mi) -> dict:
        to_world = mi.ScalarTransform4f().translate(list(self.center)).scale(
            [s / 2 for s in self.size])  # Mitsuba's cube spans [-1, 1]^3
        return {"type": "cube", "to_world": to_world}


@dataclass(frozen=True)
class Quad(Glyph):
    """A parallelogram with corners ``center +- u +- v``; ``u``, ``v`` perpendicular half-edge
    vectors (m). Its uv square runs along ``u`` (0 -> 1) and ``v`` (0 -> 1, bottom to top)."""

    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    u: tuple[float, float, float] = (0.1, 0.0, 0.0)
    v: tuple[float, float, float] = (0.0, 0.1, 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        _vec(self, "center", 3)
        u, v = np.array(_vec(self, "u", 3)), np.array(_vec(self, "v", 3))
        nu, nv = np.linalg.norm(u), np.linalg.norm(v)
        if nu == 0 or nv == 0 or abs(u @ v) > 1e-9 * nu * nv:
            raise LfsimError(f"Quad.u and Quad.v must be non-zero and perpendicular "
                             f"(got u={self.u}, v={self.v})")

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)

    def shape(self, mi) -> dict:
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = self.u, self.v, self.normal, self.center
        return {"type": "rectangle", "to_world": mi.ScalarTransform4f(m.tolist())}


@dataclass(frozen=True)
class Mesh(Glyph):
    """A triangle mesh: ``vertices`` (V, 3) metres, ``faces`` (F, 3) vertex indices."""

    vertices: Any = None
    faces: Any = None

    def __post_init__(self) -> None:
        super().__post_init__()
        v = np.asarray(self.vertices, dtype=np.float32)
        f = np.asarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3 or not np.isfinite(v).all():
            raise LfsimError(f"Mesh.vertices must be a finite (V, 3) array, V >= 3 (got {v.shape})")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 1 or f.min() < 0 or f.max() >= len(v):
            raise LfsimError(f"Mesh.faces must be (F, 3) indices into the {len(v)} vertices")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f.astype(np.uint32))

    @classmethod
    def from_mesh(cls, mesh, **look) -> Mesh:
        """From any object with ``.vertices`` and ``.faces`` (e.g. ``trimesh.Trimesh``)."""
        return cls(vertices=mesh.vertices, faces=mesh.faces, **look)

    def shape(self, mi):
        out = mi.Mesh("overlay_mesh", vertex_count=len(self.vertices), face_count=len(self.faces))
        params = mi.traverse(out)
        params["vertex_positions"] = mi.Float(aligned(self.vertices, np.float32))
        params["faces"] = mi.UInt32(aligned(self.faces, np.uint32))
        params.update()
        return out

    def __repr__(self) -> str:
        return (f"Mesh({len(self.vertices)} vertices, {len(self.faces)} faces, "
                f"colour={self.colour}, alpha={self.alpha})")


@dataclass(frozen=True)
class Label(Glyph):
    """Flat text facing the viewers (``+z``), centred at ``position`` (m), ``height`` m tall;
    its width follows the text. ``texels`` is the rasterised line height in pixels."""

    text: str = ""
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    height: float = 0.03
    texels: int = 48

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.text, str) or not self.text.strip():
            raise LfsimError(f"Label.text must be a non-empty string (got {self.text!r})")
        _vec(self, "position", 3)
        _positive(self, "height")
        if not (isinstance(self.texels, int) and 8 <= self.texels <= 512):
            raise LfsimError(f"Label.texels must be an integer in [8, 512] (got {self.texels!r})")

    def mask(self) -> np.ndarray:
        return _rasterise(self.text, self.texels)

    def quad(self) -> Quad:
        h, w = self.mask().shape
        return Quad(center=self.position, u=(self.height * w / h / 2, 0.0, 0.0),
                    v=(0.0, self.height / 2, 0.0), colour=self.colour, alpha=self.alpha)

    def shape(self, mi) -> dict:
        return self.quad().shape(mi)


def cursor(position, *, size: float = 0.04, thickness: float | None = None,
           colour=(1.0, 1.0, 1.0), alpha: float = 1.0) -> tuple[Box, Box, Box]:
    """A 3D cursor: three thin boxes along ``x``, ``y``, ``z`` crossing at ``position`` (m);
    arms ``size`` m long, ``thickness`` m thick (default ``size / 15``)."""
    t = size / 15 if thickness is None else thickness
    sizes = [(size, t, t), (t, size, t), (t, t, size)]
    return tuple(Box(center=tuple(position), size=s, colour=colour, alpha=alpha) for s in sizes)


def clip_plane_quad(normal, offset: float, *, half_size=(0.2, 0.15), center=None,
                    colour=(0.3, 0.7, 1.0), alpha: float = 0.3) -> Quad:
    """The clip plane ``n . x + offset = 0`` (SPEC §4) as a translucent quad.

    ``center`` (default: the plane's point nearest the origin, projected if given off the plane);
    ``half_size`` (m) along in-plane axes ``u`` (horizontal where possible) and ``v``.
    """
    n = np.asarray(normal, dtype=np.float64)
    if n.shape != (3,) or not np.isfinite(n).all() or np.linalg.norm(n) == 0:
        raise LfsimError(f"clip plane normal must be three finite numbers, not all 0 "
                         f"(got {normal!r})")
    n = n / np.linalg.norm(n)
    c = -offset * n if center is None else np.asarray(center, float)
    c = c - (n @ c + offset) * n                                   # onto the plane
    up = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.array([0.0, 0.0, 1.0])
    u = np.cross(up, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return Quad(center=tuple(c), u=tuple(u * half_size[0]), v=tuple(v * half_size[1]),
                colour=colour, alpha=alpha)


# -- tracing ---------------------------------------------------------------------------------
@dataclass
class OverlayHits:
    """What the overlay gives per ray (Dr.Jit arrays of the rays' module).

    rgba : Array4f, premultiplied colour and alpha of the composited overlay surfaces.
    t : Float, metres along the ray to the first surface with alpha >= ``depth_alpha``; ``inf``
        where none (the volume ray caster's ``t_max`` in depth-combined mode).
    """

    rgba: Any
    t: Any

    def to_images(self, n_views: int, resolution: tuple[int, int]) -> np.ndarray:
        """RGBA as ``(n_views, n_y, n_x, 4)`` float32 in :class:`.rays.RayBatch` lane order."""
        nx, ny = resolution
        a = np.stack([np.asarray(c) for c in self.rgba], axis=-1)
        if a.shape[0] != n_views * nx * ny:
            raise LfsimError(f"{a.shape[0]} rays do not make {n_views} views of {nx}x{ny}")
        return a.reshape(n_views, ny, nx, 4).astype(np.float32, copy=False)


@dataclass(frozen=True)
class Overlay:
    """A set of glyphs, intersected with the volume's rays by Mitsuba 3.

    Parameters
    ----------
    glyphs : sequence of glyphs
        :class:`Sphere`, :class:`Box`, :class:`Quad`, :class:`Mesh`, :class:`Label`.
    ambient : float
        Shading floor in [0, 1]: ``shade = ambient + (1 - ambient) |n . d|``.
    layers : int
        Surfaces composited front to back per ray (>= 1).
    depth_alpha : float
        A surface at least this opaque sets the ray's depth ``t`` (in (0, 1]).
    """

    glyphs: tuple = ()
    ambient: float = 0.3
    layers: int = 4
    depth_alpha: float = 0.5
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "glyphs", tuple(self.glyphs))
        for g in self.glyphs:
            if not isinstance(g, Glyph):
                raise LfsimError(f"overlay glyphs must be Sphere, Box, Quad, Mesh or Label "
                                 f"(got {type(g).__name__})")
        if not 0.0 <= self.ambient <= 1.0:
            raise LfsimError(f"overlay ambient must be in [0, 1] (got {self.ambient!r})")
        if not (isinstance(self.layers, int) and self.layers >= 1):
            raise LfsimError(f"overlay layers must be an integer >= 1 (got {self.layers!r})")
        if not 0.0 < self.depth_alpha <= 1.0:
            raise LfsimError(f"overlay depth_alpha must be in (0, 1] (got {self.depth_alpha!r})")

    def trace(self, rays=None, *, origin=None, direction=None) -> OverlayHits:
        """Intersect the glyphs with ``rays`` (anything with ``.origin``/``.direction``, e.g. a
        :class:`.rays.RayBatch`) or with explicit Array3f ``origin``/``direction`` (m, unit).

        Sets Mitsuba's variant to the rays' backend (``llvm_ad_rgb``/``cuda_ad_rgb``) if another
        one is active. Returns arrays of the rays' own module (e.g. ``drjit.llvm``)."""
        import drjit as dr

        o, d = (rays.origin, rays.direction) if rays is not None else (origin, direction)
        m = module_of(o)
        n = dr.width(o)
        if not self.glyphs:
            return OverlayHits(m.Array4f(dr.zeros(m.Float, n)), dr.full(m.Float, math.inf, n))
        mi, scene, table = self._bind(mitsuba_variant_of(o))
        rgba, t = _trace(mi, scene, table, mi.Point3f(o), mi.Vector3f(d), self)
        return OverlayHits(m.Array4f(*(m.Float(dr.detach(c)) for c in rgba)),
                           m.Float(dr.detach(t)))

    def _bind(self, variant: str):
        """Mitsuba (set to ``variant``), scene and per-glyph tables for ``variant``; cached."""
        import mitsuba as mi

        if mi.variant() != variant:
            mi.set_variant(variant)
        if variant not in self._cache:
            scene = mi.load_dict({"type": "scene"} | {f"g{k:04d}": g.shape(mi)
                                                       for k, g in enumerate(self.glyphs)})
            self._cache[variant] = (mi, scene, _tables(mi, scene, self.glyphs))
        return self._cache[variant]

    def __repr__(self) -> str:
        body = "".join(f"\n  {g!r}," for g in self.glyphs)
        return (f"Overlay(ambient={self.ambient:g}, layers={self.layers}, "
                f"depth_alpha={self.depth_alpha:g}, glyphs=[{body}\n])")


def overlay_t_max(overlay: Overlay, rays) -> Any:
    """Per-ray ``t_max`` (m, ``inf`` where no surface) for the depth-combined mode."""
    return overlay.trace(rays).t


def composite_overlay(volume_rgba, overlay_rgba, *, depth_test: bool = False):
    """Combine a volume image and an overlay image, both premultiplied RGBA.

    ``depth_test=False``: ``overlay over volume`` (the overlay shines through).
    ``depth_test=True``: ``volume over overlay``; the volume must have been cast with
    ``t_max = overlay_t_max(...)``. Takes NumPy arrays (..., 4) or Dr.Jit ``Array4f``.
    """
    front, back = (volume_rgba, overlay_rgba) if depth_test else (overlay_rgba, volume_rgba)
    if type(front).__module__.startswith("drjit"):
        return front + (1.0 - front.w) * back
    front, back = np.asarray(front), np.asarray(back)
    if front.shape != back.shape or front.shape[-1] != 4:
        raise LfsimError(f"volume and overlay images must have the same shape (..., 4) "
                         f"(got {np.shape(volume_rgba)} and {np.shape(overlay_rgba)})")
    return front + (1.0 - front[..., 3:4]) * back


# -- helpers ---------------------------------------------------------------------------------
def _trace(mi, scene, table, o, d, overlay: Overlay):
    """Front-to-back compositing of up to ``overlay.layers`` surfaces along each ray."""
    import drjit as dr

    glyph_of, colour, alpha, atlas_rect, atlas = table
    rgba = mi.Vector4f(0.0)
    t_depth = dr.full(mi.Float, math.inf, dr.width(o))
    ray = mi.Ray3f(o, d)
    active = mi.Bool(True)
    for _ in range(overlay.layers):
        # ---- next surface and its glyph -----------------------------------------------------
        si = scene.ray_intersect(ray, active)
        active &= si.is_valid()
        g = dr.gather(mi.UInt32, glyph_of, dr.reinterpret_array(mi.UInt32, si.shape), active)
        # ---- flat colour x headlight; label coverage from the atlas ---------------------------
        shade = overlay.ambient + (1.0 - overlay.ambient) * dr.abs(dr.dot(si.n, d))
        a = dr.gather(mi.Float, alpha, g, active)
        if atlas is not None:
            r = dr.gather(mi.Vector4f, atlas_rect, g, active)
            uv = mi.Point2f(dr.lerp(r.x, r.z, si.uv.x), dr.lerp(r.y, r.w, 1.0 - si.uv.y))
            a *= dr.select(r.z > r.x, atlas.eval(uv, active)[0], 1.0)
        a = dr.select(active, a, 0.0)
        c = dr.gather(mi.Color3f, colour, g, active) * shade * a
        # ---- composite, record depth, continue behind -----------------------------------------
        w = 1.0 - rgba.w
        rgba += w * mi.Vector4f(c.x, c.y, c.z, a)
        t_hit = dr.dot(si.p - o, d)                                 # exact t from the first origin
        t_depth = dr.select(active & (a >= overlay.depth_alpha) & dr.isinf(t_depth), t_hit, t_depth)
        active &= rgba.w < 1.0 - 1e-6
        ray = si.spawn_ray(d)
    return rgba, t_depth


def _tables(mi, scene, glyphs):
    """Shape registry id -> glyph index, per-glyph colour/alpha, and the label atlas."""
    import drjit as dr

    ids = [int(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(s))[0]) for s in scene.shapes()]
    glyph_of = np.zeros(max(ids) + 1, np.uint32)
    for s, i in zip(scene.shapes(), ids):
        glyph_of[i] = int(s.id()[1:])                               # ids are 'g0007'
    colour = np.array([g.colour for g in glyphs], np.float32)
    alpha = np.array([g.alpha for g in glyphs], np.float32)
    rects, atlas = _atlas([g.mask() for g in glyphs])
    # aligned copies: Dr.Jit bakes the alignment of mapped NumPy memory into kernels
    def up(a):
        return mi.Float(aligned(a, np.float32))

    tex = None if atlas is None else mi.Texture2f(mi.TensorXf(up(atlas), shape=(*atlas.shape, 1)))
    return (mi.UInt32(aligned(glyph_of, np.uint32)), mi.Color3f(*(up(c) for c in colour.T)),
            up(alpha), mi.Vector4f(*(up(r) for r in rects.T)), tex)


def _atlas(masks: Sequence[np.ndarray | None], gap: int = 2):
    """Stack masks vertically (``gap`` zero rows between, so bilinear lookups do not bleed).

    Returns per-glyph rectangles ``(x0, y0, x1, y1)`` in normalised atlas coordinates (all 0
    for untextured glyphs) and the atlas (H, W) float32, or None if no glyph has a mask.
    """
    rects = np.zeros((len(masks), 4), np.float32)
    present = [m for m in masks if m is not None]
    if not present:
        return rects, None
    width = max(m.shape[1] for m in present)
    height = sum(m.shape[0] + gap for m in present)
    atlas = np.zeros((height, width), np.float32)
    y = 0
    for k, m in enumerate(masks):
        if m is None:
            continue
        h, w = m.shape
        atlas[y:y + h, :w] = m
        rects[k] = (0.0, y / height, w / width, (y + h) / height)
        y += h + gap
    return rects, atlas


@lru_cache(maxsize=256)
def _rasterise(text: str, texels: int) -> np.ndarray:
    """Coverage of ``text`` in Pillow's default font: (texels, W) float32 in [0, 1], top row
    first."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default(size=int(texels * 0.8))
    x0, _, x1, _ = ImageDraw.Draw(Image.new("L", (1, 1))).textbbox((0, 0), text, font=font)
    pad = texels // 8
    img = Image.new("L", (x1 - x0 + 2 * pad, texels), 0)
    ImageDraw.Draw(img).text((pad - x0, texels // 2), text, fill=255, font=font, anchor="lm")
    out = np.asarray(img, dtype=np.float32) / 255.0
    out.flags.writeable = False                                     # shared through the cache
    return out


def _vec(obj, name: str, n: int) -> tuple:
    v = getattr(obj, name)
    try:
        out = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        out = ()
    if len(out) != n or not all(math.isfinite(x) for x in out):
        raise LfsimError(f"{type(obj).__name__}.{name} must be {n} finite numbers (got {v!r})")
    object.__setattr__(obj, name, out)
    return out


def _positive(obj, name: str) -> None:
    number(getattr(obj, name), f"{type(obj).__name__}.{name}", lo=0, lo_open=True, unit="m")
