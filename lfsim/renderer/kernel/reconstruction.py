"""Adaptive frame reconstruction on a quincunx lattice (SPEC §5, "Adaptive frame reconstruction").

Each displayed frame ray-casts one of four interleaved sub-frames; the other pixels come from a
spatio-temporal filter.

Lattice
-------
An image of ``W × H`` pixels (``count`` such images stacked row-major, e.g. the views of a light
field) is split into four sub-frames by the parity of the pixel's column ``x`` and row ``y``
(within its own image)::

    sub-frame k :   0       1       2       3
    (x mod 2, y mod 2) = (0, 0)  (1, 1)  (1, 0)  (0, 1)

Frame ``t`` renders sub-frame ``t mod 4``. Sub-frames 0 and 1 together form the quincunx
(checkerboard); 2 and 3 the complementary one. The lanes of sub-frame ``k`` are its pixels row by
row, image by image: pixel ``(x, y)`` of image ``v`` is lane
``(v · h_k + (y − o_y)/2) · w_k + (x − o_x)/2`` with offset ``(o_x, o_y)`` and
``w_k = ⌈(W − o_x)/2⌉``, ``h_k = ⌈(H − o_y)/2⌉``, so the sub-frame's rays are themselves a
row-major image ``w_k`` wide and the ray caster's 8×4 tile walk applies (:meth:`Lattice.rays`).

Filter (the seed's, SPEC §5)
----------------------------
The state is the *sample buffer* ``S``: each pixel's most recent rendered value (the four
buffered sub-frames), plus which sub-frames have been rendered since the last reset. Relative to
the fresh sub-frame's offset, a missing pixel is *diagonal* (both parities differ: its four
diagonal neighbours are fresh) or *horizontal* / *vertical* (its left/right resp. top/bottom
neighbours are fresh, the other two are diagonal pixels). Diagonal pixels are reconstructed first,
from their four diagonal neighbours; then horizontal and vertical ones, from their four axis
neighbours (two fresh, two just reconstructed)::

    Q_spatial = (A + C)/2 if |A − C| ≤ |B − D| else (B + D)/2      (opposite pairs)
    ΔQ        = max over N ∈ {A, B, C, D} of |N_t − N_{t−1}|
    Q'_t      = Q_{t−1} + smoothstep(ΔQ, Δl, Δh) · (Q_spatial − Q_{t−1})

``|·|`` is the largest absolute difference over the four RGBA channels. ``Q_{t−1}`` is the
pixel's buffered sample; ``N_{t−1}`` a neighbour's buffered sample before this frame (a fresh
neighbour's previous render, 4 frames ago; a reconstructed neighbour's buffered sample) and
``N_t`` its value now (fresh render, or reconstruction). A neighbour never rendered gives no
evidence of change (counts 0); a pixel never rendered has no ``Q_{t−1}`` and takes
``Q_spatial``. Neighbours outside the image are mirrored about the edge pixel (``−1 → 1``,
``W → W − 2``), which keeps their parity; the images need ``W, H ≥ 2``.

Consequences: in a static view every ``ΔQ`` is 0 from the second frame on, so each pixel keeps
its own rendered sample exactly, and after frames 0–3 the image *is* the full render (bit for
bit). Where content moves, ``ΔQ`` exceeds ``Δh`` and missing pixels take the up-to-date but
blurred spatial average.

Fast path and oracle: :class:`QuincunxReconstructor` is one Dr.Jit kernel over all pixels (a
pass-2 pixel recomputes its two diagonal neighbours inline instead of waiting on a barrier, so
there is no second pass); :func:`reconstruct_reference` is the same filter written as explicit
per-pixel NumPy loops, pass by pass, like the seed's three-phase CUDA kernel.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import drjit as dr
import numpy as np

from ...errors import LfsimError
from ..rays import Rays

OFFSETS = ((0, 0), (1, 1), (1, 0), (0, 1))   # (x mod 2, y mod 2) of sub-frame k


# =============================================================================================
# The lattice
# =============================================================================================
@dataclass(frozen=True)
class Lattice:
    """The four quincunx sub-frames of ``count`` stacked ``width × height`` images (module doc)."""

    width: int
    height: int
    count: int = 1

    def __post_init__(self):
        for key in ("width", "height", "count"):
            v = getattr(self, key)
            if int(v) != v or v < (2 if key != "count" else 1):
                raise LfsimError(f"quincunx lattice {key}={v!r} must be an integer >= "
                                 f"{2 if key != 'count' else 1} (frame reconstruction needs a "
                                 "neighbour on every side)")

    @property
    def n_pixels(self) -> int:
        return self.width * self.height * self.count

    def shape(self, k: int) -> tuple[int, int]:
        """``(w_k, h_k)``: sub-frame ``k``'s columns and rows per image."""
        ox, oy = OFFSETS[_sub(k)]
        return -(-(self.width - ox) // 2), -(-(self.height - oy) // 2)

    def pixels_numpy(self, k: int) -> np.ndarray:
        """Flat pixel index (into the stacked row-major images) of each lane of sub-frame ``k``."""
        ox, oy = OFFSETS[_sub(k)]
        v, y, x = np.meshgrid(np.arange(self.count), np.arange(oy, self.height, 2),
                              np.arange(ox, self.width, 2), indexing="ij")
        return ((v * self.height + y) * self.width + x).ravel()

    def mask_numpy(self, k: int) -> np.ndarray:
        """``(count, height, width)`` bool: the pixels of sub-frame ``k``."""
        mask = np.zeros(self.n_pixels, bool)
        mask[self.pixels_numpy(k)] = True
        return mask.reshape(self.count, self.height, self.width)

    def rays(self, rays: Rays, k: int) -> Rays:
        """The lanes of sub-frame ``k`` of ``rays`` (all pixels, row by row): a row-major image
        ``w_k`` wide, so the ray caster walks it in tiles. The footprint stays the full-resolution
        pixel's: the reconstructed image is full resolution."""
        if len(rays) != self.n_pixels:
            raise LfsimError(f"rays have {len(rays)} lanes, the lattice {self.n_pixels} pixels "
                             f"({self.count} × {self.width}×{self.height})")
        m = _module(rays.direction.x)
        idx = _lane_index(self, k, m)
        return Rays(dr.gather(m.Array3f, rays.origin, idx),
                    dr.gather(m.Array3f, rays.direction, idx), rays.footprint,
                    width=self.shape(k)[0])


@functools.lru_cache(maxsize=32)
def _lane_index(lattice: Lattice, k: int, m):
    """Sub-frame ``k``'s pixel indices on the device, made once (not copied every frame)."""
    idx = m.UInt32(lattice.pixels_numpy(k).astype(np.uint32))
    dr.eval(idx)
    return idx


def _sub(k: int) -> int:
    if int(k) != k or not 0 <= k < 4:
        raise LfsimError(f"quincunx sub-frame {k!r} must be 0, 1, 2 or 3")
    return int(k)


def _module(x):
    import importlib
    return importlib.import_module(type(x).__module__)


@dataclass(frozen=True)
class ReconstructionSettings:
    """Thresholds of the temporal change ``ΔQ`` (colour units, RGBA in [0, 1]):
    ``smoothstep(ΔQ, low, high)`` is 0 (keep the buffered sample) up to ``low`` and 1 (spatial
    average) from ``high``; ``0 ≤ low < high``."""

    low: float = 0.01
    high: float = 0.1

    def __post_init__(self):
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) for v in (self.low, self.high))
        if not (ok and 0 <= self.low < self.high):
            raise LfsimError(f"reconstruction thresholds low={self.low!r}, high={self.high!r} "
                             "must satisfy 0 <= low < high (colour units)")


# =============================================================================================
# Fast path: one Dr.Jit kernel
# =============================================================================================
class QuincunxReconstructor:
    """Keeps the sample buffer and reconstructs one displayed frame per rendered sub-frame.

    ``step(k, fresh)`` takes sub-frame ``k``'s rendered RGBA (``Array4f``, one lane per sub-frame
    pixel, order of :meth:`Lattice.pixels_numpy`) and returns the full reconstructed frame
    (``Array4f``, all pixels row by row); the new sample buffer and the frame are evaluated by one
    kernel. Offsets and sizes are opaque, so the four sub-frames share one kernel.
    """

    def __init__(self, lattice: Lattice, settings: ReconstructionSettings = ReconstructionSettings(),
                 module=None):
        if module is None:
            from ... import backend
            module = backend.array_module()
        self.lattice, self.settings, self.m = lattice, settings, module
        self.reset()

    def __repr__(self) -> str:
        la, s = self.lattice, self.settings
        return (f"QuincunxReconstructor[{la.count}×{la.width}×{la.height}, "
                f"Δl={s.low:g}, Δh={s.high:g}]")

    def reset(self) -> None:
        """Forget every sample (the next frames start from the spatial filter)."""
        self.samples = dr.zeros(self.m.Array4f, self.lattice.n_pixels)
        self.rendered = 0          # bit k: sub-frame k has been rendered since the reset

    def step(self, k: int, fresh):
        k = _sub(k)
        m, la = self.m, self.lattice
        if dr.width(fresh) != int(np.prod(la.shape(k))) * la.count:
            raise LfsimError(f"sub-frame {k} has {int(np.prod(la.shape(k))) * la.count} pixels, "
                             f"got {dr.width(fresh)} rendered lanes")
        u = lambda v: dr.opaque(m.UInt32, int(v))
        f = lambda v: dr.opaque(m.Float, float(v))
        ox, oy = OFFSETS[k]
        wk, hk = la.shape(k)
        image, samples = _reconstruct(
            m, fresh, self.samples, la.width, la.height, la.count, u(ox), u(oy), u(wk), u(hk),
            u(self.rendered), f(self.settings.low), f(self.settings.high))
        dr.eval(image, samples)
        self.samples = samples
        self.rendered |= 1 << k
        return image


def _reconstruct(m, fresh, old, W: int, H: int, count: int, ox, oy, wk, hk, rendered, lo, hi):
    """The filter (module docstring) for every pixel, lazily: ``(image, new sample buffer)``."""
    I = m.Int32
    p = dr.arange(m.UInt32, W * H * count)
    v = p // (W * H)
    y = I((p // W) % H)
    x = I(p % W)
    ox_, oy_ = I(ox), I(oy)

    def sub_of(px, py):                  # sub-frame index of a pixel from its parities
        code = m.UInt32(px & 1) + 2 * m.UInt32(py & 1)          # (0,0)→0 (1,1)→3 (1,0)→1 (0,1)→2
        return dr.select(code == 0, 0, dr.select(code == 3, 1, dr.select(code == 1, 2, 3)))

    def was_rendered(px, py):
        return ((rendered >> m.UInt32(sub_of(px, py))) & 1) == 1

    def reflect(c, n):
        c = dr.select(c < 0, -c, c)
        return dr.select(c >= n, 2 * (n - 1) - c, c)

    def at(px, py):                      # flat pixel index (coordinates already inside)
        return (v * H + m.UInt32(py)) * W + m.UInt32(px)

    def fresh_value(px, py, active):     # fresh pixel: (render now, change since last render)
        px, py = reflect(px, W), reflect(py, H)
        lane = (v * hk + m.UInt32((py - oy_) >> 1)) * wk + m.UInt32((px - ox_) >> 1)
        now = dr.gather(m.Array4f, fresh, lane, active)
        before = dr.gather(m.Array4f, old, at(px, py), active)
        return now, dr.select(was_rendered(px, py), _diff(now - before), 0.0)

    def blend(a, b, c, d, px, py, active):   # the filter at a missing pixel from its cross
        (va, ca), (vb, cb), (vc, cc), (vd, cd) = a, b, c, d
        spatial = dr.select(_diff(va - vc) <= _diff(vb - vd), (va + vc) * 0.5, (vb + vd) * 0.5)
        change = dr.maximum(dr.maximum(ca, cb), dr.maximum(cc, cd))
        q_old = dr.gather(m.Array4f, old, at(px, py), active)
        seen = was_rendered(px, py)
        s = dr.select(seen, _smoothstep(change, lo, hi), 1.0)
        q = q_old + s * (spatial - q_old)
        return q, dr.select(seen, _diff(q - q_old), 0.0)

    def diagonal(px, py, active):        # pass 1: from the four diagonal (fresh) neighbours
        px, py = reflect(px, W), reflect(py, H)
        return blend(fresh_value(px - 1, py - 1, active), fresh_value(px + 1, py - 1, active),
                     fresh_value(px + 1, py + 1, active), fresh_value(px - 1, py + 1, active),
                     px, py, active)

    # ---- classes relative to the fresh sub-frame ---------------------------------------------
    dx, dy = (x - ox_) & 1, (y - oy_) & 1
    is_fresh = (dx == 0) & (dy == 0)
    is_diag = (dx == 1) & (dy == 1)
    is_axis = dx != dy
    # axis pixels: fresh neighbours along (ax, ay), diagonal ones along (ay, ax)
    ax, ay = I(dx), I(dy)

    # ---- pass 2 pixels recompute their two diagonal neighbours inline ---------------------------
    q_diag, _ = diagonal(x, y, is_diag)
    b = diagonal(x - ay, y - ax, is_axis)
    d = diagonal(x + ay, y + ax, is_axis)
    q_axis, _ = blend(fresh_value(x - ax, y - ay, is_axis), b, fresh_value(x + ax, y + ay, is_axis),
                      d, x, y, is_axis)
    q_fresh, _ = fresh_value(x, y, is_fresh)

    image = dr.select(is_fresh, q_fresh, dr.select(is_diag, q_diag, q_axis))
    samples = dr.select(is_fresh, q_fresh, old)
    return image, samples


def _diff(d):
    """Largest absolute channel difference of an RGBA difference."""
    a = dr.abs(d)
    return dr.maximum(dr.maximum(a.x, a.y), dr.maximum(a.z, a.w))


def _smoothstep(x, a, b):
    t = dr.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# =============================================================================================
# Oracle: explicit per-pixel loops, pass by pass
# =============================================================================================
def reconstruct_reference(k: int, fresh: np.ndarray, samples: np.ndarray, rendered: set,
                          settings: ReconstructionSettings = ReconstructionSettings()):
    """The filter written out slowly: ``(image, new samples)``, both ``(count, H, W, 4)``.

    fresh : ``(count, h_k, w_k, 4)`` sub-frame ``k``'s render. samples : ``(count, H, W, 4)`` the
    buffer before this frame. rendered : the sub-frames rendered before this frame.
    """
    k = _sub(k)
    count, H, W, _ = samples.shape
    ox, oy = OFFSETS[k]
    sub_of = {off: i for i, off in enumerate(OFFSETS)}
    seen = lambda x, y: sub_of[(x % 2, y % 2)] in rendered
    img = samples.astype(np.float64).copy()
    change = np.zeros((count, H, W))
    diff = lambda a, b: float(np.max(np.abs(np.asarray(a, np.float64) - b)))

    def mirror(c, n):
        return -c if c < 0 else (2 * (n - 1) - c if c >= n else c)

    def fill(v, x, y, cross):
        (xa, ya), (xb, yb), (xc, yc), (xd, yd) = [(mirror(x + a, W), mirror(y + b, H))
                                                  for a, b in cross]
        A, B, C, D = img[v, ya, xa], img[v, yb, xb], img[v, yc, xc], img[v, yd, xd]
        spatial = (A + C) / 2 if diff(A, C) <= diff(B, D) else (B + D) / 2
        dq = max(change[v, ya, xa], change[v, yb, xb], change[v, yc, xc], change[v, yd, xd])
        q_old = samples[v, y, x].astype(np.float64)
        if seen(x, y):
            t = min(max((dq - settings.low) / (settings.high - settings.low), 0.0), 1.0)
            s = t * t * (3 - 2 * t)
        else:
            s = 1.0
        q = q_old + s * (spatial - q_old)
        return q, (diff(q, q_old) if seen(x, y) else 0.0)

    for v in range(count):               # phase 1: copy the fresh pixels
        for y in range(oy, H, 2):
            for x in range(ox, W, 2):
                new = fresh[v, (y - oy) // 2, (x - ox) // 2].astype(np.float64)
                change[v, y, x] = diff(new, samples[v, y, x]) if seen(x, y) else 0.0
                img[v, y, x] = new
    out = img.copy()
    for v in range(count):               # phase 2: diagonal pixels
        for y in range(H):
            for x in range(W):
                if (x - ox) % 2 == 1 and (y - oy) % 2 == 1:
                    out[v, y, x], change[v, y, x] = fill(v, x, y,
                                                         ((-1, -1), (1, -1), (1, 1), (-1, 1)))
    img = out.copy()
    for v in range(count):               # phase 3: horizontal and vertical pixels
        for y in range(H):
            for x in range(W):
                dx, dy = (x - ox) % 2, (y - oy) % 2
                if dx != dy:
                    cross = ((-dx, -dy), (-dy, -dx), (dx, dy), (dy, dx))
                    out[v, y, x], _ = fill(v, x, y, cross)
    new_samples = samples.copy()
    new_samples[Lattice(W, H, count).mask_numpy(k)] = fresh.reshape(-1, 4)
    return out.astype(np.float32), new_samples
