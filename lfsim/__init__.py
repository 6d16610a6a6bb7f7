"""lfsim — a simulation testbed for multi-projector light-field displays.

Data flow, one sub-package per stage::

    lfsim.volume         volume sources (files, Zarr, procedural zoom)      SPEC §5 "Preprocessing"
    lfsim.store          bricked multiresolution octree store (Zarr v3)     SPEC §5
    lfsim.renderer       loader/cache, stackless octree ray caster          SPEC §3, §5
    lfsim.display_model  screen, projectors, Eq. 1 rays, s(z)               SPEC §1, §2
    lfsim.observer       Mitsuba 3 prediction of what an eye sees           SPEC §1
"""

from importlib.metadata import PackageNotFoundError, version as _version

try:                                   # the installed distribution's version (pyproject.toml)
    __version__ = _version("lfsim")
except PackageNotFoundError:           # a source tree that was never installed
    __version__ = "0.0.0+unknown"

from .errors import LfsimError

__all__ = ["LfsimError", "__version__"]
