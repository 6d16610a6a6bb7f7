"""A procedural zoom of a volume: tricubic upsampling plus band-limited detail, made on demand.

This is how the seed paper built its 64-GVoxel test data (SPEC §7: 1024³-class scans zoomed 4×):
the zoomed volume is never stored, each region is computed from the base region under it.

Output voxel ``o`` (per axis) sits at base coordinate ``u = (o + 0.5) / k - 0.5``, so voxel centres
of the two grids share the same physical extent. Interpolation is separable cubic convolution
(Keys, a = -0.5, i.e. Catmull-Rom) with clamp-to-edge at the border. For integer ``k`` the fraction
of ``u`` depends only on the phase ``o mod k``, so each axis is a polyphase filter: ``k`` fixed
4-tap weight sets.

Detail is a periodic, band-limited noise tile ``n`` (unit RMS, frequencies between the base's and
the output's Nyquist limit, equal energy per octave) indexed at *global* output coordinates, so any
region equals the same sub-block of a larger read. It modulates the interpolated value ``v``
multiplicatively about the base minimum ``lo``::

    out = clip(lo + (v - lo) * (1 + detail * n), lo, hi)

so regions at the base minimum (0 for unsigned scans, air for CT) stay exactly at it, as empty-space
filtering needs, and the output never leaves the base's value range ``[lo, hi]``.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from ..errors import LfsimError
from .source import ValueStats, VolumeSource


class ZoomedSource(VolumeSource):
    """The base volume upsampled ``factor``× per axis, with procedural detail.

    Parameters
    ----------
    base : VolumeSource
        Volume to zoom; it is read region by region (the region under the request + 2 voxels).
    factor : int
        Integer zoom ``k`` >= 1; ``shape = base.shape * k``, ``spacing = base.spacing / k``.
    detail : float, optional
        RMS of the relative detail modulation (0.1 = ±10 % RMS of ``v - lo``); 0 gives pure
        tricubic interpolation.
    seed : int, optional
        Seed of the detail tile; the volume is a deterministic function of (base, factor, detail,
        seed, tile).
    tile : int, optional
        Period of the detail tile in output voxels (the tile holds ``tile³`` float32).

    Notes
    -----
    The first read (or :meth:`stats`) runs ``base.stats()`` once for the clip range. A read of a
    ``(Z, Y, X)`` region holds about ``4 (Z/k + 5) Y X`` bytes of float32 besides its output:
    x and y are upsampled on the small base block, z last, one output plane at a time, fused with
    detail, clipping and the cast so that work stays in cache. Measured (benchmarks/zoom.py, one
    core, 256³ regions of the embryo's 4× and 16× zoom): 200-600 MVoxel/s.
    """

    def __init__(self, base: VolumeSource, factor: int, *, detail: float = 0.1, seed: int = 0,
                 tile: int = 64):
        if not isinstance(factor, (int, np.integer)) or factor < 1:
            raise LfsimError(f"zoom factor must be an integer >= 1, got {factor!r}")
        if not np.isfinite(detail) or detail < 0:
            raise LfsimError(f"zoom detail must be a finite number >= 0, got {detail!r}")
        if not isinstance(tile, (int, np.integer)) or tile < 8:
            raise LfsimError(f"zoom detail tile must be an integer >= 8 voxels, got {tile!r}")
        self.base, self.factor, self.detail = base, int(factor), float(detail)
        self.seed, self.tile = int(seed), int(tile)
        self.shape = tuple(n * self.factor for n in base.shape)
        self.dtype = base.dtype
        self.spacing = tuple(s / self.factor for s in base.spacing)
        self.unit, self.orientation, self.space = base.unit, base.orientation, base.space
        self.name = f"{base.name}_zoom{self.factor}"
        self._phases = _polyphase(self.factor)
        self._gain = _detail_gain(self.tile, self.factor, self.detail, self.seed) if detail else None

    # -- value range -----------------------------------------------------------------------
    @cached_property
    def _range(self) -> tuple[float, float]:
        st = self.base.stats()
        if st.nonfinite_count:
            raise LfsimError(f"{self.base.name}: {st.nonfinite_count} non-finite voxels (first at "
                             f"z,y,x={st.first_nonfinite}); replace them before zooming")
        return st.vmin, st.vmax

    def stats(self, slab: int = 64) -> ValueStats:
        """The base's value range: the output is clipped to it (no pass over the zoom)."""
        return ValueStats(*self._range)

    # -- reading ---------------------------------------------------------------------------
    def _read(self, z: slice, y: slice, x: slice) -> np.ndarray:
        return self._render(z, y, x, final=True)

    def _render(self, z: slice, y: slice, x: slice, *, final: bool) -> np.ndarray:
        """Zoom one clipped region. ``final=False`` returns the float32 values before clipping
        and rounding (for tests); otherwise the region in ``self.dtype``."""
        region = (z, y, x)
        dtype = self.dtype if final else np.dtype(np.float32)
        out = np.empty(tuple(s.stop - s.start for s in region), dtype)
        if out.size == 0:
            return out
        lo, hi = self._range
        k = self.factor

        # -- base region + 2-voxel halo, clamp-to-edge -------------------------------------
        # local index 0 of the halo'd block is base index o0 // k - 2 on each axis
        starts = [s.start // k - 2 for s in region]
        stops = [(s.stop - 1) // k + 3 for s in region]
        inner = [slice(max(a, 0), min(b, n)) for a, b, n in zip(starts, stops, self.base.shape)]
        block = self.base.read(*inner)
        if final and dtype.kind in "iu" and block.size and block.min() == block.max() == lo:
            out[...] = lo  # empty space: cubic weights sum to 1 and detail scales (v - lo)
            return out
        block = block.astype(np.float32)
        block = block[np.ix_(*(np.clip(np.arange(a, b), s.start, s.stop - 1) - s.start
                               for a, b, s in zip(starts, stops, inner)))]

        # -- x then y on the small arrays; z last, fused per plane with detail and cast ----
        block = self._upsample(block, 2, x, starts[2])
        block = self._upsample(block, 1, y, starts[1])
        acc_buf, tmp = np.empty(out.shape[1:], np.float32), np.empty(out.shape[1:], np.float32)
        gain_blocks = self._gain_blocks(y.start, x.start, out.shape[1:])
        integer, direct = dtype.kind in "iu", dtype == np.float32  # direct: accumulate in out
        for zl, zo in enumerate(range(z.start, z.stop)):
            shift, w = self._phases[zo % k]
            j = zo // k + shift - starts[0]
            acc = out[zl] if direct else acc_buf
            np.multiply(block[j], w[0], out=acc)
            for m in (1, 2, 3):
                np.multiply(block[j + m], w[m], out=tmp)
                np.add(acc, tmp, out=acc)
            if gain_blocks:
                zt = zo % self.tile
                if lo:
                    np.subtract(acc, lo, out=acc)
                for dst, src in gain_blocks:
                    np.multiply(acc[dst], self._gain[(zt,) + src], out=acc[dst])
                if lo:
                    np.add(acc, lo, out=acc)
            if final:
                np.clip(acc, lo, hi, out=acc)
                if integer:
                    np.rint(acc, out=acc)
            if not direct:
                np.copyto(out[zl], acc, casting="unsafe")
        return out

    def _upsample(self, a: np.ndarray, axis: int, region: slice, start: int) -> np.ndarray:
        """Polyphase cubic upsampling of ``a`` along ``axis`` to output indices ``region``;
        ``a``'s index 0 on that axis is base index ``start``."""
        o0, o1, k = region.start, region.stop, self.factor
        shape = list(a.shape)
        shape[axis] = o1 - o0
        out = np.empty(shape, np.float32)
        pre = (slice(None),) * axis
        shape[axis] = -(-(o1 - o0) // k)  # most outputs any phase has
        tmp_buf = np.empty(shape, np.float32)
        for p, (shift, w) in enumerate(self._phases):
            first = o0 + (p - o0) % k  # first output index of this phase
            if first >= o1:
                continue
            n = (o1 - first + k - 1) // k
            j = first // k + shift - start
            dst = out[pre + (slice(first - o0, None, k),)]
            tmp = tmp_buf[pre + (slice(0, n),)]
            np.multiply(a[pre + (slice(j, j + n),)], w[0], out=dst)
            for m in (1, 2, 3):
                np.multiply(a[pre + (slice(j + m, j + m + n),)], w[m], out=tmp)
                np.add(dst, tmp, out=dst)
        return out

    def _gain_blocks(self, y0: int, x0: int, shape_yx) -> list[tuple[tuple, tuple]]:
        """(plane slice, tile slice) pairs that cover a (y, x) plane of the region with the
        wrapped detail tile (the gain tile is stored twice as wide in y and x for this)."""
        if self._gain is None:
            return []
        t = self.tile
        ty, tx = y0 % t, x0 % t
        return [((slice(by, by + h), slice(bx, bx + w)), (slice(ty, ty + h), slice(tx, tx + w)))
                for by in range(0, shape_yx[0], t) for bx in range(0, shape_yx[1], t)
                for h in [min(t, shape_yx[0] - by)] for w in [min(t, shape_yx[1] - bx)]]

    # -- identity: the base's (the zoom is a pure function of it and of describe()) ----------
    def inputs(self):
        return self.base.inputs()

    def identity(self, *args, **kwargs) -> dict:
        return self.base.identity(*args, **kwargs)

    # -- description -----------------------------------------------------------------------
    def describe(self) -> dict:
        return {**super().describe(), "factor": self.factor, "detail": self.detail,
                "seed": self.seed, "tile": self.tile, "base": self.base.describe()}

    def __repr__(self) -> str:
        z, y, x = self.shape
        return (f"ZoomedSource[name={self.name!r}, size(x,y,z)={x}x{y}x{z}, factor={self.factor}, "
                f"detail={self.detail}, seed={self.seed}, tile={self.tile}, base={self.base!r}]")


def _keys_weights(t: float) -> np.ndarray:
    """Cubic convolution (a = -0.5) weights of the taps at -1, 0, 1, 2 for fraction t in [0, 1)."""
    return np.array([(-t**3 + 2 * t**2 - t) / 2, (3 * t**3 - 5 * t**2 + 2) / 2,
                     (-3 * t**3 + 4 * t**2 + t) / 2, (t**3 - t**2) / 2], np.float32)


def _polyphase(k: int) -> list[tuple[int, np.ndarray]]:
    """Per phase p = o mod k: (offset of the first tap from o // k, its 4 float32 weights)."""
    phases = []
    for p in range(k):
        f = (p + 0.5) / k - 0.5  # u - o // k, in (-0.5, 0.5)
        fl = int(np.floor(f))
        phases.append((fl - 1, _keys_weights(f - fl)))
    return phases


def _detail_gain(tile: int, factor: int, detail: float, seed: int) -> np.ndarray:
    """``1 + detail * n`` for a unit-RMS band-limited periodic noise tile ``n``, wrapped to shape
    (tile, 2 tile, 2 tile) so any (y, x) window of ``tile²`` starting inside the tile is a view.

    The band is the radial frequency range the zoom cannot have from the base, from the base's
    Nyquist limit ``0.5 / k`` (capped at 0.25 so k = 1 still has a band) to the output's 0.5
    cycles/voxel, with amplitude ∝ f^-1.5: equal energy per octave in 3D.
    """
    white = np.random.default_rng(seed).standard_normal((tile,) * 3)
    fz, fy = np.fft.fftfreq(tile)[:, None, None], np.fft.fftfreq(tile)[None, :, None]
    f = np.sqrt(fz**2 + fy**2 + np.fft.rfftfreq(tile)[None, None, :] ** 2)
    band = (f >= min(0.5 / factor, 0.25)) & (f <= 0.5)
    amp = np.where(band, np.maximum(f, 1e-9) ** -1.5, 0.0)
    noise = np.fft.irfftn(np.fft.rfftn(white) * amp, s=white.shape, axes=(0, 1, 2))
    noise /= np.sqrt(np.mean(noise**2))
    gain = (1.0 + detail * noise).astype(np.float32)
    return np.ascontiguousarray(np.tile(gain, (1, 2, 2)))
