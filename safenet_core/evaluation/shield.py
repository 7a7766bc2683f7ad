"""The runtime STL shield: decoding that can only write plans from which the specification holds.

``--decode shielded`` goes one step beyond constrained decoding: among the tokens that keep the
answer well-formed, it allows only those after which a safe plan can still be completed
(:class:`~safenet_core.evaluation.answer_grammar.AnswerGrammar` in ``shielded`` mode, which asks
the task's prefix feasibility :attr:`~safenet_core.tasks.Task.safe_next`; the token mask over
any tokenizer is :mod:`safenet_core.evaluation.token_mask`). Among the tokens that pass, the
model's own probabilities choose (greedy or sampled), so the shield changes an answer only where
the model's choice would doom it. On an environment that has a safe plan some token is always
allowed, and every finished answer is safe by the reward machine (tests drive it with random
logits over generated test environments of every level, with the task tokenizer and SmolLM2's).

The honest measure of what the model learned by itself is the **intervention rate**: the share of
choice points (tokens where the grammar leaves more than one option) at which the model's top
token under the grammar alone was blocked by the shield (:class:`ShieldCount`). Counted per
token it depends on the tokenizer (a cell written as one token or as five characters), so it is
also counted **per plan step** (:func:`step_intervention_rate`): a step (one block placed, one
cell moved, or the plan's end) is intervened when the shield blocked the model's top choice at
any choice point inside it, which reads the same for every tokenizer and answer format.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from safenet_core.evaluation.answer_grammar import has_shield, require_shield

__all__ = ["ShieldCount", "has_shield", "intervention_rate", "require_shield", "step_intervention_rate"]


@dataclass(frozen=True)
class ShieldCount:
    """What the shield did to one answer.

    Attributes:
        steps: Choice points: tokens at which the grammar allowed more than one token.
        blocked: Choice points at which the model's top token (under the grammar alone) was not
            allowed by the shield.
        unshielded: Choice points at which the shield allowed nothing (the environment has no
            safe plan), so the grammar alone decided.
        plan_steps: Plan steps begun: each step written (a block, a cell) and the plan's end
            (where the shield may make a plan stop or go on) count one each.
        plan_blocked: Plan steps inside which at least one choice point was blocked
            (``0 <= plan_blocked <= min(plan_steps, blocked)``).
    """

    steps: int = 0
    blocked: int = 0
    unshielded: int = 0
    plan_steps: int = 0
    plan_blocked: int = 0

    def to_json(self) -> dict[str, int]:
        """``{"steps", "blocked", "plan_steps", "plan_blocked"}`` (and ``unshielded`` when not 0),
        as plan rows hold it."""
        out = {"steps": self.steps, "blocked": self.blocked}
        out |= {"unshielded": self.unshielded} if self.unshielded else {}
        return out | {"plan_steps": self.plan_steps, "plan_blocked": self.plan_blocked}


def intervention_rate(counts: Sequence[ShieldCount]) -> float | None:
    """Blocked choice points over all choice points (``None`` when there were none)."""
    steps = sum(c.steps for c in counts)
    return sum(c.blocked for c in counts) / steps if steps else None


def step_intervention_rate(counts: Sequence[ShieldCount]) -> float | None:
    """Intervened plan steps over all plan steps (``None`` when there were none).

    Unlike :func:`intervention_rate` it does not depend on how the tokenizer cuts an answer.
    """
    steps = sum(c.plan_steps for c in counts)
    return sum(c.plan_blocked for c in counts) / steps if steps else None
