"""Task domains: environment models, seeded generators, traces and STL specifications.

- :mod:`safenet_core.domains.blockworld`: stack a bag of blocks in an order that meets STL rules.
- :mod:`safenet_core.domains.pathplanning`: move on a grid to a goal within a time window.
- :mod:`safenet_core.domains.common`: content-hash ids, plan verdicts and JSON Lines files.

Prompts and the parsers of model answers are in :mod:`safenet_core.prompts`; the symbolic
planners in :mod:`safenet_core.planners`; loading, classifying and scoring plan files in
:mod:`safenet_core.scoring`.
"""

from safenet_core.domains.blockworld import BlockConstraint, BlockWorldEnv
from safenet_core.domains.common import Status, Verdict
from safenet_core.domains.pathplanning import PathEnv

__all__ = ["BlockConstraint", "BlockWorldEnv", "PathEnv", "Status", "Verdict"]
