"""Device storage of bricks: a pool of slots, each one padded brick of ``P³`` 8-bit voxels.

Three layouts with one interface (``upload``, ``sample``), chosen by :func:`make_atlas`:

- :class:`BrickAtlas` (``'array'``): one flat ``UInt8`` array, slot ``s`` at
  ``[s P³, (s+1) P³)``, voxel ``(x, y, z)`` of the brick at ``(z P + y) P + x``. Uploading is one
  in-place ``dr.scatter``; sampling is a trilinear filter over 8 gathers (on LLVM as fast as a
  texture, which is software there too).
- :class:`GradientAtlas` (``'gradient'``, the LLVM default): the same, plus each voxel's central
  differences packed in one ``UInt32`` (computed at upload), so a shaded sample's gradient is 8
  gathers instead of 32 (5 bytes per voxel instead of 1: the cache holds a fifth of the bricks).
- :class:`PagedAtlas` wraps several of either when one would exceed Dr.Jit's 2³² elements.
- :class:`TextureAtlas` (``'texture'``, the CUDA default): slots tile a 3D 8-bit texture, so the
  texture units filter in hardware. Uploads scatter into a linear copy that is copied into the
  texture after each upload call (the cache makes one per frame).

Slot 0 is reserved and all zeros: constant bricks point at it and decode to their offset alone.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from ...backend import texture_filtering
from ...errors import LfsimError
from .._device import to_device


class BrickAtlas:
    """``capacity`` brick slots of ``padded``³ voxels on the backend of ``module``.

    Parameters
    ----------
    capacity : number of slots, including the reserved zero slot 0.
    padded : brick edge with apron (B + 2 a).
    module : a Dr.Jit array namespace, e.g. ``drjit.llvm`` (see :func:`lfsim.backend.array_module`).
    """

    #: the arrays a kernel reads, for Dr.Jit's traversal (a frozen frame takes them as inputs)
    DRJIT_STRUCT = {"data": object}
    BYTES_PER_VOXEL = 1          # device bytes per padded voxel (the cache budget divides by it)

    def __init__(self, capacity: int, padded: int, module):
        if capacity < 2:
            raise LfsimError(f"brick atlas needs at least 2 slots, got {capacity}")
        if capacity * padded ** 3 >= 2 ** 32:
            raise LfsimError(f"{capacity} slots of {padded}³ exceed Dr.Jit's 2³² elements per "
                             "array; lower the cache budget")
        self.capacity, self.padded, self.m = int(capacity), int(padded), module
        self.uploaded_bricks = 0
        self._allocate()

    def _allocate(self) -> None:
        self.data = dr.zeros(self.m.UInt8, self.capacity * self.padded ** 3)

    @property
    def nbytes(self) -> int:
        return self.capacity * self.padded ** 3

    def __repr__(self) -> str:
        return (f"BrickAtlas[{self.capacity} slots of {self.padded}³, "
                f"{self.nbytes / 2**20:.1f} MiB, {self.m.__name__}]")

    # -- upload -----------------------------------------------------------------------------
    def upload(self, slots: np.ndarray, bricks: np.ndarray) -> None:
        """Write ``bricks`` (n, P, P, P) uint8, ``(z, y, x)`` order, into ``slots`` (n,)."""
        slots = np.asarray(slots, np.int64).ravel()
        if len(slots) == 0:
            return
        if slots.min() < 1 or slots.max() >= self.capacity:
            raise ValueError(f"slots must be in 1..{self.capacity - 1} (slot 0 is reserved)")
        m, n3 = self.m, self.padded ** 3
        voxel = dr.arange(m.UInt32, len(slots) * n3)          # indices built on the device
        slot = dr.gather(m.UInt32, to_device(m.UInt32, slots), voxel // n3)
        dr.scatter(self.data, to_device(m.UInt8, bricks), self._voxel_index(slot, voxel % n3))
        self._uploaded()
        self.uploaded_bricks += len(slots)

    def bricks(self, slots) -> np.ndarray:
        """Read back the bricks in ``slots``: (n, P, P, P) uint8, ``(z, y, x)`` (tests, tools)."""
        slots = np.asarray(slots, np.int64).ravel()
        m, n3 = self.m, self.padded ** 3
        voxel = dr.arange(m.UInt32, len(slots) * n3)
        slot = dr.gather(m.UInt32, to_device(m.UInt32, slots), voxel // n3)
        out = dr.gather(m.UInt8, self.data, self._voxel_index(slot, voxel % n3))
        return np.asarray(out).reshape(len(slots), *(3 * (self.padded,)))

    def _voxel_index(self, slot, local):
        """Storage index of voxel ``local`` ((z P + y) P + x) of the brick in ``slot``."""
        return slot * (self.padded ** 3) + local

    def _uploaded(self) -> None:
        """Hook after a scatter (the texture layout refreshes its texture)."""

    # -- sampling (inside kernels) ----------------------------------------------------------
    def sample(self, slot, p):
        """Trilinear sample of the bricks in ``slot`` (UInt32) at padded-brick voxel coordinates
        ``p`` (Array3f, ``(x, y, z)``, voxel ``i``'s centre at ``i + 0.5``), clamped to the brick.

        Returns the code as a Float in [0, 255]. ``sample_at(locate(slot), p)``: a caller that
        samples one brick many times locates it once.
        """
        return self.sample_at(self.locate(slot), p)

    def locate(self, slot):
        """Where ``slot``'s brick starts in the storage (what :meth:`sample_at` needs)."""
        return self.m.UInt32(slot) * (self.padded ** 3)

    def sample_at(self, where, p):
        m = self.m
        return _trilinear(m, self.padded, where, p, lo=0,
                          read=lambda at: m.Float(dr.gather(m.UInt8, self.data, at)))


class GradientAtlas(BrickAtlas):
    """:class:`BrickAtlas` plus per-voxel central differences, for shading on the CPU.

    Voxel ``v`` of a padded brick stores ``d_a = v[i + e_a] − v[i − e_a]`` (integers in
    [−255, 255]) for the three axes as ``(d_x + 255) | (d_y + 255) << 9 | (d_z + 255) << 18`` in
    ``grad`` (``UInt32``, the same layout as ``data``); the brick's outermost voxels, which have
    no neighbour on one side, store a zero difference along that axis. Trilinear filtering is
    linear and shift-invariant, so the trilinear blend of ``d_a / 2`` at ``q`` *is* the central
    difference of the trilinear filter, ``(T(q + e_a) − T(q − e_a)) / 2``: :meth:`gradient_at`
    equals :meth:`~lfsim.renderer.kernel.sampling.BrickSampler.gradient_shared` exactly (9 bits
    hold every difference; only float rounding differs), from 8 ``UInt32`` gathers instead of 32
    ``UInt8`` ones. The same cell clamp applies: the 2×2×2 cell is kept one voxel inside the
    brick, so the edge entries are never read.
    """

    DRJIT_STRUCT = {"data": object, "grad": object}
    BYTES_PER_VOXEL = 5
    _BITS, _BIAS = 9, 255

    def _allocate(self) -> None:
        super()._allocate()
        self.grad = dr.zeros(self.m.UInt32, self.capacity * self.padded ** 3)

    @property
    def nbytes(self) -> int:
        return self.capacity * self.padded ** 3 * self.BYTES_PER_VOXEL

    def __repr__(self) -> str:
        return super().__repr__().replace("BrickAtlas[", "GradientAtlas[")

    @classmethod
    def pack_differences(cls, bricks: np.ndarray) -> np.ndarray:
        """(n, P, P, P) uint8 ``(z, y, x)`` → (n, P, P, P) uint32 packed central differences:
        the NumPy oracle of what :meth:`upload` computes on the device."""
        v = np.asarray(bricks, np.int32)
        packed = np.zeros(v.shape, np.uint32)
        for shift, axis in ((0, 3), (cls._BITS, 2), (2 * cls._BITS, 1)):     # x, y, z
            d = np.zeros(v.shape, np.int32)                 # the outer faces: no difference
            d[_along(axis, 1, -1)] = v[_along(axis, 2, None)] - v[_along(axis, None, -2)]
            packed |= (d + cls._BIAS).astype(np.uint32) << np.uint32(shift)
        return packed

    def upload(self, slots: np.ndarray, bricks: np.ndarray) -> None:
        super().upload(slots, bricks)
        slots = np.asarray(slots, np.int64).ravel()
        if len(slots) == 0:
            return
        # the differences are taken on the device from the bricks just written, in one kernel
        # (:meth:`pack_differences` is its NumPy oracle)
        m, P = self.m, self.padded
        n3 = P ** 3
        voxel = dr.arange(m.UInt32, len(slots) * n3)
        slot = dr.gather(m.UInt32, to_device(m.UInt32, slots), voxel // n3)
        local = voxel % n3
        at = self._voxel_index(slot, local)
        coords = (local % P, local // P % P, local // (P * P))          # x, y, z
        packed = m.UInt32(0)
        for k, (c, stride) in enumerate(zip(coords, (1, P, P * P))):
            inner = (c >= 1) & (c <= P - 2)
            up = m.Int32(dr.gather(m.UInt8, self.data, at + stride, inner))
            down = m.Int32(dr.gather(m.UInt8, self.data, at - stride, inner))
            d = dr.select(inner, up - down, 0) + self._BIAS
            packed |= m.UInt32(d) << (k * self._BITS)
        dr.scatter(self.grad, packed, at)

    def gradient_at(self, where, q):
        """``(T(q + e_a) − T(q − e_a)) / 2`` per axis (Array3f, codes per padded-brick voxel) at
        padded-brick coordinates ``q`` of the brick at ``where``."""
        m, bits = self.m, self._BITS
        mask = (1 << bits) - 1

        def read(at):
            w = dr.gather(m.UInt32, self.grad, at)
            return m.Array3f(m.Float(w & mask), m.Float((w >> bits) & mask),
                             m.Float(w >> (2 * bits)))

        # the cell one voxel inside the brick: its corners' differences are all stored
        return (_trilinear(m, self.padded, where, q, lo=1, read=read) - float(self._BIAS)) * 0.5


def _trilinear(m, P: int, where, p, *, lo: int, read):
    """Trilinear filter at padded-brick coordinates ``p`` (voxel ``i``'s centre at ``i + 0.5``) of
    the brick at storage offset ``where``, from ``read(storage index)`` per corner; the 2×2×2
    cell is clamped to ``[lo, P − 1 − lo]`` per axis and the weights to [0, 1]."""
    q = p - 0.5
    i = dr.clip(m.Array3i(dr.floor(q)), lo, P - 2 - lo)
    f = dr.clip(q - m.Array3f(i), 0.0, 1.0)
    base = where + m.UInt32((i.z * P + i.y) * P + i.x)
    out = None
    for dz in (0, 1):
        wz = f.z if dz else 1.0 - f.z
        for dy in (0, 1):
            wy = f.y if dy else 1.0 - f.y
            row = base + (dz * P + dy) * P
            term = (wz * wy) * dr.lerp(read(row), read(row + 1), f.x)
            out = term if out is None else out + term
    return out


def _along(axis: int, start, stop) -> tuple:
    """The index ``[..., start:stop, ...]`` on ``axis`` of a 4-D array."""
    index = [slice(None)] * 4
    index[axis] = slice(start, stop)
    return tuple(index)


class TextureAtlas(BrickAtlas):
    """Slots tiled in a 3D ``Texture3f8u`` of ``(nz P, ny P, nx P)`` voxels, hardware-filtered on
    CUDA. Slot ``s`` sits at tile ``(s % nx, s // nx % ny, s // (nx ny))``."""

    DRJIT_STRUCT = {"data": object, "texture": object}

    def _allocate(self) -> None:
        nx = max(1, int(round(self.capacity ** (1 / 3))))
        nz = -(-self.capacity // (nx * nx))
        self.tiles, P = (nx, nx, nz), self.padded
        if nx * nx * nz * P ** 3 >= 2 ** 32:
            raise LfsimError(f"{self.capacity} slots of {P}³ exceed Dr.Jit's 2³² elements per "
                             "texture; lower the cache budget")
        self.texture = self.m.Texture3f8u([nz * P, nx * P, nx * P], 1)
        self.data = dr.zeros(self.m.UInt8, nx * nx * nz * P ** 3)   # linear copy, scattered into
        self.texture.set_value(self.data)

    def __repr__(self) -> str:
        return super().__repr__().replace("BrickAtlas[", f"TextureAtlas[{self.tiles} tiles, ")

    def _voxel_index(self, slot, local):
        P, (nx, ny, _) = self.padded, self.tiles
        z, y, x = local // (P * P), local // P % P, local % P
        gz = slot // (nx * ny) * P + z
        gy = slot // nx % ny * P + y
        gx = slot % nx * P + x
        return (gz * (ny * P) + gy) * (nx * P) + gx

    def _uploaded(self) -> None:
        self.texture.set_value(self.data)      # one copy per upload call (the cache: per frame)

    def locate(self, slot):
        """The tile's corner in texels (Array3f)."""
        m, P, (nx, ny, _) = self.m, self.padded, self.tiles
        s = m.UInt32(slot)
        return m.Array3f(m.Float(s % nx), m.Float(s // nx % ny), m.Float(s // (nx * ny))) * P

    def sample_at(self, where, p):
        m, P, (nx, ny, nz) = self.m, self.padded, self.tiles
        q = dr.clip(p, 0.5, P - 0.5)                      # never filter across into a neighbour
        coord = (where + q) * m.Array3f(1.0 / (nx * P), 1.0 / (ny * P), 1.0 / (nz * P))
        return self.texture.eval(coord)[0] * 255.0


class PagedAtlas:
    """Several atlases behind one slot space, for caches beyond Dr.Jit's 2³² elements per array.

    Global slot 0 is page 0's zero slot; global slot ``s > 0`` is local slot ``(s - 1) % (n - 1) + 1``
    of page ``(s - 1) // (n - 1)``, for pages of ``n`` slots (each page keeps its own slot 0).
    A sample reads every page and keeps its own page's value, so paging costs lookups: it is used
    only where one page cannot hold the cache.
    """

    DRJIT_STRUCT = {"pages": object}

    def __init__(self, capacity: int, padded: int, module, page_class=BrickAtlas,
                 page_slots: int | None = None):
        n = page_slots or (2 ** 32 - 1) // padded ** 3
        if n < 2:
            raise LfsimError(f"an atlas page of {n} slots of {padded}³ cannot hold a brick")
        n_pages = max(1, -(-(capacity - 1) // (n - 1)))
        self.capacity, self.padded, self.m, self.page_slots = int(capacity), int(padded), module, n
        self.BYTES_PER_VOXEL = page_class.BYTES_PER_VOXEL
        self.pages = [page_class(min(n, capacity - k * (n - 1)), padded, module)
                      for k in range(n_pages)]

    @property
    def nbytes(self) -> int:
        return sum(p.nbytes for p in self.pages)

    @property
    def uploaded_bricks(self) -> int:
        return sum(p.uploaded_bricks for p in self.pages)

    def __repr__(self) -> str:
        return f"PagedAtlas[{len(self.pages)} pages: {', '.join(map(repr, self.pages))}]"

    def _split(self, slots):
        """(page, local slot) of global slots (NumPy or Dr.Jit)."""
        n = self.page_slots - 1
        page = (slots - 1) // n
        return page, slots - page * n

    def upload(self, slots: np.ndarray, bricks: np.ndarray) -> None:
        slots = np.asarray(slots, np.int64).ravel()
        if len(slots) and (slots.min() < 1 or slots.max() >= self.capacity):
            raise ValueError(f"slots must be in 1..{self.capacity - 1} (slot 0 is reserved)")
        page, local = self._split(slots)
        for k in np.unique(page):
            self.pages[k].upload(local[page == k], np.asarray(bricks)[page == k])

    def bricks(self, slots) -> np.ndarray:
        slots = np.asarray(slots, np.int64).ravel()
        out = np.zeros((len(slots), *(3 * (self.padded,))), np.uint8)
        page, local = self._split(np.maximum(slots, 1))
        for k in np.unique(page):
            out[page == k] = self.pages[k].bricks(local[page == k])
        return out

    def locate(self, slot):
        return self.m.UInt32(slot)

    def sample_at(self, where, p):
        return self.sample(where, p)

    def sample(self, slot, p):
        m = self.m
        s = m.UInt32(slot)
        if len(self.pages) == 1:
            return self.pages[0].sample(s, p)
        page, local = self._split(dr.maximum(s, 1))
        local = dr.select(s == 0, 0, local)
        out = m.Float(0)
        for k, atlas in enumerate(self.pages):
            mine = dr.select(s == 0, k == 0, page == k)
            out += dr.select(mine, atlas.sample(dr.select(mine, local, 0), p), 0.0)
        return out


ATLAS_KINDS = {"array": BrickAtlas, "gradient": GradientAtlas, "texture": TextureAtlas}


def atlas_class(kind: str, module) -> type:
    """The atlas class of ``kind``: ``'auto'`` is ``'texture'`` where textures filter in hardware
    (CUDA, :func:`lfsim.backend.texture_filtering`), ``'gradient'`` elsewhere (LLVM)."""
    if kind == "auto":
        kind = "texture" if texture_filtering(module) else "gradient"
    if kind not in ATLAS_KINDS:
        raise LfsimError(f"atlas kind {kind!r} must be 'auto' or one of {', '.join(ATLAS_KINDS)}")
    return ATLAS_KINDS[kind]


def make_atlas(capacity: int, padded: int, module, kind: str = "auto", *,
               page_slots: int | None = None):
    """A brick atlas of :func:`atlas_class` ``(kind, module)``; paged (:class:`PagedAtlas`) when
    one array or texture cannot hold ``capacity`` slots."""
    cls = atlas_class(kind, module)
    limit = page_slots or _max_slots(cls, padded)
    if capacity > limit:
        return PagedAtlas(capacity, padded, module, cls, limit)
    return cls(capacity, padded, module)


def _max_slots(cls, padded: int) -> int:
    """Most slots one page of ``cls`` holds under 2³² elements (the texture rounds to a cube)."""
    n = (2 ** 32 - 1) // padded ** 3
    if cls is TextureAtlas:                 # nx² nz tiles with nx = round(cbrt(capacity))
        while n > 2 and (lambda nx: nx * nx * -(-n // (nx * nx)))(max(1, round(n ** (1 / 3)))) \
                * padded ** 3 >= 2 ** 32:
            n -= 1
    return n
