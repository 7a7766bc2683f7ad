"""A reward function with TRL's signature, ``reward(completions, **kwargs) -> list[float]``.

TRL's online trainers (GRPO, RLOO, …) call each entry of ``reward_funcs`` with the batch's
completions and every other dataset column as keyword lists. The task domains supply
``decode``, which turns one completion and its row into the specification and the trace (or no
trace when the completion is invalid); this module turns that into rewards.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from typing import Any

from safenet_core.reward.machine import RewardConfig, RewardMachine
from safenet_core.stl.formula import Formula

__all__ = ["Decoded", "TRLReward", "completion_text"]

# (specification, trace or None when the completion is invalid)
Decoded = tuple[Formula, Mapping[str, Any] | None]


def completion_text(completion: Any) -> str:
    """The text of a completion: a string, or a conversational list of ``{"role", "content"}``."""
    if isinstance(completion, str):
        return completion
    if isinstance(completion, Sequence) and completion and isinstance(completion[-1], Mapping):
        return str(completion[-1].get("content", ""))
    return str(completion)


class TRLReward:
    """Callable for ``reward_funcs``: the reward machine's total reward per completion.

    An invalid completion (``decode`` returns no trace) scores ``(m + 1)·r_lo``, below every
    valid but unsafe one (at least ``m·r_lo``), so the ordering is safe > unsafe > invalid.

    Args:
        decode: ``decode(text, row) -> (formula, trace | None)``, where ``row`` holds the other
            columns of the completion's dataset row.
        config: Reward configuration shared by all specifications.
    """

    __name__ = "safenet_stl_reward"

    def __init__(
        self,
        decode: Callable[[str, dict[str, Any]], Decoded],
        config: RewardConfig | None = None,
    ) -> None:
        self.decode = decode
        self.config = config or RewardConfig()
        self._machine = lru_cache(maxsize=1024)(self._build)

    def _build(self, formula: Formula) -> RewardMachine:
        return RewardMachine(formula, self.config)

    def __call__(self, completions: Sequence[Any], **kwargs: Any) -> list[float]:
        out: list[float] = []
        for i, completion in enumerate(completions):
            row = {
                k: v[i]
                for k, v in kwargs.items()
                if isinstance(v, Sequence) and not isinstance(v, str) and len(v) == len(completions)
            }
            formula, trace = self.decode(completion_text(completion), row)
            machine = self._machine(formula)
            if trace is None:
                out.append((len(machine.constraints) + 1) * self.config.r_lo)
            else:
                out.append(float(machine.rewards(trace)[0][0]))
        return out
