"""Bricked multiresolution stores: built by :mod:`.build`, read by :mod:`.reader`, sealed and
checked by :mod:`.integrity` and :mod:`.verify` (fault injection for tests: :mod:`.faults`)."""

from .integrity import load_manifest, seal
from .reader import BrickStore, VerifyReport

__all__ = ["BrickStore", "VerifyReport", "load_manifest", "seal"]
