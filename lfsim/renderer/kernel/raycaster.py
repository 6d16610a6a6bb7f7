"""The octree ray caster: one fused Dr.Jit kernel per configuration (SPEC §3, §5).

Per frame::

    rays (world) ──► voxel rays, clipped ──► OctreeWalker (traversal.py) visits the leaves
        per step in a leaf:  sample s, ∇s (sampling.py, multilevel)
                             ──► pre-integrated segment (preintegration.py, Eq. 2)
                             ──► SampleRecord ──► enhancer chain (empty by default)
                             ──► Blinn–Phong (shading.py) ──► compositor (compositing.py)
                             ──► visibility feedback (one scatter per contributing or
                                 reached empty coarse leaf, octree/visibility.py)

Sampling. In a leaf of level ``L`` the step is ``dt = step · 2^L`` level-0 voxels; samples sit on
the ray's grid ``t_near + k dt`` (level grids nest, so a full-resolution cut samples exactly where
the dense reference does) plus one at each leaf's entry and exit, so every leaf is integrated on
its own: an empty leaf (slot NONE) is skipped analytically and contributes exactly what a leaf of
zero-extinction data would. A segment's length is converted to the transfer function's unit
(volume's longest edge = 1) from its world length. The gradient is taken at the segment midpoint.

Nothing the user changes per frame is a kernel literal: camera, model placement, transfer
function, index content, material, step, LOD bias and the termination threshold are data or
opaque scalars. Kernels differ per traversal mode, multilevel on/off, shading on/off (no diffuse
and no specular: no gradient lookups), footprint depth mode, brick/apron size, the enhancer
chain's structure (its numbers are data) and the compositor.

Replay and lane order. The frame's kernel is traced once per configuration and then replayed by
``dr.freeze`` (:func:`_frame` reads nothing but its arguments; :func:`_recording_key` lists what
a recording depends on besides array contents). Rays of a row-major image (``Rays.width``) are
walked in 8×4-pixel tiles, so that a GPU warp's rays share leaves and bricks. The results go back
to the caller's lane order.

Refraction (``RenderSettings.refraction``). After each segment the ray's direction (the record's,
so an enhancer may steer it too) is bent by Snell's law (:mod:`.refraction`), and the walker
re-aims the straight ray it follows from the current point: the current leaf stays, only its exit
is recomputed (:class:`~.refraction.RefractingWalker`). Without refraction a direction set by an
enhancer changes shading only.
"""

from __future__ import annotations

import gc
import math
from dataclasses import dataclass, field, fields
from typing import Any

import drjit as dr
import numpy as np

from ..._params import boolean, choice, number, reject_unknown, vector
from ...backend import backend_of
from ...errors import LfsimError
from ..images import DeviceImages
from ..octree.atlas import BrickAtlas
from .compositing import FrontToBack
from ..enhancers.base import EnhancerChain, SampleRecord, plain_state
from .refraction import RefractingWalker, refract
from ..tf.preintegration import PreintegratedTF
from ..rays import Rays, VolumeGeometry
from .sampling import LevelOfDetail, MultilevelSampler
from .shading import Material, blinn_phong, flat_threshold
from ..octree.spatial_index import SpatialIndex
from ..octree.visibility import CONTRIBUTED, REACHED
from .traversal import (MODES, LeafTrace, OctreeWalker, VoxelRay, affine_coefficients,
                        apply_affine, module_of, voxel_rays)

_SNAP = 1e-3          # of a step: a grid point this close to a leaf exit is merged with it


# =============================================================================================
# Configuration and output records
# =============================================================================================
@dataclass(frozen=True)
class RenderSettings:
    """Ray-caster configuration (validated).

    step : sample spacing in voxels of the leaf's level (0 < step ≤ 4). Pre-integration makes one
        voxel enough: on the 4K³ store, step 1 is within 57 dB of step 0.5 at half the samples.
    early_termination : stop a ray at accumulated opacity ≥ this, in (0, 1] (1: never early).
    multilevel : blend each sample with the parent level by the fractional LOD.
    lod_bias : added to ``λ = log2(footprint / (voxel_size · voxels_per_pixel))`` (levels;
        negative: sharper). The cut must refine for it too: :class:`~.renderer.VolumeRenderer`
        hands it to the working set's cut.
    ambient, diffuse, specular : Blinn–Phong weights ≥ 0; shininess > 0.
    light : direction towards the light (world, x y z), or None for a headlight (−ray direction).
    background : RGB in [0, 1] behind the volume.
    traversal : 'stackless' (neighbour pointers) or 'kd_restart' (re-descend from the root).
    refraction : bend rays by Snell's law with the TF's refraction index at every step (SPEC §3;
        stackless walk only, no ``t_max``).
    """

    step: float = 1.0
    early_termination: float = 0.99
    multilevel: bool = True
    lod_bias: float = 0.0
    ambient: float = 0.2
    diffuse: float = 0.8
    specular: float = 0.3
    shininess: float = 32.0
    light: tuple[float, float, float] | None = None
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    traversal: str = "stackless"
    refraction: bool = False

    def __post_init__(self) -> None:
        # Checked, not converted: the fields as given feed the kernel cache's key.
        key = "render settings: {}".format
        number(self.step, key("step"), lo=0, hi=4, lo_open=True, unit="voxels")
        number(self.early_termination, key("early_termination"), lo=0, hi=1, lo_open=True)
        boolean(self.multilevel, key("multilevel"))
        number(self.lod_bias, key("lod_bias"), unit="levels")
        for name in ("ambient", "diffuse", "specular"):
            number(getattr(self, name), key(name), lo=0)
        number(self.shininess, key("shininess"), lo=0, lo_open=True)
        vector(self.background, key("background"), 3, lo=0, hi=1, unit="(RGB)")
        if self.light is not None:
            vector(self.light, key("light"), 3, nonzero=True, unit="(x, y, z; or None)")
        choice(self.traversal, key("traversal"), MODES)
        boolean(self.refraction, key("refraction"))
        if self.refraction and self.traversal != "stackless":
            raise LfsimError(f"{key('traversal')}={self.traversal!r} must be 'stackless' with "
                             "refraction (the bent ray re-aims from its current leaf)")

    @classmethod
    def from_dict(cls, d: dict) -> RenderSettings:
        """From a configuration dict; unknown keys are an error (a misspelt key is not a default)."""
        reject_unknown(d, [f.name for f in fields(cls)] + ["type"], "render settings")
        d = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k != "type"}
        return cls(**d)

    @property
    def shaded(self) -> bool:
        """Whether the kernel needs gradients (some diffuse or specular light)."""
        return self.diffuse > 0 or self.specular > 0


@dataclass
class RenderOutput:
    """What one frame returns.

    rgba : Array4f per lane (premultiplied volume colour over the background, and the volume's
        accumulated opacity). visibility : UInt8 per index node, ``CONTRIBUTED`` (1) where a
        non-empty leaf contributed (alpha > 0), ``REACHED`` (2) where a ray entered an empty leaf
        of level >= 1 before terminating (:mod:`~lfsim.renderer.octree.visibility`). samples :
        UInt32 per lane, scalar samples taken. leaves : UInt32 per lane, leaves visited.
        trace : :class:`~.traversal.LeafTrace` when asked for.
    """

    rgba: Any
    visibility: Any
    samples: Any
    leaves: Any
    trace: LeafTrace | None = None

    def image(self, width: int, height: int) -> np.ndarray:
        """``(height, width, 4)`` float32 NumPy image (lanes row by row)."""
        return self.images(1, width, height).numpy()[0]

    def images(self, count: int, width: int, height: int) -> DeviceImages:
        """The colour as ``count`` images of ``width`` x ``height``, left on the device."""
        return DeviceImages(self.rgba, count, height, width)


# =============================================================================================
# Per-leaf integrator (called by the walker once per loop iteration)
# =============================================================================================
@dataclass
class RayState:
    """Per-ray loop state besides the walker's."""

    t: Any               # Float: position of the last sample (voxel units)
    s_prev: Any          # Float: scalar there (source units)
    composite: Any       # the compositor's state
    enhancers: Any       # tuple of enhancer states
    contributed: Any     # Bool: the current leaf has had a segment with alpha > 0
    samples: Any         # UInt32: samples taken
    codes: Any = None      # (leaf, parent) BrickCodes of the current leaf, read at its entry
    direction: Any = None  # Array3f world direction for the next step (refraction only)
    n_prev: Any = None     # Float refraction index of the last segment, 0 before it (refraction only)
    tf_prev: Any = None    # the colour table read at s_prev (PreintegratedTF.segment_from)


class _Integrator:
    """Sampling → pre-integration → enhancers → shading → compositing, one step at a time."""

    def __init__(self, kernel: "_FrameConstants", sampler: MultilevelSampler, tf: PreintegratedTF,
                 compositor, chain: EnhancerChain, visibility):
        self.k, self.sampler, self.tf = kernel, sampler, tf
        self.compositor, self.chain, self.visibility = compositor, chain, visibility
        self.levels = chain.needs("level_gradients")

    def leaf_done(self, state: RayState, leaf):
        return state.t >= leaf.t_out

    def terminated(self, state: RayState):
        return self.compositor.done(state.composite)

    def step(self, state: RayState, ray: VoxelRay, leaf, active) -> RayState:
        m, k = self.k.m, self.k
        live = active & ~leaf.empty

        # ---- where the next sample goes: leaf entry, next grid point, or leaf exit -----------
        dt = m.Float(m.UInt32(1) << leaf.level) * k.step
        t_next = _next_on_grid(ray.t_near, state.t, dt, leaf.t_out)
        t_next = dr.select(leaf.entered, leaf.t_in, t_next)
        t_next = dr.select(live, t_next, leaf.t_out)          # empty leaf: skipped analytically
        segment = live & ~leaf.entered                         # the entry sample has no segment
        d = dr.select(segment, t_next - state.t, 0.0)

        # ---- sampling: scalar at the new point, gradient at the segment midpoint -------------
        lod = k.lod(ray, t_next)
        # the index entries of the leaf's (and parent's) brick: read once, at the leaf's entry
        codes = dr.if_stmt(args=(state.codes,), cond=live & leaf.entered,
                           true_fn=lambda c: self.sampler.leaf_codes(leaf.node, live),
                           false_fn=lambda c: c, label="leaf_codes")
        bricks = self.sampler.bricks_in(codes, leaf.level, leaf.lo, leaf.size, lod)
        s_cur = self.sampler.value(*bricks, ray.at(t_next))
        # on LLVM the colour table at s_prev was read by the last step (carried, bit-identical to
        # reading it again): each sample reads the pre-integration tables once. CUDA reads them
        # again (a small cached table against 12 more registers of loop state; not measured there)
        (c_alpha, alpha, importance, refraction), tf_cur = self.tf.segment_from(
            state.s_prev, state.tf_prev, s_cur, d * ray.metres * k.model_per_metre)
        mid = ray.at(t_next - 0.5 * d)
        if self.levels:                       # both levels' gradients for multilevel shading
            fine, coarse = self.sampler.level_gradients(bricks[0], bricks[1], leaf.node, live, mid)
            grad = dr.lerp(fine, coarse, bricks[2])
        elif k.refraction:                    # the ray bends in transparent material too
            grad = self.sampler.gradient(*bricks, mid)
        else:                                 # 6 lookups only where the segment is seen
            grad = dr.if_stmt(args=(mid,), cond=alpha > 0.0,
                              true_fn=lambda q: self.sampler.gradient(*bricks, q),
                              false_fn=lambda q: dr.zeros(m.Array3f, dr.width(q)))

        # ---- the enhancer chain ------------------------------------------------------------
        metres = t_next * ray.metres
        to_world = lambda g: apply_affine(k.gradient_to_world, g, translate=False)  # noqa: E731
        record = SampleRecord(
            position=dr.fma(ray.world_direction, metres, ray.world_origin),
            direction=ray.world_direction, t=metres, scalar=s_cur,
            gradient=to_world(grad), c_alpha=c_alpha, alpha=alpha, importance=importance,
            refraction=refraction, material=k.material,
            fine_gradient=to_world(fine) if self.levels else None,
            coarse_gradient=to_world(coarse) if self.levels else None)
        record, enh = self.chain.sample(record, state.enhancers, segment)

        # ---- shading and compositing ------------------------------------------------------
        view = -record.direction
        light = view if k.light is None else k.light
        shaded = (blinn_phong(record.c_alpha, record.alpha, record.gradient, light, view,
                              record.material, k.flat) if k.shaded else record.c_alpha)
        composite = self.compositor.step(state.composite, shaded, record.alpha,
                                         record.importance, segment)

        # ---- visibility feedback: one scatter when a contributing leaf is left ---------------
        # and when an empty coarse leaf is (the cut refines the hollow ones among them: their own
        # averaged data is transparent, what is below them is not). An empty leaf is left in the
        # step that enters it, while ``active``: unoccluded. One code per node: no write races.
        contributed = state.contributed | (segment & (record.alpha > 0.0))
        leaving = active & ((t_next >= leaf.t_out) | self.compositor.done(composite))
        code = dr.select(leaf.empty, m.UInt8(REACHED), m.UInt8(CONTRIBUTED))
        dr.scatter(self.visibility, code, leaf.node,
                   leaving & (contributed | (leaf.empty & (leaf.level > 0))))

        # ---- refraction: bend the direction the walker follows next (Snell, refraction.py) ---
        direction, n_prev = state.direction, state.n_prev
        if k.refraction:
            n1 = dr.select(n_prev > 0.0, n_prev, record.refraction)   # first segment: no bend
            bent, _ = refract(record.direction, record.gradient, n1, record.refraction, k.flat)
            direction = dr.select(segment, bent, direction)
            n_prev = dr.select(segment, record.refraction, n_prev)

        return RayState(t=dr.select(active, t_next, state.t),
                        s_prev=dr.select(live, s_cur, state.s_prev), composite=composite,
                        enhancers=enh, contributed=contributed & ~leaving,
                        samples=dr.select(live, state.samples + 1, state.samples),
                        codes=codes, direction=direction, n_prev=n_prev,
                        tf_prev=None if state.tf_prev is None else
                        tuple(dr.select(live, c, p) for c, p in zip(tf_cur, state.tf_prev)))


def _next_on_grid(t0, t, dt, t_out):
    """The first grid point ``t0 + k dt`` after ``t`` (by more than a hair), merged with the leaf
    exit ``t_out`` when within ``_SNAP`` steps of it or beyond."""
    k = dr.floor(dr.fma(t - t0, dr.rcp(dt), _SNAP)) + 1.0
    g = dr.fma(k, dt, t0)
    return dr.select(g >= t_out - _SNAP * dt, t_out, g)


# =============================================================================================
# The ray caster
# =============================================================================================
@dataclass
class _FrameConstants:
    """Per-frame opaque scalars shared by the kernel's stages."""

    m: Any
    step: Any
    lod: LevelOfDetail
    model_per_metre: Any          # TF length units per world metre (1 / longest edge)
    gradient_to_world: tuple      # Aᵀ of world_to_voxel's A: ∇_world s = Aᵀ ∇_voxel s
    material: Material
    light: Any
    flat: Any
    shaded: bool
    refraction: bool = False
    background: Any = field(default=None)


class RayCaster:
    """Renders rays through the in-core octree cut (see the module docstring).

    Parameters
    ----------
    settings : :class:`RenderSettings`.
    compositor : default :class:`~.compositing.FrontToBack` at ``settings.early_termination``.
    enhancers : sequence of enhancers (see :class:`EnhancerChain`); empty by default.
    freeze : replay the recorded kernel instead of tracing it again (see :meth:`render`).
    voxels_per_pixel : the level-of-detail target of the cut the kernel samples
        (:class:`~.working_set.WorkingSetSettings`), in the blend's ``λ`` as in the cut's.
    """

    def __init__(self, settings: RenderSettings = RenderSettings(), *, compositor=None,
                 enhancers=(), freeze: bool = True, voxels_per_pixel: float = 1.0):
        if not isinstance(settings, RenderSettings):
            raise LfsimError(f"expected RenderSettings, got {type(settings).__name__}")
        if not (math.isfinite(voxels_per_pixel) and voxels_per_pixel > 0):
            raise LfsimError(f"voxels_per_pixel {voxels_per_pixel!r} must be a positive number")
        self.settings = settings
        self.voxels_per_pixel = float(voxels_per_pixel)
        self.compositor = compositor or FrontToBack(settings.early_termination)
        self.chain = EnhancerChain(enhancers)
        self.freeze = bool(freeze)
        self._frozen = dr.freeze(_frozen_frame, state_fn=_recording_key, warn_after=1 << 30)
        self._placed_memo = self._params_memo = None     # (key, value) of the last frame

    def set_enhancers(self, enhancers) -> None:
        """Replace the chain. Same types in the same order with new parameter values (a moved tool,
        new thresholds) reuse the compiled kernel: parameters are opaque."""
        self.chain = EnhancerChain(enhancers)

    def __repr__(self) -> str:
        return (f"RayCaster({self.settings!r}, compositor={self.compositor!r}, {self.chain!r}, "
                f"voxels_per_pixel={self.voxels_per_pixel:g})")

    def render(self, rays: Rays, index: SpatialIndex, atlas: BrickAtlas, tf: PreintegratedTF,
               geometry: VolumeGeometry, *, t_max=None, trace=None) -> RenderOutput:
        """Render one frame: every output evaluated by one kernel.

        Parameters
        ----------
        rays : world rays (one per lane) with their pixel footprint.
        index, atlas : the in-core cut and its bricks. tf : the bound transfer function.
        geometry : where the volume sits (its shape must match the index).
        t_max : optional Float per lane (or scalar), world metres; the volume is cut beyond it.
        trace : ``(rays, capacity)`` to record the leaves visited by the first lanes (debugging).

        The kernel is traced once per configuration and then replayed (``dr.freeze``): a frame
        whose inputs differ only in array contents (camera, transfer function, cut content, tool
        poses as data) skips Python tracing. Sizes, types and Python-side parameters are part of
        the recording's key (:func:`_recording_key`), so changing any of them traces anew.
        """
        self._check(index, atlas, geometry)
        if self.settings.refraction and t_max is not None:
            raise LfsimError("t_max (overlay depth) does not apply to refracted rays; "
                             "render with refraction=False or without t_max")
        m = module_of(rays.direction.x)
        visibility = dr.zeros(m.UInt8, dr.width(index.key))
        dr.make_opaque(visibility)                        # the kernel's scatter target
        # the placement and the tools' numbers are bound here, outside the recording: a frozen
        # replay takes them as input arrays (a moving model or tool records nothing new)
        args = (self.settings, self.compositor, self.chain.enhancers, self._tool_params(m), rays,
                index, atlas, tf, self._placed(geometry, m), visibility, t_max,
                self.voxels_per_pixel)
        if trace is not None or not self.freeze:
            rgba, samples, leaves, walker_trace = _frame(*args, trace=trace)
        else:
            # A garbage collection while dr.freeze records can free Dr.Jit variables of an earlier
            # frame from inside the recording, which aborts the process (seen 2 in ~8 runs of the
            # store property test); collection waits until the recording or replay returns.
            gc_was_on = gc.isenabled()
            gc.disable()
            try:
                rgba, samples, leaves = self._frozen(args[0], args[1], _Structure(args[2]),
                                                     *args[3:])
            finally:
                if gc_was_on:
                    gc.enable()
            walker_trace = None
        return RenderOutput(rgba=rgba, visibility=visibility, samples=samples, leaves=leaves,
                            trace=walker_trace)

    # -- helpers ------------------------------------------------------------------------------
    def _placed(self, geometry: VolumeGeometry, m) -> "PlacedVolume":
        """:meth:`PlacedVolume.of`, made again only when the placement's values change (each
        value is an opaque scalar: on CUDA one small upload, not to be repeated every frame)."""
        key = (m, tuple(geometry.shape_zyx),
               np.asarray(geometry.voxel_to_world, np.float64).tobytes())   # moved in place too
        if self._placed_memo is None or self._placed_memo[0] != key:
            self._placed_memo = (key, PlacedVolume.of(geometry, m))
        return self._placed_memo[1]

    def _tool_params(self, m) -> tuple:
        """:meth:`EnhancerChain.bind`, made again only when the tools' values change (enhancers
        are frozen dataclasses, equal by value)."""
        key = (m, self.chain.enhancers)
        if self._params_memo is None or self._params_memo[0] != key:
            self._params_memo = (key, self.chain.bind(m))
        return self._params_memo[1]

    @staticmethod
    def _check(index: SpatialIndex, atlas: BrickAtlas, geometry: VolumeGeometry) -> None:
        if atlas.padded != index.brick + 2 * index.apron:
            raise LfsimError(f"atlas bricks are {atlas.padded}³ but the index expects "
                             f"{index.brick}+2·{index.apron}; build both from the same store")
        if tuple(geometry.shape_xyz) != tuple(index.shape_xyz):
            raise LfsimError(f"volume geometry shape {geometry.shape_xyz} (x, y, z) differs from "
                             f"the index's {index.shape_xyz}; use the store's shape")


# =============================================================================================
# The traced frame (dr.freeze replays it)
# =============================================================================================
def _frame(settings: RenderSettings, compositor, enhancers, tool_params, rays: Rays,
           index: SpatialIndex, atlas: BrickAtlas, tf: PreintegratedTF, placed: "PlacedVolume",
           visibility, t_max, voxels_per_pixel: float = 1.0, *, trace=None):
    """One frame's kernel from its arguments alone (nothing else may enter a frozen recording):
    ``(rgba, samples, leaves, walker trace)``, evaluated."""
    m = module_of(rays.direction.x)
    n_pixels = dr.width(rays.direction)
    pixel, in_image = None, None
    if trace is None and _tiles(rays) is not None:      # walk the lanes tile by tile
        pixel, in_image = _tile_order(m, rays.width, n_pixels // rays.width)
        rays = Rays(dr.gather(m.Array3f, rays.origin, pixel),
                    dr.gather(m.Array3f, rays.direction, pixel), rays.footprint)
        if t_max is not None and not isinstance(t_max, (int, float)) and dr.width(t_max) > 1:
            t_max = dr.gather(m.Float, t_max, pixel)
    n = dr.width(rays.direction)
    chain = EnhancerChain(enhancers)
    k = _constants(settings, m, rays, placed, tf, voxels_per_pixel)
    to_voxel, shape = placed.world_to_voxel, placed.shape_xyz
    ray = voxel_rays(rays, to_voxel, shape, t_max)
    if in_image is not None:                              # lanes of the last tiles' padding
        ray.t_far = dr.select(in_image, ray.t_far, ray.t_near - 1.0)
    gradients = k.shaded or k.refraction or chain.needs("gradient") \
        or chain.needs("level_gradients")
    sampler = MultilevelSampler(index, atlas, multilevel=settings.multilevel, gradients=gradients)
    integrator = _Integrator(k, sampler, tf, compositor, chain, visibility)
    if k.refraction:
        walker = RefractingWalker(index, to_voxel, shape, step=settings.step, trace=trace)
    else:
        walker = OctreeWalker(index, settings.traversal, trace=trace)

    state = RayState(t=m.Float(ray.t_near), s_prev=dr.zeros(m.Float, n),
                     composite=compositor.init(
                         m, n, max_importance=chain.max_importance(tf.max_importance)),
                     enhancers=chain.ray_start(m, ray, tool_params),
                     contributed=dr.zeros(m.Bool, n), samples=dr.zeros(m.UInt32, n),
                     codes=sampler.leaf_codes(dr.zeros(m.UInt32, n), m.Bool(False)),
                     direction=m.Array3f(ray.world_direction) if k.refraction else None,
                     n_prev=dr.zeros(m.Float, n) if k.refraction else None,
                     tf_prev=tuple(tf.colour_lookup(dr.zeros(m.Float, n)))
                     if backend_of(m) == "llvm" else None)
    state, leaves = walker.walk(ray, integrator, state)
    rgba = chain.ray_end(compositor.finish(state.composite, k.background), state.enhancers)
    samples = state.samples
    if pixel is not None:                                 # back to the caller's lane order
        rgba, samples, leaves = (_unpermute(m, v, pixel, in_image, n_pixels)
                                 for v in (rgba, samples, leaves))
    dr.eval(rgba, visibility, samples, leaves,
            *(() if walker.trace is None else (walker.trace.node, walker.trace.t_in,
                                               walker.trace.t_out)))
    return rgba, samples, leaves, walker.trace


TILE = (8, 4)     # pixels per tile: one GPU warp (32 lanes), four 8-wide CPU packets


def _tiles(rays: Rays):
    """``(tiles across, tiles down)`` when the lanes are images of ``rays.width`` pixels per row
    (large enough to be worth it), else None."""
    w, n = int(rays.width), dr.width(rays.direction)
    if w < TILE[0] or n % w or n // w < TILE[1]:
        return None
    return -(-w // TILE[0]), -(-(n // w) // TILE[1])


def _tile_order(m, width: int, rows: int):
    """Lane ``l`` of the tiled walk → ``(pixel, inside)``: tiles row by row, pixels in a tile
    row by row; lanes past the image's right or bottom edge are ``inside = False`` (pixel 0)."""
    tx, ty = TILE
    across = -(-width // tx)
    lane = dr.arange(m.UInt32, across * -(-rows // ty) * tx * ty)
    tile, within = lane // (tx * ty), lane % (tx * ty)
    x = tile % across * tx + within % tx
    y = tile // across * ty + within // tx
    inside = (x < width) & (y < dr.opaque(m.UInt32, rows))   # a new row count: no new kernel
    return dr.select(inside, y * width + x, 0), inside


def _unpermute(m, value, pixel, inside, n: int):
    """The tiled lanes' ``value`` at their pixels: an array of ``n`` lanes."""
    out = dr.zeros(type(value), n)
    dr.scatter(out, value, pixel, inside)
    return out


def _constants(s: RenderSettings, m, rays: Rays, placed: "PlacedVolume", tf,
               voxels_per_pixel: float = 1.0) -> _FrameConstants:
    op = lambda v: dr.opaque(m.Float, float(v))  # noqa: E731
    light = None
    if s.light is not None:
        light = m.Array3f(*(op(c) for c in np.asarray(s.light) / np.linalg.norm(s.light)))
    return _FrameConstants(
        m=m, step=op(s.step),
        lod=LevelOfDetail(m, rays.footprint, placed.voxel_size, s.lod_bias, voxels_per_pixel),
        model_per_metre=placed.model_per_metre, gradient_to_world=placed.gradient_to_world,
        material=Material(op(s.ambient), op(s.diffuse), op(s.specular), op(s.shininess)),
        light=light, flat=flat_threshold(tf.scale, placed.voxel_size), shaded=s.shaded,
        refraction=s.refraction, background=m.Array3f(*(op(c) for c in s.background)))


def _frozen_frame(settings, compositor, structure, *args):
    rgba, samples, leaves, _ = _frame(settings, compositor, structure.enhancers, *args)
    return rgba, samples, leaves


class _Structure:
    """The enhancers as one value-compared argument of the frozen frame, equal when their
    :meth:`~lfsim.renderer.enhancers.base.EnhancerChain.structure` is: Dr.Jit would otherwise
    walk the dataclasses and compare their numbers, recording anew for every moved tool,
    although the numbers enter as ``tool_params`` arrays."""

    __slots__ = ("enhancers", "key")

    def __init__(self, enhancers):
        self.enhancers, self.key = enhancers, EnhancerChain(enhancers).structure()

    def __eq__(self, other) -> bool:
        return isinstance(other, _Structure) and self.key == other.key

    def __hash__(self) -> int:
        return hash(self.key)


@dataclass
class PlacedVolume:
    """Where the volume sits, as the kernel reads it: every number an opaque Dr.Jit scalar made
    outside the recording, so a frozen frame takes them as inputs and moving the model (a new
    placement every frame of a sequence, a rotation on the display) replays the recording
    instead of tracing and compiling a new kernel. (They were once literals of the recording,
    which was then keyed on the matrices by value: a rotating model compiled every frame.)

    world_to_voxel : the top 3 × 4 of the inverse placement, 12 Floats row major
    (:func:`~.traversal.affine_coefficients`). gradient_to_world : ``Aᵀ`` of its linear part
    ``A`` in the same 12-coefficient form (``∇_world s = Aᵀ ∇_voxel s``, no translation).
    shape_xyz : three Floats, level-0 voxels. voxel_size : Float, metres (the largest edge).
    model_per_metre : Float, TF length units per metre (1 / the longest model edge).
    """

    world_to_voxel: tuple
    gradient_to_world: tuple
    shape_xyz: tuple
    voxel_size: Any
    model_per_metre: Any

    @staticmethod
    def of(geometry: VolumeGeometry, m) -> "PlacedVolume":
        op = lambda v: dr.opaque(m.Float, float(v))  # noqa: E731
        a = np.asarray(geometry.world_to_voxel, np.float64)[:3, :3]
        edges = np.linalg.norm(geometry.voxel_to_world[:3, :3], axis=0) * np.array(geometry.shape_xyz)
        return PlacedVolume(
            world_to_voxel=affine_coefficients(m, geometry.world_to_voxel),
            gradient_to_world=tuple(op(v) for v in np.concatenate([a.T, np.zeros((3, 1))],
                                                                   axis=1).ravel()),
            shape_xyz=tuple(op(v) for v in geometry.shape_xyz),
            voxel_size=op(geometry.voxel_size), model_per_metre=op(1.0 / edges.max()))


def _recording_key(settings, compositor, enhancers, tool_params, rays, index, atlas, tf, placed,
                   visibility, t_max, voxels_per_pixel=1.0):
    """What a recording depends on beyond its arrays' contents: lane and node counts (sizes are
    literals in a recording), the index's and atlas's layout (the volume's shape with it; the
    placement is array input, :class:`PlacedVolume`) and the objects whose Python attributes
    shape the kernel."""
    return (dr.width(rays.direction), int(rays.width), dr.width(index.key), index.brick,
            index.apron, index.levels,
            tuple(index.shape_xyz), type(atlas).__name__, atlas.capacity, atlas.padded,
            getattr(atlas, "tiles", None), len(getattr(atlas, "pages", ())),
            plain_state(compositor), enhancers.key, id(tf.tf),
            tf.value_range, tf.resolution, rays.footprint.depth,
            rays.footprint.vertical is None, voxels_per_pixel)
