"""Device storage of bricks: a pool of slots, each one padded brick of ``P³`` 8-bit voxels.

Layout ``'array'`` (both backends): one flat ``UInt8`` array, slot ``s`` at ``[s P³, (s+1) P³)``,
voxel ``(x, y, z)`` of the brick at ``(z P + y) P + x``. Uploading a brick is one in-place
``dr.scatter``; sampling is a trilinear filter over 8 gathers (on LLVM as fast as a texture, which
is software there too). Slot 0 is reserved and all zeros: constant bricks point at it and decode to
their offset alone.
"""

from __future__ import annotations

import drjit as dr
import numpy as np

from ..errors import LfsimError
from ._device import to_device


class BrickAtlas:
    """``capacity`` brick slots of ``padded``³ voxels on the backend of ``module``.

    Parameters
    ----------
    capacity : number of slots, including the reserved zero slot 0.
    padded : brick edge with apron (B + 2 a).
    module : ``drjit.llvm`` or ``drjit.cuda`` (see :func:`lfsim.backend.array_module`).
    """

    def __init__(self, capacity: int, padded: int, module):
        if capacity < 2:
            raise LfsimError(f"brick atlas needs at least 2 slots, got {capacity}")
        if capacity * padded ** 3 >= 2 ** 32:
            raise LfsimError(f"{capacity} slots of {padded}³ exceed Dr.Jit's 2³² elements per "
                             "array; lower the cache budget")
        self.capacity, self.padded, self.m = int(capacity), int(padded), module
        self.data = dr.zeros(module.UInt8, self.capacity * padded ** 3)
        self.uploaded_bricks = 0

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
        n3 = self.padded ** 3
        index = (slots[:, None] * n3 + np.arange(n3)[None, :]).astype(np.uint32)
        dr.scatter(self.data, to_device(self.m.UInt8, bricks), to_device(self.m.UInt32, index))
        self.uploaded_bricks += len(slots)

    # -- sampling (inside kernels) ----------------------------------------------------------
    def sample(self, slot, p):
        """Trilinear sample of the bricks in ``slot`` (UInt32) at padded-brick voxel coordinates
        ``p`` (Array3f, ``(x, y, z)``, voxel ``i``'s centre at ``i + 0.5``), clamped to the brick.

        Returns the code as a Float in [0, 255].
        """
        m, P = self.m, self.padded
        q = p - 0.5
        i0 = dr.clip(m.Array3i(dr.floor(q)), 0, P - 2)
        f = dr.clip(q - m.Array3f(i0), 0.0, 1.0)
        base = m.UInt32(slot) * (P ** 3) + m.UInt32((i0.z * P + i0.y) * P + i0.x)
        out = m.Float(0)
        for dz in (0, 1):
            wz = f.z if dz else 1.0 - f.z
            for dy in (0, 1):
                wy = f.y if dy else 1.0 - f.y
                row = base + (dz * P + dy) * P
                v0 = m.Float(dr.gather(m.UInt8, self.data, row))
                v1 = m.Float(dr.gather(m.UInt8, self.data, row + 1))
                out += wz * wy * dr.lerp(v0, v1, f.x)
        return out
