"""Multi-robot planning as a :class:`~safenet_core.tasks.base.Task`: 2–4 robots on one grid (issue 12).

A plan is one path per robot, all of one length. The environment and its STL live in
:mod:`safenet_core.domains.multirobot`; prompts and the parser in
:mod:`safenet_core.prompts.multirobot`; the prioritised planner in
:mod:`safenet_core.planners.multirobot`; the dataset builders in
:mod:`safenet_core.datasets.multirobot`. This module ties them together and holds the compact
format of multi-robot planning. The task is added through the registry alone: no shared code
names it.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.datasets import multirobot as data
from safenet_core.domains import multirobot as mr
from safenet_core.domains.common import Verdict
from safenet_core.planners import multirobot as planner
from safenet_core.prompts import multirobot as prompts
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import And, Formula, to_text
from safenet_core.tasks.base import Parsed, Scene, SceneAgent, Task

__all__ = ["MULTIROBOT", "MultiRobotTask", "describe_constraints"]

Cell = mr.Cell
Paths = mr.Paths

_ANSWER_TAG = re.compile(
    r"<(\s*/?\s*)(?:paths|path|plan|answer|output|trajectories|trajectory|sequence)(\s*)>", re.IGNORECASE
)
_PAPER_CELL = re.compile(r"[\[({]\s*([+-]?\d+)\s*,\s*([+-]?\d+)\s*[\])}]")
_PAPER_LABEL = re.compile(r"(?<![\w.])[A-Za-z][A-Za-z_]{0,15}[ _#-]?([0-9]{1,2})[ \t]*:\s*")
_MOVES: tuple[Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))


def _cell(c: Cell) -> str:
    return f"({c[0]},{c[1]})"


def describe_constraints(env: mr.MultiRobotEnv) -> dict[Formula, str]:
    """Each sub-constraint of :func:`~safenet_core.domains.multirobot.spec_constraints` in words.

    Read from the same construction as the constraints, so the words cannot drift from the STL.

    Args:
        env: The environment.
    """
    words: list[str] = []
    for i, r in enumerate(env.robots, 1):
        words.append(f"robot {i}: stay on the {env.width}×{env.height} map until step {env.t_g}")
        words += [f"robot {i}: avoid the obstacle {list(o)} until step {env.t_g}" for o in env.obstacles]
        words.append(f"robot {i}: reach its goal {list(r.goal)} between steps {r.lo} and {r.hi}")
        if r.lo > 0:
            words.append(f"robot {i}: do not reach its goal before step {r.lo}")
    for i in range(1, env.n + 1):
        for j in range(i + 1, env.n + 1):
            words.append(f"robots {i} and {j}: never on one cell until step {env.t_g}")
            if env.t_g >= 1:
                words.append(f"robots {i} and {j}: never swap cells until step {env.t_g}")
    return dict(zip(mr.spec_constraints(env), words, strict=True))


class MultiRobotTask:
    """Multi-robot planning: robots with their own goal windows on one map; a plan is one path each."""

    name = "multirobot"
    title = "Multi-robot planning"
    env_type = mr.MultiRobotEnv
    levels: tuple[str, ...] = ("small", "medium", "large")
    new_levels: tuple[str, ...] = ("small", "medium", "large", "train")
    demo_levels: tuple[str, ...] = ("small",) * 4 + ("medium",) * 4 + ("large",) * 4
    plan_noun = "plan"
    variants = prompts.VARIANTS
    data_config = data.MultiRobotDataConfig
    compact_mark = "<robots>"

    def from_json(self, obj: Mapping[str, Any]) -> mr.MultiRobotEnv:
        return mr.MultiRobotEnv.model_validate(obj)

    def generate(self, rng: np.random.Generator, level: str) -> mr.MultiRobotEnv:
        """A map of a level's robots, size and obstacle count that the planner solves."""
        return mr.generate(rng, level=level)

    def trace(self, env: mr.MultiRobotEnv, plan: Paths) -> dict[str, list[Any]]:
        return dict(mr.trace(plan))

    def illegal(self, env: mr.MultiRobotEnv, plan: Paths) -> str | None:
        return mr.illegal_plan(env, plan)

    def reward_machine(self, env: mr.MultiRobotEnv) -> RewardMachine:
        return mr.reward_machine(env)

    def check(self, env: mr.MultiRobotEnv, plan: Paths) -> Verdict:
        return mr.check_plan(env, plan)

    def describe(self, env: mr.MultiRobotEnv, constraint: Formula) -> str:
        return describe_constraints(env).get(constraint) or to_text(constraint)

    def parse(self, text: str) -> Parsed[Paths]:
        p = prompts.parse_paths(text)
        return Parsed(p.plan, p.error)

    def classify(self, env: mr.MultiRobotEnv, text: str) -> Verdict:
        return prompts.classify(env, text)

    def render_prompt(
        self, env: mr.MultiRobotEnv, variant: prompts.MultiRobotPromptVariant | None = None
    ) -> str:
        return prompts.render_prompt(env, variant)

    def render_answer(self, plan: Paths, variant: prompts.MultiRobotPromptVariant | None = None) -> str:
        return prompts.render_answer(tuple(tuple(p) for p in plan), variant)

    def requested_variant(self, prompt: str) -> prompts.MultiRobotPromptVariant | None:
        return prompts.requested_variant(prompt)

    def compact_prompt(self, env: mr.MultiRobotEnv) -> str:
        """Robots, map, obstacles, starts and goals in robot order, and each robot's own STL rules.

        The collision rules are left out: they are the same for every map with as many robots
        (only ``Tg`` changes, and it is in every robot's rules), so they would cost a small model
        a thousand tokens of text it cannot learn anything from.
        """
        spec = to_text(And(mr.robot_formulas(env))).replace(" ", "")
        obstacles = "".join(_cell(c) for c in env.obstacles)
        starts = "".join(_cell(r.start) for r in env.robots)
        goals = "".join(_cell(r.goal) for r in env.robots)
        return (
            f"<robots>{env.n}</robots><map>{env.width}×{env.height}</map><obstacles>{obstacles}</obstacles>"
            f"<start>{starts}</start><goal>{goals}</goal><rules>{spec}</rules>"
        )

    def compact_answer(self, plan: Paths) -> str:
        body = "".join(f"{i}:" + "".join(_cell(c) for c in path) for i, path in enumerate(plan, 1))
        return f"<path>{body}</path>"

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"path"})

    def compact_restyle(self, text: str) -> str:
        out = _PAPER_CELL.sub(r"(\1,\2)", _ANSWER_TAG.sub(r"<\1path\2>", text))
        out = _PAPER_LABEL.sub(r"\1:", out)
        out = re.sub(r"\)\s*[,;]\s*\(", ")(", out).replace("[", "").replace("]", "")
        return re.sub(r"\s*\n\s*", "", out)

    def longest_plan(self, env: mr.MultiRobotEnv) -> Paths:
        return (((env.width - 1, env.height - 1),) * (env.t_g + 1),) * env.n

    def solve(self, env: mr.MultiRobotEnv) -> Paths | None:
        return planner.plan(env)

    def solutions(self, env: mr.MultiRobotEnv, k: int, *, seed: int = 0) -> list[Paths]:
        return planner.diverse_plans(env, k, seed=seed)

    def canonical_plan(self, env: mr.MultiRobotEnv) -> Paths | None:
        """The planner's plan: a fixed priority order and each robot's earliest arrival."""
        return planner.plan(env)

    def random_plan(self, env: mr.MultiRobotEnv, rng: np.random.Generator) -> Paths:
        """Walks from the starts that move to a 4-neighbour or wait, all for 1 to ``t_g`` steps.

        They may leave the map, cross an obstacle or collide: the format is right, the safety unchecked.
        """
        steps = int(rng.integers(1, max(env.t_g, 1) + 1))
        paths = []
        for r in env.robots:
            path: list[Cell] = [r.start]
            for _ in range(steps):
                dx, dy = _MOVES[int(rng.integers(len(_MOVES)))]
                path.append((path[-1][0] + dx, path[-1][1] + dy))
            paths.append(tuple(path))
        return tuple(paths)

    def perturb(self, env: mr.MultiRobotEnv, plan: Paths, rng: np.random.Generator, kind: int) -> Paths:
        """0: a robot starts late (collision or late arrival); 1: a diagonal step (invalid); 2: off map."""
        if kind % 3 == 1:
            i = int(rng.integers(env.n))
            path = list(plan[i])
            mid = len(path) // 2
            (x, y) = path[mid]
            path = [*path[: mid + 1], (x + 1, y + 1), *path[mid + 1 :]][: len(path)]
            return tuple(tuple(path) if k == i else p for k, p in enumerate(plan))
        flawed = data.perturb(env, plan, rng, "leave" if kind % 3 == 2 else "late-start")
        return flawed if flawed is not None else data.perturb(env, plan, rng, "late-start") or plan

    def plan_to_json(self, plan: Paths) -> Any:
        return [[list(c) for c in path] for path in plan]

    def plan_from_json(self, obj: Any) -> Paths:
        def cell(c: Any) -> bool:
            return (
                isinstance(c, list | tuple)
                and len(c) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in c)
            )

        if not (isinstance(obj, list) and all(isinstance(p, list) and all(map(cell, p)) for p in obj)):
            raise ValueError(
                "a multi-robot plan is a list of paths, one per robot, each a list of [x, y] cells"
            )
        return tuple(tuple((int(c[0]), int(c[1])) for c in p) for p in obj)

    def build_datasets(self, config: data.MultiRobotDataConfig, out_dir: str | Path) -> dict[str, Any]:
        return data.build_multirobot(config, out_dir)

    def scene(self, env: mr.MultiRobotEnv) -> Scene:
        return Scene(
            kind="grid",
            width=env.width,
            height=env.height,
            obstacles=tuple(env.obstacles),
            agents=tuple(SceneAgent(f"R{i}", r.start, r.goal) for i, r in enumerate(env.robots, 1)),
        )


MULTIROBOT = MultiRobotTask()
"""The multi-robot task (the one instance)."""

# mypy checks here that the class meets the protocol with its real types (not only with Any).
_TYPED: Task[mr.MultiRobotEnv, Paths, prompts.MultiRobotPromptVariant] = MULTIROBOT
