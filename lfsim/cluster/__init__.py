"""Sort-first light-field rendering over MPI (SPEC §5 "Cluster"): a front end (rank 0) and render
nodes (ranks 1..n), each the single-process light-field renderer restricted to its projectors.

:mod:`.assign` (block / interleaved / dynamic assignments, pure functions), :mod:`.planner`
(the dynamic strategy's frame-to-frame re-planning from measured costs), :mod:`.protocol`
(the messages), :mod:`.node` (a render rank's loop), :mod:`.front` (gathering with deadlines,
rank-death detection), :mod:`.run` (the still light field and sequences); the command is
``lfsim cluster lightfield`` (:mod:`lfsim.commands.cluster`).
"""

from .assign import STRATEGIES, block, dynamic, imbalance, interleaved, node_loads, plan

__all__ = ["STRATEGIES", "block", "dynamic", "imbalance", "interleaved", "node_loads", "plan"]
