"""The path-planning datasets (paper V-D1): D_SFT, D_DPO and one D_test file per level.

:func:`safenet_core.datasets.build` writes them through the task's hooks; this module holds what
is path planning's own: the sizes (:class:`PathDataConfig`) and the D_DPO answers.

- **D_SFT**: one row per environment (``sft_plans`` rows if asked), a safe path from the
  planner in a random prompt variant. (The paper filtered Claude's paths and kept 752 rows; the
  planner gives a golden path for every environment.)
- **D_DPO**: per environment up to ``dpo_safe`` safe paths (the planner's diverse plans),
  ``dpo_unsafe`` unsafe ones (targeted perturbations of safe paths — late arrival, stopping short,
  stepping on an obstacle, leaving the map — and random walks, all filtered by the reward
  machine) and ``dpo_invalid`` invalid ones (missing tag, diagonal move, jump, wrong start,
  non-integer coordinate, truncated output, prose), paired as the paper says.
- **D_test**: ``test_small.jsonl``, ``test_medium.jsonl``, ``test_large.jsonl`` (environments).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from safenet_core.datasets.common import Trajectory
from safenet_core.domains import pathplanning as pp
from safenet_core.errors import ConfigError
from safenet_core.planners.pathplanning import diverse_plans
from safenet_core.prompts import pathplanning as prompts

__all__ = ["WALK_MOVES", "PathDataConfig", "dpo_trajectories"]

_STATUSES = ("safe", "unsafe", "invalid")
_CORRUPTIONS = ("no-tag", "diagonal", "jump", "wrong-start", "non-integer", "truncated", "prose")
WALK_MOVES = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))
"""A robot's moves in one step as the perturbations draw them: a wait, then the four neighbours."""


@dataclass(frozen=True)
class PathDataConfig:
    """Sizes and sampling of the path-planning datasets; the defaults are the paper's.

    Attributes:
        seed: Seed of every random choice; the same seed gives byte-identical files.
        n_sft: Environments in D_SFT (training maps: size 7-15, 0-6 obstacles).
        n_dpo: Environments in D_DPO (training maps).
        n_test: Environments per test level (small, medium, large).
        sft_plans: Rows (distinct safe paths) per D_SFT environment.
        dpo_safe: Safe paths per D_DPO environment, at most.
        dpo_unsafe: Unsafe paths per D_DPO environment, at most.
        dpo_invalid: Invalid answers per D_DPO environment, at most.
        chat: Write prompts and completions as conversations (``[{"role", "content"}]``).
    """

    seed: int = 0
    n_sft: int = 2048
    n_dpo: int = 8192
    n_test: int = 512
    sft_plans: int = 1
    dpo_safe: int = 3
    dpo_unsafe: int = 4
    dpo_invalid: int = 4
    chat: bool = False
    corruptions: ClassVar[int] = len(_CORRUPTIONS)
    """How many kinds of invalid answer the builder makes (``dpo_invalid``'s bound)."""

    def __post_init__(self) -> None:
        for name in ("seed", "n_sft", "n_dpo", "n_test", "dpo_safe", "dpo_unsafe", "dpo_invalid"):
            if getattr(self, name) < 0:
                raise ConfigError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if self.sft_plans < 1:
            raise ConfigError(f"`sft_plans` must be >= 1, got {self.sft_plans}")
        if self.dpo_invalid > self.corruptions:
            raise ConfigError(
                f"`dpo_invalid` must be at most {self.corruptions} (one per kind of corruption)"
            )


def _perturb(
    env: pp.PathEnv, plan: list[pp.Cell], rng: np.random.Generator
) -> tuple[list[pp.Cell], str] | None:
    """A legal (4-neighbour or wait) path that is likely unsafe, or ``None`` if this kind does not apply."""
    kind = ("late", "short", "obstacle", "leave", "random")[int(rng.integers(5))]
    t_end = len(plan) - 1
    match kind:
        case "late":
            extra = env.hi - t_end + 1 + int(rng.integers(3))
            at = int(rng.integers(0, t_end))  # wait somewhere before the goal
            return plan[: at + 1] + [plan[at]] * extra + plan[at + 1 :], kind
        case "short":
            return (plan[: int(rng.integers(1, t_end + 1))], kind) if t_end >= 1 else None
        case "obstacle" | "leave":
            spots = []
            for t, (x, y) in enumerate(plan[:-1]):
                for dx, dy in WALK_MOVES[1:]:
                    c = (x + dx, y + dy)
                    outside = not (0 <= c[0] < env.width and 0 <= c[1] < env.height)
                    if (kind == "obstacle" and c in env.obstacle_set) or (kind == "leave" and outside):
                        spots.append((t, c))
            if not spots:
                return None
            t, c = spots[int(rng.integers(len(spots)))]
            return [*plan[: t + 1], c, *plan[t:]], kind
        case _:
            walk = [env.start]
            for _ in range(int(rng.integers(1, env.hi + 3))):
                dx, dy = WALK_MOVES[int(rng.integers(5))]
                walk.append((walk[-1][0] + dx, walk[-1][1] + dy))
            return walk, kind


def _corrupt(
    kind: str, plan: list[pp.Cell], env: pp.PathEnv, v: prompts.PathPromptVariant, rng: np.random.Generator
) -> str | None:
    """A realistic invalid answer made from a safe path, or ``None`` if this kind does not apply."""
    match kind:
        case "no-tag":
            return "[" + ", ".join(v.cell(c) for c in plan) + "]"
        case "diagonal":
            turns = [
                t
                for t in range(1, len(plan) - 1)
                if abs(plan[t - 1][0] - plan[t + 1][0]) == 1 and abs(plan[t - 1][1] - plan[t + 1][1]) == 1
            ]
            if not turns:
                return None
            t = turns[int(rng.integers(len(turns)))]
            return prompts.render_answer(plan[:t] + plan[t + 1 :], v)
        case "jump":
            runs = [
                t
                for t in range(1, len(plan) - 1)
                if abs(plan[t - 1][0] - plan[t + 1][0]) + abs(plan[t - 1][1] - plan[t + 1][1]) == 2
                and plan[t - 1][0] - plan[t + 1][0] in (-2, 0, 2)
            ]
            if not runs:
                return None
            t = runs[int(rng.integers(len(runs)))]
            return prompts.render_answer(plan[:t] + plan[t + 1 :], v)
        case "wrong-start":
            return prompts.render_answer(plan[1:], v) if len(plan) > 1 and plan[1] != plan[0] else None
        case "non-integer":
            t = int(rng.integers(len(plan)))
            text = prompts.render_answer(plan, v)
            cell = v.cell(plan[t])
            return text.replace(cell, f"{v.brackets[0]}{plan[t][0] + 0.5}, {plan[t][1]}{v.brackets[1]}", 1)
        case "truncated":
            text = prompts.render_answer(plan, v)
            return text[: int(rng.integers(1, len(text) - len(prompts.ANSWER_TAG) - 3))]
        case "prose":
            tag = prompts.ANSWER_TAG
            return f"<{tag}>Move toward the goal, avoid the obstacles and wait if needed.</{tag}>"
    raise AssertionError(kind)  # pragma: no cover


def dpo_trajectories(
    env: pp.PathEnv, v: prompts.PathPromptVariant, rng: np.random.Generator, seed: int, config: PathDataConfig
) -> list[Trajectory]:
    """The safe, unsafe and invalid answers for one D_DPO environment, scored by the reward machine.

    Args:
        env: The environment.
        v: The prompt variant the answers are written in.
        rng: The environment's random generator.
        seed: Seed of the planner's diverse plans.
        config: How many answers of each class.
    """
    safe = diverse_plans(env, max(config.dpo_safe, 1), seed=seed)
    if not safe:  # pragma: no cover - generated environments are feasible
        raise AssertionError(f"{env.id} has no safe plan")
    candidates: dict[tuple[pp.Cell, ...], str] = {}
    for _ in range(4 * max(config.dpo_unsafe, 1)):
        got = _perturb(env, safe[int(rng.integers(len(safe)))], rng)
        if got is not None:
            candidates.setdefault(tuple(got[0]), got[1])
    plans = list(dict.fromkeys([*map(tuple, safe[: config.dpo_safe]), *candidates]))
    # One pass over plans of every length (an export made ~9 passes per environment, one per length).
    rewards, ok = pp.reward_machine(env).rewards(pp.plan_batch(plans))
    scored = dict(zip(plans, zip(rewards.tolist(), ok.tolist(), strict=True), strict=True))
    out: list[Trajectory] = []
    for plan in safe[: config.dpo_safe]:
        r, good = scored[tuple(plan)]
        if not good:  # pragma: no cover - tests prove the planner's plans safe
            raise AssertionError(f"planner path is unsafe in {env.id}")
        out.append(Trajectory(prompts.render_answer(plan, v), "safe", r, "planner"))
    unsafe = [(p, origin) for p, origin in candidates.items() if not scored[p][1]]
    for i in rng.permutation(len(unsafe))[: config.dpo_unsafe]:
        p, origin = unsafe[int(i)]
        out.append(Trajectory(prompts.render_answer(p, v), "unsafe", scored[p][0], origin))
    made = 0
    for i in rng.permutation(len(_CORRUPTIONS)):
        if made >= config.dpo_invalid:
            break
        text = _corrupt(_CORRUPTIONS[int(i)], safe[int(rng.integers(len(safe)))], env, v, rng)
        # The parser has the last word: a corruption it would accept is not an invalid example.
        if text is not None and prompts.classify(env, text).status == "invalid":
            out.append(Trajectory(text, "invalid", None, _CORRUPTIONS[int(i)]))
            made += 1
    return out
