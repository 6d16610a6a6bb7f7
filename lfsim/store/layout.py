"""Octree geometry of a brick store (SPEC §5 "Preprocessing").

Level 0 is the full-resolution volume; level ``L`` has shape ``ceil(shape / 2**L)`` and is tiled by
cubic bricks of ``brick`` voxels (of that level). Node ``(i, j, k)`` of level ``L`` covers level-0
voxels ``[i, i+1) * brick * 2**L`` per axis, so its children are ``(2i + {0,1}, ...)`` on level
``L - 1`` (those that exist). The top level is the first whose grid is one brick.

Each stored brick carries an apron of ``apron`` voxels on every side, copied from its neighbours (or
clamped at the volume border), so trilinear samples and central differences read inside one brick.

Work is done in *units*: ``unit`` bricks per axis (a cube of up to 8³ bricks), which is also the
shard of the brick arrays, so one worker writes whole shards.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import product

import numpy as np

from ..errors import LfsimError


@dataclass(frozen=True)
class OctreeLayout:
    """Geometry of the bricked multiresolution octree.

    Parameters
    ----------
    shape : (z, y, x) of level 0, in voxels.
    brick : interior brick size in voxels (a power of two, >= 4).
    apron : overlap voxels on each side of a brick (>= 1; 2 gives trilinear + central differences
        at the parent level too).
    unit : bricks per axis in one work unit / storage shard.
    """

    shape: tuple[int, int, int]
    brick: int = 32
    apron: int = 2
    unit: int = 8

    def __post_init__(self):
        b = self.brick
        if not isinstance(b, (int, np.integer)) or b < 4 or b & (b - 1):
            raise LfsimError(f"brick size {b} is not a power of two >= 4 (try --brick 32)")
        if not 1 <= self.apron <= b // 2:
            raise LfsimError(f"apron {self.apron} must be between 1 and brick/2 = {b // 2}")
        if self.unit < 1 or self.unit & (self.unit - 1):
            raise LfsimError(f"unit {self.unit} must be a power of two")
        if len(self.shape) != 3 or min(self.shape) < 1:
            raise LfsimError(f"volume shape {self.shape} must be three positive sizes (z, y, x)")

    # -- levels --------------------------------------------------------------------------
    @cached_property
    def levels(self) -> int:
        """Number of levels; the last holds the whole volume in one brick."""
        n, shape = 1, np.array(self.shape)
        while (shape > self.brick).any():
            shape = -(-shape // 2)
            n += 1
        return n

    def level_shape(self, level: int) -> tuple[int, int, int]:
        """(z, y, x) voxels of ``level``."""
        return tuple(int(-(-n // (1 << level))) for n in self.shape)

    def grid(self, level: int) -> tuple[int, int, int]:
        """(z, y, x) bricks of ``level``."""
        return tuple(-(-n // self.brick) for n in self.level_shape(level))

    @property
    def padded(self) -> int:
        """Stored brick edge: interior plus an apron on both sides."""
        return self.brick + 2 * self.apron

    def brick_count(self, level: int) -> int:
        return int(np.prod(self.grid(level)))

    # -- work units ----------------------------------------------------------------------
    def unit_grid(self, level: int) -> tuple[int, int, int]:
        return tuple(-(-g // self.unit) for g in self.grid(level))

    def units(self, level: int) -> list[tuple[int, int, int]]:
        """Indices (z, y, x) of the work units of ``level``, in C order."""
        return list(product(*(range(n) for n in self.unit_grid(level))))

    def unit_bricks(self, level: int, unit: tuple[int, int, int]) -> tuple[slice, slice, slice]:
        """Brick index range covered by ``unit``."""
        return tuple(slice(u * self.unit, min((u + 1) * self.unit, g))
                     for u, g in zip(unit, self.grid(level)))

    def unit_voxels(self, level: int, unit: tuple[int, int, int]) -> tuple[slice, slice, slice]:
        """Level voxel range (without apron) covered by ``unit``, clipped to the level."""
        return tuple(slice(s.start * self.brick, min(s.stop * self.brick, n))
                     for s, n in zip(self.unit_bricks(level, unit), self.level_shape(level)))

    def describe(self) -> dict:
        return {"shape_zyx": list(self.shape), "brick": self.brick, "apron": self.apron,
                "unit": self.unit, "levels": self.levels,
                "grids_zyx": [list(self.grid(level)) for level in range(self.levels)]}
