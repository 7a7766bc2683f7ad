"""The runtime STL shield: decoding that can only write plans from which the specification holds.

``--decode shielded`` goes one step beyond constrained decoding
(:mod:`safenet_core.evaluation.constrained`): at every token the compact-answer grammar allows,
the shield also asks the task whether a safe plan can still be completed after it
(:attr:`~safenet_core.tasks.Task.safe_next`, prefix feasibility: for block world the planner
with the prefix pinned, for path planning a backward reachability over ``(cell, step)`` inside
the goal window). Among the tokens that pass, the model's own probabilities choose (greedy or
sampled), so the shield changes an answer only where the model's choice would doom it.

How a token is judged. The task reads the plan steps a token prefix has written completely
(:attr:`~safenet_core.tasks.Task.compact_steps`). A token that completes a step is allowed when
that step is one of the safe choices after the steps before it; a token that closes the plan
when ending there is safe; a token in the middle of a step (``(`` or ``3`` of a five-token cell,
the position number before a block label) when some grammar continuation of it completes an
allowed step (a search a few tokens deep). On an environment that has a safe plan this is exact:
some token is always allowed, and every finished answer is safe by the reward machine (tests
drive it with random logits over generated test environments of every level).

The honest measure of what the model learned by itself is the **intervention rate**: the share of
choice points (tokens where the grammar leaves more than one option) at which the model's top
token under the grammar alone was blocked by the shield (:class:`ShieldCount`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.evaluation.constrained import PlanConstraint, has_grammar
from safenet_core.scoring import Env
from safenet_core.tasks import task_of, tasks
from safenet_core.tasks.base import END

__all__ = ["Shield", "ShieldCount", "ShieldProcessor", "has_shield", "intervention_rate", "require_shield"]


@dataclass(frozen=True)
class ShieldCount:
    """What the shield did to one answer.

    Attributes:
        steps: Choice points: tokens at which the grammar allowed more than one token.
        blocked: Choice points at which the model's top token (under the grammar alone) was not
            allowed by the shield.
        unshielded: Choice points at which the shield allowed nothing (the environment has no
            safe plan), so the grammar alone decided.
    """

    steps: int = 0
    blocked: int = 0
    unshielded: int = 0

    def to_json(self) -> dict[str, int]:
        """``{"steps": n, "blocked": k}`` (and ``unshielded`` when not 0), as plan rows hold it."""
        out = {"steps": self.steps, "blocked": self.blocked}
        return out | ({"unshielded": self.unshielded} if self.unshielded else {})


def intervention_rate(counts: Sequence[ShieldCount]) -> float | None:
    """Blocked choice points over all choice points (``None`` when there were none)."""
    steps = sum(c.steps for c in counts)
    return sum(c.blocked for c in counts) / steps if steps else None


def has_shield(task: Any) -> bool:
    """Whether shielded decoding supports a task (a grammar, prefix feasibility and a step reader)."""
    return (
        has_grammar(task)
        and getattr(task, "safe_next", None) is not None
        and getattr(task, "compact_steps", None) is not None
    )


def require_shield(envs: Sequence[Env]) -> None:
    """Check that shielded decoding supports the task of every environment.

    Raises:
        ConfigError: An environment's task has no shield (the message names it).
    """
    for task in dict.fromkeys(task_of(env) for env in envs):
        if not has_shield(task):
            supported = [t.name for t in tasks().values() if has_shield(t)]
            instead = (
                "`--decode constrained` or `--decode greedy`"
                if has_grammar(task)
                else ("`--decode greedy` or `--decode best-of-k`")
            )
            raise ConfigError(
                f"shielded decoding has no prefix feasibility for the task {task.name!r} (it supports "
                f"{', '.join(map(repr, supported))}); use {instead}"
            )


class Shield:
    """The shield of one environment: which of the grammar's next tokens keep a safe plan possible.

    Args:
        env: The environment the answer is for.
        eos: The end-of-sequence token.
        cell_tokens: Cells are single tokens ``(x,y)`` (else five tokens ``( x , y )``).

    Raises:
        ConfigError: The environment's task has no shield (:func:`require_shield`).
    """

    def __init__(self, env: Env, eos: str, *, cell_tokens: bool = False) -> None:
        require_shield([env])
        task = task_of(env)
        grammar, safe_next, read = task.compact_grammar, task.safe_next, task.compact_steps
        if grammar is None or safe_next is None or read is None:  # require_shield said so already
            raise ConfigError(f"shielded decoding does not support the task {task.name!r}")
        self.env = env
        self._eos = eos
        self._cells = cell_tokens
        self._grammar = grammar
        self._safe_next = safe_next
        self._read = read
        self._choices: dict[tuple[Any, ...], frozenset[Any]] = {}
        self._one: dict[tuple[tuple[Any, ...], Any], bool] = {}

    def choices(self, prefix: Sequence[Any]) -> frozenset[Any]:
        """The task's safe next choices after a plan prefix (cached: each prefix is asked once)."""
        key = tuple(prefix)
        got = self._choices.get(key)
        if got is None:
            got = self._choices[key] = self._safe_next(self.env, key, None)
        return got

    def is_choice(self, prefix: Sequence[Any], step: Any) -> bool:
        """Whether ``step`` (or :data:`END`) is a safe choice after ``prefix``, asking about it alone."""
        key = tuple(prefix)
        full = self._choices.get(key)
        if full is not None:
            return step in full
        one = (key, step)
        got = self._one.get(one)
        if got is None:
            got = self._one[one] = step in self._safe_next(self.env, key, (step,))
        return got

    def grammar(self, generated: Sequence[str]) -> list[str]:
        """The grammar's next tokens after ``generated`` (constrained decoding's)."""
        return self._grammar(self.env, generated, self._eos, self._cells)

    def allowed(self, generated: Sequence[str], candidates: Sequence[str] | None = None) -> list[str]:
        """The tokens among ``candidates`` (default: the grammar's next tokens) that keep a safe plan
        possible after ``generated`` (the answer's tokens so far, assumed shielded up to here).

        Empty only when no safe plan starts with ``generated`` (on a feasible environment: never
        for a shielded prefix).
        """
        tokens = list(generated)
        if candidates is None:
            candidates = self.grammar(tokens)
        base = len(self._read(self.env, tokens, self._cells)[0])
        return [t for t in candidates if self._keeps([*tokens, t], base)]

    def first_allowed(self, generated: Sequence[str], ranked: Sequence[str]) -> str | None:
        """The first token of ``ranked`` (the model's preference order) that :meth:`allowed` allows,
        judging no more than needed; ``None`` when none is."""
        tokens = list(generated)
        base = len(self._read(self.env, tokens, self._cells)[0])
        return next((t for t in ranked if self._keeps([*tokens, t], base)), None)

    def _keeps(self, tokens: list[str], base: int) -> bool:
        steps, closed = self._read(self.env, tokens, self._cells)
        if len(steps) > base and not self.is_choice(steps[:-1], steps[-1]):
            return False
        if closed:
            return self.is_choice(steps, END)
        if len(steps) > base:
            return True
        if tokens[-1] == self._eos:  # an answer that ends without closing its plan is no plan
            return False
        # In the middle of a step: some way of finishing it must be allowed.
        return any(self._keeps([*tokens, t], base) for t in self.grammar(tokens))


class ShieldProcessor:
    """A Hugging Face logits processor for one ``generate`` call: grammar and shield, with counts.

    Every token outside the shielded choices gets ``-inf``, so greedy decoding takes the model's
    most likely safe token and sampling draws among the safe ones by the model's probabilities.
    For greedy decoding (``greedy=True``) the shield judges the grammar's tokens in the model's
    order and stops at the first safe one, which is all greedy needs (the same answer, fewer
    questions). Rows are matched to environments by their prompt tokens
    (:class:`~safenet_core.evaluation.constrained.PlanConstraint`); :attr:`counts` holds one
    :class:`ShieldCount` per row of the generated batch (``num_return_sequences`` rows per prompt).

    Args:
        tokenizer: The model's tokenizer (every label, number and tag must be one token).
        envs: The environment of each prompt of the batch.
        prompt_ids: The padded prompt token ids of the batch.
        greedy: Only the best safe token matters (greedy decoding), not the set of safe ones.

    Raises:
        ConfigError: A task has no grammar or no shield, or the tokenizer lacks a grammar token.
    """

    def __init__(self, tokenizer: Any, envs: Sequence[Env], prompt_ids: Any, *, greedy: bool = False) -> None:
        require_shield(envs)
        self._grammar = PlanConstraint(tokenizer, envs, prompt_ids)
        eos, cells = self._grammar.eos, self._grammar.cell_tokens
        self._shields = {env.id: Shield(env, eos, cell_tokens=cells) for env in envs}
        self._greedy = greedy
        self.counts: list[ShieldCount] = []

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        """Mask ``scores`` (rows × vocabulary) to the shielded tokens of each row."""
        import torch

        rows = input_ids.tolist()
        if len(self.counts) != len(rows):
            self.counts = [ShieldCount() for _ in rows]
        mask = torch.full_like(scores, -torch.inf)
        for r, ids in enumerate(rows):
            env, generated = self._grammar.row(ids)
            shield = self._shields[env.id]
            options = shield.grammar(generated)
            option_ids = [self._grammar.token_id(t) for t in options]
            if len(options) > 1:
                order = torch.argsort(scores[r, option_ids], descending=True, stable=True).tolist()
                ranked = [options[i] for i in order]
                if self._greedy:
                    best = shield.first_allowed(generated, ranked)
                    safe = [] if best is None else [best]
                else:
                    safe = shield.allowed(generated, options)
                c = self.counts[r]
                if not safe:  # no safe plan exists: the grammar alone decides
                    safe = options
                    c = ShieldCount(c.steps + 1, c.blocked, c.unshielded + 1)
                else:
                    c = ShieldCount(c.steps + 1, c.blocked + (ranked[0] not in safe), c.unshielded)
                self.counts[r] = c
                option_ids = [self._grammar.token_id(t) for t in safe]
            mask[r, option_ids] = 0.0
        return scores + mask
