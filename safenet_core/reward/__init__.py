"""The reward machine: sub-constraint verdicts, robustness and rewards (paper Section IV-A)."""

from safenet_core.reward.machine import ConstraintResult, RewardConfig, RewardMachine, RewardResult
from safenet_core.reward.trl import TRLReward, completion_text

__all__ = [
    "ConstraintResult",
    "RewardConfig",
    "RewardMachine",
    "RewardResult",
    "TRLReward",
    "completion_text",
]
