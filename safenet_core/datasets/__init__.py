"""Dataset builders for SFT, DPO and test splits (paper Sections IV-C, V-C1, V-D1).

- :mod:`safenet_core.datasets.blockworld`: :func:`build_blockworld` and its config.
- :mod:`safenet_core.datasets.pathplanning`: :func:`build_pathplanning` and its config.
- :mod:`safenet_core.datasets.common`: trajectories, preference pairs, streamed writers, manifest.
"""

from safenet_core.datasets.blockworld import BlockWorldDataConfig, build_blockworld
from safenet_core.datasets.pathplanning import PathDataConfig, build_pathplanning

__all__ = ["BlockWorldDataConfig", "PathDataConfig", "build_blockworld", "build_pathplanning"]
