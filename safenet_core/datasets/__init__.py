"""Dataset builders for SFT, DPO and test splits (paper Sections IV-C, V-C1, V-D1).

- :func:`build` (:mod:`safenet_core.datasets.builder`): the one builder, ``build(task, config, out)``,
  over the task's hooks (:class:`~safenet_core.tasks.TaskBase` gives their defaults).
- :mod:`safenet_core.datasets.blockworld`, :mod:`~safenet_core.datasets.pathplanning`: each
  domain's config and D_DPO answers.
- :mod:`safenet_core.datasets.common`: trajectories, preference pairs, streamed writers, manifest.
"""

from safenet_core.datasets.blockworld import BlockWorldDataConfig
from safenet_core.datasets.builder import DataEnv, DataSource, SftRows, build
from safenet_core.datasets.pathplanning import PathDataConfig

__all__ = ["BlockWorldDataConfig", "DataEnv", "DataSource", "PathDataConfig", "SftRows", "build"]
