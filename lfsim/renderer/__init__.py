"""Volume renderer: transfer functions, pre-integration, (loader/cache, ray caster) — SPEC §3, §5."""

from .preintegration import (DEFAULT_RESOLUTION, EPSILON, PreintegratedTF, PreintegrationTables,
                             preintegrate, segment_reference)
from .transfer_function import TransferFunction

__all__ = ["DEFAULT_RESOLUTION", "EPSILON", "PreintegratedTF", "PreintegrationTables",
           "TransferFunction", "preintegrate", "segment_reference"]
