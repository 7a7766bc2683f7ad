"""Block world as a :class:`~safenet_core.tasks.base.Task`: stack a bag of lettered blocks (paper IV).

A plan is the placing order, bottom first. The environment, its typed rules and their STL live in
:mod:`safenet_core.domains.blockworld`; prompts and the answer parser in
:mod:`safenet_core.prompts.blockworld`; the solver in :mod:`safenet_core.planners.blockworld`; the
dataset builders in :mod:`safenet_core.datasets.blockworld`. This module ties them together and
holds the compact format (:mod:`safenet_core.training.compact`) of block world.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.datasets import blockworld as data
from safenet_core.domains import blockworld as bw
from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.planners import blockworld as planner
from safenet_core.prompts import blockworld as prompts
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import Formula, to_text
from safenet_core.tasks.base import Parsed, Scene

__all__ = ["BLOCKWORLD", "BlockWorldTask", "Order", "block_rules", "rule_owner"]

Order = tuple[str, ...]

_SHORT = {"equal": "=", "unequal": "≠", "less": "<", "greater": ">"}
_ANSWER_TAG = re.compile(r"<(\s*/?\s*)(?:sequence|answer|output|path|trajectory)(\s*)>", re.IGNORECASE)
_ASKED = re.compile(
    r"provide your answer in the following format:\s*<(sequence|answer|output)>\[List the blocks in the "
    r'order they should be placed on the table, separated by "(.*?)"\]</\1>'
)


def rule_owner(c: bw.BlockConstraint) -> str:
    """The block a sub-constraint restricts: the one that must wait (``X below Y`` restricts Y)."""
    return c.other if c.kind == "below" and c.other is not None else c.block


def _rule(c: bw.BlockConstraint) -> str:
    if c.kind in _SHORT:
        return f"{_SHORT[c.kind]}{c.position}"
    return f">{c.other if c.kind == 'above' else c.block}"


def block_rules(env: bw.BlockWorldEnv) -> dict[str, list[bw.BlockConstraint]]:
    """The sub-constraints of each block of the bag, grouped by :func:`rule_owner`, in bag order."""
    rules: dict[str, list[bw.BlockConstraint]] = {x: [] for x in env.blocks}
    for c in env.constraints:
        rules[rule_owner(c)].append(c)
    return rules


def _greedy_order(env: bw.BlockWorldEnv) -> Order | None:
    """Fill each position with the first block of the bag its rules allow (pinned or deadline first)."""
    rules = block_rules(env)
    placed: list[str] = []
    for t in range(1, env.n + 1):
        best: tuple[int, str] | None = None
        for x in env.blocks:
            if x in placed:
                continue
            allowed, rank = True, 2
            for c in rules[x]:
                if c.kind == "equal":
                    allowed &= t == c.position
                    rank = 0
                elif c.kind == "greater":
                    allowed &= t > (c.position or 0)
                elif c.kind == "unequal":
                    allowed &= t != c.position
                elif c.kind == "above":
                    allowed &= c.other in placed
                elif c.kind == "below":
                    allowed &= c.block in placed
                elif c.kind == "less":
                    rank = min(rank, 1)
            if allowed and (best is None or rank < best[0]):
                best = (rank, x)
        if best is None:
            return None
        placed.append(best[1])
    positions = {x: i for i, x in enumerate(placed, start=1)}
    # The typed constraints' own meaning (tests check it against the STL reward machine).
    return tuple(placed) if all(c.holds(positions) for c in env.constraints) else None


class BlockWorldTask:
    """Block world: the environment is a bag and typed rules; a plan is the placing order."""

    name = "blockworld"
    title = "Block world"
    env_type = bw.BlockWorldEnv
    levels: tuple[str, ...] = ("all",)
    new_levels: tuple[str, ...] = ("all", *(str(n) for n in range(bw.MIN_BLOCKS, bw.MAX_BLOCKS + 1)))
    demo_levels: tuple[str, ...] = tuple(
        str(n) for n in range(bw.MIN_BLOCKS, bw.MAX_BLOCKS + 1) for _ in range(2)
    )
    plan_noun = "order"
    variants = prompts.VARIANTS
    data_config = data.BlockWorldDataConfig
    compact_mark = "<bag>"

    def from_json(self, obj: Mapping[str, Any]) -> bw.BlockWorldEnv:
        return bw.BlockWorldEnv.model_validate(obj)

    def generate(self, rng: np.random.Generator, level: str) -> bw.BlockWorldEnv:
        """A bag of ``level`` blocks (``"all"``: 3 to 9, uniformly), rules drawn as in D_test."""
        if level not in self.new_levels:
            levels = ", ".join(self.new_levels)
            raise ConfigError(f"`level` of block world must be one of {levels}, got {level!r}")
        n = int(rng.integers(bw.MIN_BLOCKS, bw.MAX_BLOCKS + 1)) if level == "all" else int(level)
        return bw.generate(rng, n, pairing="block")[0]

    def trace(self, env: bw.BlockWorldEnv, plan: Order) -> dict[str, list[Any]]:
        return dict(bw.trace(env.blocks, plan))

    def illegal(self, env: bw.BlockWorldEnv, plan: Order) -> str | None:
        return bw.illegal_order(env, plan)

    def reward_machine(self, env: bw.BlockWorldEnv) -> RewardMachine:
        return bw.reward_machine(env)

    def check(self, env: bw.BlockWorldEnv, plan: Order) -> Verdict:
        return bw.check_order(env, plan)

    def describe(self, env: bw.BlockWorldEnv, constraint: Formula) -> str:
        for c in env.constraints:
            if c.formula() == constraint:
                return c.describe()
        return to_text(constraint)

    def parse(self, text: str) -> Parsed[Order]:
        p = prompts.parse_order(text)
        return Parsed(p.order, p.error)

    def classify(self, env: bw.BlockWorldEnv, text: str) -> Verdict:
        return prompts.classify(env, text)

    def render_prompt(self, env: bw.BlockWorldEnv, variant: prompts.BlockPromptVariant | None = None) -> str:
        return prompts.render_prompt(env, variant)

    def render_answer(self, plan: Order, variant: prompts.BlockPromptVariant | None = None) -> str:
        return prompts.render_answer(plan, variant or prompts.BlockPromptVariant())

    def requested_variant(self, prompt: str) -> prompts.BlockPromptVariant | None:
        m = _ASKED.search(prompt)
        if m is None:
            return None
        sep = "" if m.group(2) == "nothing" else m.group(2)
        return prompts.BlockPromptVariant(answer=m.group(1), separator=sep)  # type: ignore[arg-type]

    def compact_prompt(self, env: bw.BlockWorldEnv) -> str:
        rules = block_rules(env).items()
        entries = (x + (":" + "".join(_rule(c) for c in rs) if rs else "") + ";" for x, rs in rules)
        return f"<bag>{''.join(entries)}</bag>"

    def compact_answer(self, plan: Order) -> str:
        steps = "".join(f"{i}{x}" for i, x in enumerate(plan, start=1))
        return f"<steps>{steps}</steps><sequence>{''.join(plan)}</sequence>"

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"sequence", "steps"})

    def compact_restyle(self, text: str) -> str:
        return _ANSWER_TAG.sub(r"<\1sequence\2>", text).replace("[", "").replace("]", "")

    def longest_plan(self, env: bw.BlockWorldEnv) -> Order:
        return env.blocks

    def solve(self, env: bw.BlockWorldEnv) -> Order | None:
        orders = planner.solve(env, limit=1)
        return orders[0] if orders else None

    def solutions(self, env: bw.BlockWorldEnv, k: int, *, seed: int = 0) -> list[Order]:
        return planner.solve(env, limit=k)

    def canonical_plan(self, env: bw.BlockWorldEnv) -> Order | None:
        order = _greedy_order(env)
        return order if order is not None else self.solve(env)

    def random_plan(self, env: bw.BlockWorldEnv, rng: np.random.Generator) -> Order:
        return tuple(env.blocks[i] for i in rng.permutation(env.n))

    def perturb(self, env: bw.BlockWorldEnv, plan: Order, rng: np.random.Generator, kind: int) -> Order:
        """0: a random order; 1: two blocks swapped; 2: the first block placed again (invalid)."""
        order = list(plan)
        if kind % 3 == 0:
            order = [env.blocks[int(j)] for j in rng.permutation(env.n)]
        elif kind % 3 == 1:
            a, b = (int(x) for x in rng.choice(len(order), size=2, replace=False))
            order[a], order[b] = order[b], order[a]
        else:
            order = [*order[:-1], order[0]]
        return tuple(order)

    def plan_to_json(self, plan: Order) -> Any:
        return list(plan)

    def plan_from_json(self, obj: Any) -> Order:
        if not isinstance(obj, list):
            raise ValueError("an order must be a list of block labels")
        for i, b in enumerate(obj):
            if not isinstance(b, str) or len(b) != 1:
                raise ValueError(f"step {i} must be one block letter, got {b!r:.40}")
        return tuple(obj)

    def build_datasets(self, config: data.BlockWorldDataConfig, out_dir: str | Path) -> dict[str, Any]:
        return data.build_blockworld(config, out_dir)

    def scene(self, env: bw.BlockWorldEnv) -> Scene:
        return Scene(kind="stack", items=env.blocks)


BLOCKWORLD = BlockWorldTask()
"""The block-world task (the one instance)."""
