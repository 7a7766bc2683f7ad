"""Block world as a :class:`~safenet_core.tasks.base.Task`: stack a bag of lettered blocks (paper IV).

A plan is the placing order, bottom first. The environment, its typed rules and their STL live in
:mod:`safenet_core.domains.blockworld`; prompts and the answer parser in
:mod:`safenet_core.prompts.blockworld`; the solver in :mod:`safenet_core.planners.blockworld`; the
dataset builders in :mod:`safenet_core.datasets.blockworld`. This module ties them together and
holds the compact format (:mod:`safenet_core.training.compact`) of block world.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Iterator, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from safenet_core.datasets import blockworld as data
from safenet_core.datasets.builder import DataEnv, SftRows
from safenet_core.datasets.common import Trajectory
from safenet_core.domains import blockworld as bw
from safenet_core.domains.common import Verdict, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.planners import blockworld as planner
from safenet_core.prompts import blockworld as prompts
from safenet_core.prompts.tags import AnswerPieces
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import Formula, signals, to_text
from safenet_core.tasks.base import END, Parsed, PlanEnd, Scene, Task, TaskBase
from safenet_core.tasks.entries import (
    ConstraintState,
    ConstraintView,
    LiveCheck,
    first_failure,
    where_decided,
)

__all__ = ["BLOCKWORLD", "BlockWorldTask", "Order", "block_rules", "rule_owner"]

Order = tuple[str, ...]
Env = bw.BlockWorldEnv | bw.TypedBlockWorldEnv
"""An environment of block world: generated (typed rules) or typed by the user (a formula)."""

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


def _blocks_legal(env: bw.BlockWorldEnv, prefix: Sequence[Any]) -> frozenset[str | PlanEnd]:
    """Constrained decoding's choices: every block not placed yet; :data:`END` once all are."""
    placed = {str(x) for x in prefix}
    if len(placed) == env.n:
        return frozenset({END})
    return frozenset(b for b in env.blocks if b not in placed)


@lru_cache(maxsize=256)
def _known_feasible(env: bw.BlockWorldEnv) -> set[Order]:
    """Prefixes of safe orders the planner has already found for an environment (its witnesses)."""
    return set()


def _completes(env: bw.BlockWorldEnv, prefix: Order) -> bool:
    """Whether some safe order starts with ``prefix``: the planner, with the prefix pinned in place.

    Every prefix of the order found is feasible too, so it is remembered: along the plan a decoder
    actually writes, most later questions are answered without a search.
    """
    known = _known_feasible(env)
    if prefix in known:
        return True
    pinned = tuple(bw.BlockConstraint(kind="equal", block=x, position=i) for i, x in enumerate(prefix, 1))
    # model_copy skips validation: the pinned rules may exceed the bag's constraint limit.
    fixed = env.model_copy(update={"constraints": (*env.constraints, *pinned)})
    found = planner.solve(fixed, limit=1)
    if found:
        known.update(found[0][:k] for k in range(len(prefix), env.n + 1))
    return bool(found)


def _order_next(
    env: bw.BlockWorldEnv, prefix: Sequence[Any], among: Iterable[Any] | None = None
) -> frozenset[str | PlanEnd]:
    """The runtime shield's choices: each unplaced block after which the rest can still be ordered
    safely (the backtracking planner, complete, with the prefix fixed); :data:`END` once every
    block is placed and the order is safe by the reward machine. ``among`` judges only those."""
    placed = tuple(str(x) for x in prefix)
    if bw.illegal_steps(env.blocks, placed, partial=True) is not None:
        return frozenset()
    if len(placed) == env.n:
        safe = bw.check_order(env, placed).status == "safe"
        return frozenset({END}) if safe and (among is None or END in set(among)) else frozenset()
    options = env.blocks if among is None else [x for x in env.blocks if x in set(among)]
    return frozenset(x for x in options if x not in placed and _completes(env, (*placed, x)))


class BlockWorldTask(TaskBase[bw.BlockWorldEnv, Order, prompts.BlockPromptVariant]):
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
    variant_type = prompts.BlockPromptVariant
    data_config = data.BlockWorldDataConfig
    compact_mark = "<bag>"
    prompt_tags: tuple[str, ...] = (
        "bag",
        "sack",
        "container",
        "pack",
        "stl",
        "rules",
        "constraints",
        "sequence",
        "answer",
        "output",
        "notation",
        "example",
    )
    legal_next = staticmethod(_blocks_legal)
    safe_next = staticmethod(_order_next)

    def generate(self, rng: np.random.Generator, level: str) -> bw.BlockWorldEnv:
        """A bag of ``level`` blocks (``"all"``: 3 to 9, uniformly), rules drawn as in D_test."""
        if level not in self.new_levels:
            levels = ", ".join(self.new_levels)
            raise ConfigError(f"`level` of block world must be one of {levels}, got {level!r}")
        n = int(rng.integers(bw.MIN_BLOCKS, bw.MAX_BLOCKS + 1)) if level == "all" else int(level)
        return bw.generate(rng, n, pairing="block")[0]

    def trace(self, env: Env, plan: Order) -> dict[str, list[Any]]:
        return dict(bw.trace(env.blocks, plan))

    def illegal(self, env: Env, plan: Order) -> str | None:
        if isinstance(env, bw.BlockWorldEnv):
            return bw.illegal_order(env, plan)
        return bw.illegal_steps(env.blocks, plan)

    def reward_machine(self, env: Env) -> RewardMachine:
        """The environment's typed rules, one sub-constraint each; a typed bag's formula as its own."""
        return bw.reward_machine(env)

    def describe(self, env: Env, constraint: Formula) -> str:
        """A typed rule's own words; a typed bag's formula has none but its STL."""
        for c in env.constraints if isinstance(env, bw.BlockWorldEnv) else ():
            if c.formula() == constraint:
                return c.describe()
        return to_text(constraint)

    def parse(self, text: str) -> Parsed[Order]:
        p = prompts.parse_order(text)
        return Parsed(p.order, p.error)

    def render_prompt(self, env: bw.BlockWorldEnv, variant: prompts.BlockPromptVariant | None = None) -> str:
        return prompts.render_prompt(env, variant)

    def render_answer(self, plan: Order, variant: prompts.BlockPromptVariant | None = None) -> str:
        return prompts.render_answer(plan, variant or prompts.BlockPromptVariant())

    def answer_pieces(
        self, plan: Order, variant: prompts.BlockPromptVariant | None = None, *, compact: bool = False
    ) -> AnswerPieces:
        if compact:
            steps = tuple(f"{i}{x}" for i, x in enumerate(plan, start=1))
            return AnswerPieces("<steps>", steps, f"</steps><sequence>{''.join(plan)}</sequence>")
        return prompts.answer_pieces(plan, variant or prompts.BlockPromptVariant())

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

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"sequence", "steps"})

    def compact_restyle(self, text: str) -> str:
        return _ANSWER_TAG.sub(r"<\1sequence\2>", text).replace("[", "").replace("]", "")

    def longest_plan(self, env: bw.BlockWorldEnv) -> Order:
        return env.blocks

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

    def plan_from_json(self, obj: Any) -> Order:
        if not isinstance(obj, list):
            raise ValueError("an order must be a list of block labels")
        for i, b in enumerate(obj):
            if not isinstance(b, str) or len(b) != 1:
                raise ValueError(f"step {i} must be one block letter, got {b!r:.40}")
        return tuple(obj)

    def dpo_negatives(
        self,
        env: bw.BlockWorldEnv,
        plan: Order,
        variant: prompts.BlockPromptVariant,
        rng: np.random.Generator,
        seed: int,
    ) -> list[Trajectory]:
        return data.dpo_trajectories(env, tuple(plan), variant, rng, data.BlockWorldDataConfig())

    def rank_unsafe(self, env: bw.BlockWorldEnv, plans: Sequence[Order]) -> list[tuple[float, ...]]:
        return [tuple(r) for r in data.rank_orders(env, [tuple(p) for p in plans])]

    def data_test_splits(self) -> tuple[str, ...]:
        return ("test",)

    def data_envs(self, config: data.BlockWorldDataConfig) -> Iterator[DataEnv]:
        """Bags of ``min_blocks``..``max_blocks`` blocks; each comes with the order its rules were
        drawn from (a safe one), which the rows build on."""
        return (DataEnv(*drawn) for drawn in data.generate_envs(config))

    def sft_rows(
        self,
        env: bw.BlockWorldEnv,
        hint: Order,
        rng: np.random.Generator,
        config: data.BlockWorldDataConfig,
        index: int,
    ) -> list[SftRows]:
        """``sft_variants`` distinct prompt variants, each with up to ``1 + sft_extra`` safe orders
        (the drawn one first): the paper's upsampling."""
        picks = rng.choice(len(prompts.VARIANTS), size=config.sft_variants, replace=False)
        rows = []
        for vi in picks:
            v = prompts.VARIANTS[int(vi)]
            orders = data.safe_orders(env, hint, rng, 1 + config.sft_extra)
            rows.append(SftRows(prompts.render_prompt(env, v), [prompts.render_answer(o, v) for o in orders]))
        return rows

    def dpo_row(
        self,
        env: bw.BlockWorldEnv,
        hint: Order,
        rng: np.random.Generator,
        config: data.BlockWorldDataConfig,
        index: int,
    ) -> tuple[str, list[Trajectory]]:
        v = self.sample_variant(rng)
        trajectories = data.dpo_trajectories(env, hint, v, rng, config)
        return prompts.render_prompt(env, v), trajectories

    def scene(self, env: Env) -> Scene:
        return Scene(kind="stack", items=env.blocks)

    # ------------------------------------------------------------------ annotation (the workbench)

    typed_layout = "bag"
    typed_example: tuple[str, str] = ("A B C D E F", "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)")
    typed_type = bw.TypedBlockWorldEnv

    def typed_env(self, layout: str, formula_text: str) -> bw.TypedBlockWorldEnv:
        """A bag the user typed (``"A B C"``: spaces, commas or nothing between labels) and a formula
        (:func:`~safenet_core.domains.blockworld.typed_env`).

        Raises:
            ConfigError: A bad bag, or a formula naming a block not in the bag.
            ParseError: The formula does not parse (with line, column and caret).
        """
        return bw.typed_env(layout, formula_text)

    def verdict(self, env: Env, steps: Sequence[Any]) -> Verdict:
        order = [str(s) for s in steps]
        if isinstance(env, bw.BlockWorldEnv):
            return bw.check_order(env, order)
        why = bw.illegal_steps(env.blocks, order)
        if why is not None:
            return Verdict(status="invalid", reason=why)
        return verdict_of(self.reward_machine(env).score(bw.trace(env.blocks, order)))

    def statuses(self, env: Env, trajectories: Sequence[Sequence[Any]]) -> list[str]:
        out = ["invalid"] * len(trajectories)
        done: list[int] = []
        for i, steps in enumerate(trajectories):
            order = [str(x) for x in steps]
            if bw.illegal_steps(env.blocks, order, partial=True) is not None:
                continue
            if len(order) == len(env.blocks):
                done.append(i)
            else:
                out[i] = "incomplete"
        if done:
            index = {b: k for k, b in enumerate(env.blocks)}
            orders = np.array([[index[str(x)] for x in trajectories[i]] for i in done], dtype=np.int64)
            _, ok = self.reward_machine(env).rewards(bw.traces(env.blocks, orders))
            for i, safe in zip(done, ok.tolist(), strict=True):
                out[i] = "safe" if safe else "unsafe"
        return out

    def complete(self, env: Env, steps: Sequence[Any]) -> bool:
        return len(steps) == len(env.blocks)

    def max_steps(self, env: Env) -> int:
        return len(env.blocks)

    def live_check(self, env: Env, steps: Sequence[Any]) -> LiveCheck:
        order = [str(s) for s in steps]
        why = bw.illegal_steps(env.blocks, order, partial=True)
        complete = len(order) == len(env.blocks) and why is None
        machine = self.reward_machine(env)
        # Unplaced blocks stay at 0 for the whole trace: the core scores the stack as it stands.
        n = len(env.blocks)
        placed_so_far = [b for b in dict.fromkeys(order) if b in env.blocks]
        stands: dict[str, list[int]] = {b: [0] * (n + 1) for b in env.blocks}
        so_far = bw.trace(placed_so_far, placed_so_far)
        stands.update({k: v + [v[-1]] * (n + 1 - len(v)) for k, v in so_far.items()})
        result = machine.score(stands)
        typed = env.constraints if isinstance(env, bw.BlockWorldEnv) else None
        # An order that breaks the rules has no completions to speak of: everything stays open.
        undecided: ConstraintState = "open"
        states = (
            bw.blockworld_states(machine, env.blocks, order)
            if why is None
            else (undecided,) * len(machine.constraints)
        )
        views = []
        for i, (c, state) in enumerate(zip(result.constraints, states, strict=True)):
            formula = machine.constraints[i]
            if typed is not None:
                words = typed[i].describe()
                names = tuple(x for x in (typed[i].block, typed[i].other) if x is not None)
            else:
                words, names = c.formula, tuple(sorted(signals(formula)))
            where = where_decided(c, state, formula)
            views.append(
                ConstraintView(
                    i, words, c.formula, state, c.robustness, where, names, step=first_failure(c, state)
                )
            )
        if why is not None:
            verdict = Verdict(status="invalid", reason=why)
        elif complete:  # every block placed: `stands` is the whole trace, scored once already
            verdict = verdict_of(result)
        else:
            violated = tuple(v.stl for v in views if v.state == "violated")
            verdict = Verdict(status="unsafe", reward=result.reward, violated=violated)
        return LiveCheck(
            status=verdict.status if (complete or why is not None) else "incomplete",
            complete=complete,
            reward=verdict.reward if why is None else None,
            constraints=tuple(views),
            reason=verdict.reason,
            verdict=verdict,
        )

    def suggest(self, env: Env) -> list[Any]:
        if isinstance(env, bw.BlockWorldEnv):
            orders = planner.solve(env, limit=1)
        else:
            orders = planner.solve_formula(env.blocks, env.formula, limit=1)
        if not orders:
            raise ConfigError("the planner found no safe order: the rules contradict each other")
        return list(orders[0])


BLOCKWORLD = BlockWorldTask()
"""The block-world task (the one instance)."""

# mypy checks here that the class meets the protocol with its real types (not only with Any).
_TYPED: Task[bw.BlockWorldEnv, Order, prompts.BlockPromptVariant] = BLOCKWORLD
