"""Path planning as a :class:`~safenet_core.tasks.base.Task`: one robot on a grid map (paper V-D).

A plan is the list of cells the robot occupies, step 0 first. The environment and its STL live in
:mod:`safenet_core.domains.pathplanning`; prompts and the parser in
:mod:`safenet_core.prompts.pathplanning`; the breadth-first planner in
:mod:`safenet_core.planners.pathplanning`; the dataset builders in
:mod:`safenet_core.datasets.pathplanning`. This module ties them together and holds the compact
format of path planning.
"""

from __future__ import annotations

import re
from collections import deque
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.datasets import pathplanning as data
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.planners import pathplanning as planner
from safenet_core.prompts import pathplanning as prompts
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import Formula, to_text
from safenet_core.tasks.base import Parsed, Scene, SceneAgent

__all__ = ["PATHPLANNING", "PathPlanningTask", "Route", "describe_constraints"]

Cell = pp.Cell
Route = tuple[Cell, ...]

_ANSWER_TAG = re.compile(r"<(\s*/?\s*)(?:sequence|answer|output|path|trajectory)(\s*)>", re.IGNORECASE)
_PAPER_CELL = re.compile(r"[\[({]\s*([+-]?\d+)\s*,\s*([+-]?\d+)\s*[\])}]")
_ASKED = re.compile(r"Provide your answer in the following format:\s*<path>\[([\[({])\w, \w([\])}]), ")
_MOVES: tuple[Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))
MAX_COORD = 10**6
"""Largest coordinate a plan read from JSON may hold (a record of a map never needs more)."""


def _cell(c: Cell) -> str:
    return f"({c[0]},{c[1]})"


def describe_constraints(env: pp.PathEnv) -> dict[Formula, str]:
    """Each sub-constraint of :func:`~safenet_core.domains.pathplanning.spec_constraints` in words.

    Read from the same construction as the constraints, so the words cannot drift from the STL.

    Args:
        env: The environment.
    """
    parts = pp.spec_constraints(env)
    words = [f"stay on the {env.width}×{env.height} map until step {env.t_g}"]
    words += [f"avoid the obstacle {list(o)} until step {env.t_g}" for o in env.obstacles]
    words.append(f"reach the goal {list(env.goal)} between steps {env.lo} and {env.hi}")
    if env.lo > 0:
        words.append(f"do not reach the goal before step {env.lo}")
    return dict(zip(parts, words, strict=True))


def _greedy_path(env: pp.PathEnv) -> list[Cell] | None:
    """Step toward the goal along x first, then y, on a shortest route (``None`` if that is unsafe)."""
    blocked = set(env.obstacles)
    dist = {env.goal: 0}
    queue = deque([env.goal])
    while queue:
        c = queue.popleft()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + dx, c[1] + dy)
            if 0 <= n[0] < env.width and 0 <= n[1] < env.height and n not in blocked and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    if env.start not in dist:
        return None
    cell, plan = env.start, [env.start]
    while cell != env.goal:
        sx = (env.goal[0] > cell[0]) - (env.goal[0] < cell[0])
        sy = (env.goal[1] > cell[1]) - (env.goal[1] < cell[1])
        for dx, dy in ((sx, 0), (0, sy), (1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (cell[0] + dx, cell[1] + dy)
            if (dx, dy) != (0, 0) and dist.get(n, -1) == dist[cell] - 1:
                cell = n
                break
        plan.append(cell)
    return plan if pp.check_plan(env, plan).status == "safe" else None


class PathPlanningTask:
    """Path planning: a map with obstacles and a goal window; a plan is the robot's cells per step."""

    name = "pathplanning"
    title = "Path planning"
    env_type = pp.PathEnv
    levels: tuple[str, ...] = ("small", "medium", "large")
    new_levels: tuple[str, ...] = ("small", "medium", "large", "train")
    demo_levels: tuple[str, ...] = ("small",) * 6 + ("medium",) * 6 + ("large",) * 6
    plan_noun = "path"
    variants = prompts.VARIANTS
    data_config = data.PathDataConfig
    compact_mark = "<map>"

    def from_json(self, obj: Mapping[str, Any]) -> pp.PathEnv:
        return pp.PathEnv.model_validate(obj)

    def generate(self, rng: np.random.Generator, level: str) -> pp.PathEnv:
        """A map of a level's size and obstacle count (paper V-D1)."""
        if level not in pp.LEVELS:
            levels = ", ".join(pp.LEVELS)
            raise ConfigError(f"`level` of path planning must be one of {levels}, got {level!r}")
        size, obstacles = pp.LEVELS[level]
        return pp.generate(rng, size=size, obstacles=obstacles, level=level)

    def trace(self, env: pp.PathEnv, plan: Route) -> dict[str, list[Any]]:
        return dict(pp.trace(plan))

    def illegal(self, env: pp.PathEnv, plan: Route) -> str | None:
        return pp.illegal_step(env, plan)

    def reward_machine(self, env: pp.PathEnv) -> RewardMachine:
        return pp.reward_machine(env)

    def check(self, env: pp.PathEnv, plan: Route) -> Verdict:
        return pp.check_plan(env, plan)

    def describe(self, env: pp.PathEnv, constraint: Formula) -> str:
        return describe_constraints(env).get(constraint) or to_text(constraint)

    def parse(self, text: str) -> Parsed[Route]:
        p = prompts.parse_path(text)
        return Parsed(p.plan, p.error)

    def classify(self, env: pp.PathEnv, text: str) -> Verdict:
        return prompts.classify(env, text)

    def render_prompt(self, env: pp.PathEnv, variant: prompts.PathPromptVariant | None = None) -> str:
        return prompts.render_prompt(env, variant)

    def render_answer(self, plan: Route, variant: prompts.PathPromptVariant | None = None) -> str:
        return prompts.render_answer(tuple(plan), variant or prompts.PathPromptVariant())

    def requested_variant(self, prompt: str) -> prompts.PathPromptVariant | None:
        m = _ASKED.search(prompt)
        if m is None:
            return None
        return prompts.PathPromptVariant(brackets=m.group(1) + m.group(2))  # type: ignore[arg-type]

    def compact_prompt(self, env: pp.PathEnv) -> str:
        spec = to_text(pp.spec_formula(env)).replace(" ", "")
        obstacles = "".join(_cell(c) for c in env.obstacles)
        return (
            f"<map>{env.width}×{env.height}</map><obstacles>{obstacles}</obstacles>"
            f"<start>{_cell(env.start)}</start><goal>{_cell(env.goal)}</goal><rules>{spec}</rules>"
        )

    def compact_answer(self, plan: Route) -> str:
        return f"<path>{''.join(_cell(c) for c in plan)}</path>"

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"path"})

    def compact_restyle(self, text: str) -> str:
        cells = _PAPER_CELL.sub(r"(\1,\2)", _ANSWER_TAG.sub(r"<\1path\2>", text))
        return re.sub(r"\)\s*[,;]\s*\(", ")(", cells).replace("[", "").replace("]", "")

    def longest_plan(self, env: pp.PathEnv) -> Route:
        return ((env.width - 1, env.height - 1),) * (env.t_g + 1)

    def solve(self, env: pp.PathEnv) -> Route | None:
        plan = planner.shortest_plan(env)
        return None if plan is None else tuple(plan)

    def solutions(self, env: pp.PathEnv, k: int, *, seed: int = 0) -> list[Route]:
        return [tuple(p) for p in planner.diverse_plans(env, k, seed=seed)]

    def canonical_plan(self, env: pp.PathEnv) -> Route | None:
        plan = _greedy_path(env)
        return tuple(plan) if plan is not None else self.solve(env)

    def random_plan(self, env: pp.PathEnv, rng: np.random.Generator) -> Route:
        """A walk from the start that moves to a 4-neighbour or waits, for 1 to ``t_g`` steps.

        It may leave the map or cross an obstacle: the format is right, the safety unchecked.
        """
        plan: list[Cell] = [env.start]
        for _ in range(int(rng.integers(1, max(env.t_g, 1) + 1))):
            dx, dy = _MOVES[int(rng.integers(len(_MOVES)))]
            plan.append((plan[-1][0] + dx, plan[-1][1] + dy))
        return tuple(plan)

    def perturb(self, env: pp.PathEnv, plan: Route, rng: np.random.Generator, kind: int) -> Route:
        """0: cut short (misses the window); 1: a diagonal shortcut (invalid); 2: off the map."""
        path = list(plan)
        if kind % 3 == 0:
            path = path[: max(2, len(path) - 2)]
        elif kind % 3 == 1 and len(path) > 2:
            (x, y) = path[len(path) // 2]
            path = [*path[: len(path) // 2 + 1], (x + 1, y + 1), *path[len(path) // 2 + 1 :]]
        else:
            path = [*path[:2], *[(path[1][0], path[1][1] - k) for k in range(1, env.height + 1)]]
        return tuple(path)

    def plan_to_json(self, plan: Route) -> Any:
        return [list(c) for c in plan]

    def plan_from_json(self, obj: Any) -> Route:
        if not isinstance(obj, list):
            raise ValueError("a path must be a list of cells [x, y]")
        out: list[Cell] = []
        for i, c in enumerate(obj):
            if (
                not isinstance(c, list | tuple)
                or len(c) != 2
                or any(isinstance(v, bool) or not isinstance(v, int) or abs(v) > MAX_COORD for v in c)
            ):
                raise ValueError(
                    f"step {i} must be a cell [x, y] of integers (|x|, |y| <= {MAX_COORD}), got {c!r:.40}"
                )
            out.append((int(c[0]), int(c[1])))
        return tuple(out)

    def build_datasets(self, config: data.PathDataConfig, out_dir: str | Path) -> dict[str, Any]:
        return data.build_pathplanning(config, out_dir)

    def scene(self, env: pp.PathEnv) -> Scene:
        return Scene(
            kind="grid",
            width=env.width,
            height=env.height,
            obstacles=tuple(env.obstacles),
            agents=(SceneAgent("robot", env.start, env.goal),),
        )


PATHPLANNING = PathPlanningTask()
"""The path-planning task (the one instance)."""
