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
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from safenet_core.datasets import pathplanning as data
from safenet_core.datasets.common import Trajectory
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import Verdict, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.planners import pathplanning as planner
from safenet_core.prompts import pathplanning as prompts
from safenet_core.prompts.tags import AnswerPieces
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import And, CmpOp, Compare, Const, Eventually, Formula, Var, to_text
from safenet_core.stl.formula import conjuncts
from safenet_core.tasks.base import END, Parsed, PlanEnd, Scene, SceneAgent, Task, TaskBase, ranked_by_reward
from safenet_core.tasks.entries import ConstraintView, LiveCheck, first_failure, where_decided

__all__ = [
    "MAX_COORD",
    "MOVES",
    "PAPER_CELL",
    "PATHPLANNING",
    "PathPlanningTask",
    "Route",
    "cell_text",
    "describe_constraints",
]

Cell = pp.Cell
Route = tuple[Cell, ...]

_ANSWER_TAG = re.compile(r"<(\s*/?\s*)(?:sequence|answer|output|path|trajectory)(\s*)>", re.IGNORECASE)
PAPER_CELL = re.compile(r"[\[({]\s*([+-]?\d+)\s*,\s*([+-]?\d+)\s*[\])}]")
"""A cell as a paper prompt's answer may write it (any brackets), read as its two integers."""
_ASKED = re.compile(r"Provide your answer in the following format:\s*<path>\[([\[({])\w, \w([\])}]), ")
MOVES: tuple[Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))
"""A robot's moves in one step: the four neighbours, then a wait."""
# Backward layers hold one byte per (t, x, y), as the planner's forward ones (same bound).
_MAX_LAYER_CELLS = (pp.MAX_HORIZON + 1) * pp.MAX_SIDE * pp.MAX_SIDE
MAX_COORD = 10**6
"""Largest coordinate a plan read from JSON may hold (a record of a map never needs more)."""


def _at(cell: Cell) -> Formula:
    """``x = a ∧ y = b``: the robot is on a cell (as the specification writes it)."""
    return And((Compare(CmpOp.EQ, Var("x"), Const(cell[0])), Compare(CmpOp.EQ, Var("y"), Const(cell[1]))))


def _step_cell(s: Any) -> Cell:
    """One step of a trajectory read as a cell (a block label is refused)."""
    if isinstance(s, str):
        raise ConfigError(f"expected a cell, got the block {s!r}")
    return (int(s[0]), int(s[1]))


def cell_text(c: Cell) -> str:
    """A cell as the compact format writes it: ``(x,y)``."""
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


def _moves_legal(env: pp.PathEnv, prefix: Sequence[Any]) -> frozenset[Cell | PlanEnd]:
    """Constrained decoding's choices: the start cell first; then a 4-neighbour of the last cell or
    a wait, with non-negative coordinates, or :data:`END`; only :data:`END` after ``t_g`` steps."""
    if not prefix:
        return frozenset({(int(env.start[0]), int(env.start[1]))})
    if len(prefix) >= env.t_g + 1:
        return frozenset({END})
    x, y = int(prefix[-1][0]), int(prefix[-1][1])
    steps = ((x + dx, y + dy) for dx, dy in MOVES)
    return frozenset({END, *(c for c in steps if min(c) >= 0)})


def _legal(env: pp.PathEnv, cell: Cell, t: int) -> bool:
    """Whether being on ``cell`` at step ``t`` breaks no rule that has no later remedy: on the map,
    off every obstacle, and not on the goal before ``lo``."""
    x, y = cell
    inside = 0 <= x < env.width and 0 <= y < env.height and cell not in env.obstacle_set
    return inside and not (t < env.lo and cell == env.goal)


@lru_cache(maxsize=64)  # at most 17 MB each (the largest map that loads), usually a few kB
def _goal_layers(env: pp.PathEnv) -> np.ndarray:
    """Boolean array (hi+1, W, H): from cell (x, y) at step t, the goal can still be reached inside
    ``[lo, hi]`` without leaving the map, touching an obstacle or arriving before ``lo``.

    The backward twin of :func:`~safenet_core.planners.pathplanning.reachable_layers`: layer
    ``hi`` is the goal alone; layer t is layer t+1 shrunk by one 4-neighbour step or a wait, plus
    the goal while ``t >= lo``, minus whatever is illegal at t.

    Raises:
        ConfigError: The layers would exceed the memory bound (an unvalidated environment).
    """
    if (env.hi + 1) * env.width * env.height > _MAX_LAYER_CELLS:
        raise ConfigError(
            f"environment {env.id}: a {env.width}×{env.height} map over {env.hi + 1} steps is larger than "
            f"the shield's bound of {_MAX_LAYER_CELLS:,} cells (t_g is at most {pp.MAX_HORIZON})"
        )
    free = np.ones((env.width, env.height), dtype=bool)
    for ox, oy in env.obstacles:
        free[ox, oy] = False
    gx, gy = env.goal
    layers = np.zeros((env.hi + 1, env.width, env.height), dtype=bool)
    for t in range(env.hi, -1, -1):
        cur = np.zeros_like(free)
        if t < env.hi:
            nxt = layers[t + 1]
            cur |= nxt
            cur[1:, :] |= nxt[:-1, :]
            cur[:-1, :] |= nxt[1:, :]
            cur[:, 1:] |= nxt[:, :-1]
            cur[:, :-1] |= nxt[:, 1:]
        if t >= env.lo:
            cur[gx, gy] = True
        cur &= free
        if t < env.lo:
            cur[gx, gy] = False
        layers[t] = cur
    return layers


def _route_next(
    env: pp.PathEnv, prefix: Sequence[Any], among: Iterable[Any] | None = None
) -> frozenset[Cell | PlanEnd]:
    """The runtime shield's choices after a path prefix (cells of steps 0..t).

    Before the goal is reached inside its window: the next cells (a 4-neighbour or a wait) from
    which :func:`_goal_layers` still reaches it in time. After: every legal next cell, and
    :data:`END` (the path so far is safe). No step is offered past ``t_g`` (where answers end).
    ``among`` only filters the answer: every question here is a table look-up.
    """
    out = _route_choices(env, prefix)
    return out if among is None else out & frozenset(among)


def _route_choices(env: pp.PathEnv, prefix: Sequence[Any]) -> frozenset[Cell | PlanEnd]:
    cells = [(int(c[0]), int(c[1])) for c in prefix]
    layers = _goal_layers(env)
    start = (int(env.start[0]), int(env.start[1]))
    if not cells:
        return frozenset({start}) if layers[0, start[0], start[1]] else frozenset()
    if pp.illegal_step(env, cells) is not None:
        return frozenset()
    hit = False
    for t, cell in enumerate(cells[: env.t_g + 1]):
        if not _legal(env, cell, t):
            return frozenset()
        hit |= cell == env.goal and env.lo <= t <= env.hi
    t = len(cells) - 1
    x, y = cells[-1]
    if not hit and (t > env.hi or not layers[t, x, y]):
        return frozenset()
    out: set[Cell | PlanEnd] = {END} if hit else set()
    if t + 1 <= env.t_g:
        for dx, dy in MOVES:
            n = (x + dx, y + dy)
            if _legal(env, n, t + 1) and (hit or (t + 1 <= env.hi and layers[t + 1, n[0], n[1]])):
                out.add(n)
    return frozenset(out)


class PathPlanningTask(TaskBase[pp.PathEnv, Route, prompts.PathPromptVariant]):
    """Path planning: a map with obstacles and a goal window; a plan is the robot's cells per step."""

    name = "pathplanning"
    title = "Path planning"
    env_type = pp.PathEnv
    levels: tuple[str, ...] = ("small", "medium", "large")
    new_levels: tuple[str, ...] = ("small", "medium", "large", "train")
    demo_levels: tuple[str, ...] = ("small",) * 6 + ("medium",) * 6 + ("large",) * 6
    plan_noun = "path"
    variants = prompts.VARIANTS
    variant_type = prompts.PathPromptVariant
    data_config = data.PathDataConfig
    compact_mark = "<map>"
    # "size" is no tag of today's prompts; it stays so the task tokenizer keeps its ids.
    prompt_tags: tuple[str, ...] = (
        "map",
        "goal",
        "obstacles",
        "rules",
        "notation",
        "example",
        "path",
        "sequence",
        "answer",
        "output",
        "trajectory",
        "starting_point",
        "kickoff_point",
        "onset",
        "base",
        "birthplace",
        "size",
        "start",
    )
    legal_next = staticmethod(_moves_legal)
    safe_next = staticmethod(_route_next)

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

    def describe(self, env: pp.PathEnv, constraint: Formula) -> str:
        return describe_constraints(env).get(constraint) or to_text(constraint)

    def parse(self, text: str) -> Parsed[Route]:
        p = prompts.parse_path(text)
        return Parsed(p.plan, p.error)

    def render_prompt(self, env: pp.PathEnv, variant: prompts.PathPromptVariant | None = None) -> str:
        return prompts.render_prompt(env, variant)

    def render_answer(self, plan: Route, variant: prompts.PathPromptVariant | None = None) -> str:
        return prompts.render_answer(tuple(plan), variant or prompts.PathPromptVariant())

    def answer_pieces(
        self, plan: Route, variant: prompts.PathPromptVariant | None = None, *, compact: bool = False
    ) -> AnswerPieces:
        if compact:
            return AnswerPieces("<path>", tuple(cell_text(c) for c in plan), "</path>")
        return prompts.answer_pieces(tuple(plan), variant or prompts.PathPromptVariant())

    def requested_variant(self, prompt: str) -> prompts.PathPromptVariant | None:
        m = _ASKED.search(prompt)
        if m is None:
            return None
        return prompts.PathPromptVariant(brackets=m.group(1) + m.group(2))  # type: ignore[arg-type]

    def compact_prompt(self, env: pp.PathEnv) -> str:
        spec = to_text(pp.spec_formula(env)).replace(" ", "")
        obstacles = "".join(cell_text(c) for c in env.obstacles)
        return (
            f"<map>{env.width}×{env.height}</map><obstacles>{obstacles}</obstacles>"
            f"<start>{cell_text(env.start)}</start><goal>{cell_text(env.goal)}</goal><rules>{spec}</rules>"
        )

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"path"})

    def compact_restyle(self, text: str) -> str:
        cells = PAPER_CELL.sub(r"(\1,\2)", _ANSWER_TAG.sub(r"<\1path\2>", text))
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
            dx, dy = MOVES[int(rng.integers(len(MOVES)))]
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

    def plan_from_json(self, obj: Any) -> Route:
        if not isinstance(obj, list):
            raise ValueError("a path must be a list of cells [x, y]")
        out: list[Cell] = []
        for i, c in enumerate(obj):
            if type(c) is list and len(c) == 2:  # the common case, decided as below but faster
                x, y = c
                if type(x) is int and type(y) is int and abs(x) <= MAX_COORD and abs(y) <= MAX_COORD:
                    out.append((x, y))
                    continue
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

    def dpo_negatives(
        self,
        env: pp.PathEnv,
        plan: Route,
        variant: prompts.PathPromptVariant,
        rng: np.random.Generator,
        seed: int,
    ) -> list[Trajectory]:
        """The builder's answers for the environment (its safe plans come from the planner)."""
        return ranked_by_reward(data.dpo_trajectories(env, variant, rng, seed, data.PathDataConfig()))

    def dpo_answers(
        self,
        env: pp.PathEnv,
        variant: prompts.PathPromptVariant,
        rng: np.random.Generator,
        seed: int,
        config: data.PathDataConfig,
    ) -> list[Trajectory]:
        return data.dpo_trajectories(env, variant, rng, seed, config)

    def scene(self, env: pp.PathEnv) -> Scene:
        return Scene(
            kind="grid",
            width=env.width,
            height=env.height,
            obstacles=tuple(env.obstacles),
            agents=(SceneAgent("robot", env.start, env.goal),),
        )

    # ------------------------------------------------------------------ annotation (the workbench)

    typed_layout = "map"
    typed_example: tuple[str, str] = ("S..\n.#.\n..G", "F[0,10](x = 2 ∧ y = 0) ∧ G[0,10] ¬(x = 1 ∧ y = 1)")
    typed_type = pp.TypedPathEnv

    def typed_env(self, layout: str, formula_text: str) -> pp.TypedPathEnv:
        """A map drawn in text (:func:`~safenet_core.domains.pathplanning.parse_ascii_map`) and a
        formula over ``x`` and ``y`` (:func:`~safenet_core.domains.pathplanning.typed_env`). The
        drawn map is part of the specification: the map's own rules (stay on it, avoid every
        ``#``, reach ``G``) are conjoined, so what is drawn is what is checked.

        Raises:
            ConfigError: A bad map, an unreachable goal, or a formula reading other signals.
            ParseError: The formula does not parse.
        """
        return pp.typed_env(layout, formula_text)

    def goal_window(self, env: pp.PathEnv) -> tuple[int, int] | None:
        """The goal's window; a typed map's: the window of the typed formula's goal rule, if any."""
        if not isinstance(env, pp.TypedPathEnv):
            return (env.lo, env.hi)
        goal = _at(env.goal)
        for c in conjuncts(env.formula):
            if isinstance(c, Eventually) and c.arg == goal:
                hi = c.interval.hi
                return (c.interval.lo, hi if hi is not None else pp.MAX_TG)
        return None

    def verdict(self, env: pp.PathEnv, steps: Sequence[Any]) -> Verdict:
        plan = [_step_cell(s) for s in steps]
        return pp.check_plan(env, plan)  # a typed map's machine scores its own formula

    def statuses(self, env: pp.PathEnv, trajectories: Sequence[Sequence[Any]]) -> list[str]:
        out = ["invalid"] * len(trajectories)
        scored: list[tuple[int, list[pp.Cell]]] = []
        for i, steps in enumerate(trajectories):
            try:
                plan = [_step_cell(x) for x in steps]
            except (ConfigError, TypeError, ValueError):
                continue
            if pp.illegal_step(env, plan) is not None:
                continue
            if not self.complete(env, plan):
                out[i] = "incomplete"
                continue
            scored.append((i, plan))
        if scored:  # one reward-machine pass over plans of every length
            _, ok = pp.reward_machine(env).rewards(pp.plan_batch([plan for _, plan in scored]))
            for (i, _), safe in zip(scored, ok.tolist(), strict=True):
                out[i] = "safe" if safe else "unsafe"
        return out

    def complete(self, env: pp.PathEnv, steps: Sequence[Any]) -> bool:
        return (bool(steps) and _step_cell(steps[-1]) == tuple(env.goal)) or len(steps) > env.t_g

    def max_steps(self, env: pp.PathEnv) -> int:
        window = self.goal_window(env) or (0, 0)
        return max(env.t_g, window[1], 1) + 10

    def live_check(self, env: pp.PathEnv, steps: Sequence[Any]) -> LiveCheck:
        plan = [_step_cell(s) for s in steps]
        why = pp.illegal_step(env, plan)
        complete = why is None and self.complete(env, plan)
        machine = pp.reward_machine(env)
        words = describe_constraints(env)
        cells = {f: (o,) for o, f in zip(env.obstacles, pp.spec_constraints(env)[1:], strict=False)}
        views = []
        verdict = Verdict(status="invalid", reason=why)
        if plan and why is None:
            result = machine.score(pp.trace(plan))
            verdict = verdict_of(result)  # the core's check_plan on the same trace, scored once
            # A complete plan is scored as it stands; else it may grow up to the editor's limit.
            states = pp.path_states(machine, plan, final=complete, max_len=self.max_steps(env) + 1)
            for i, (c, state) in enumerate(zip(result.constraints, states, strict=True)):
                f = machine.constraints[i]
                where = where_decided(c, state, f)
                text = words.get(f) or to_text(f)
                views.append(
                    ConstraintView(
                        i,
                        text,
                        c.formula,
                        state,
                        c.robustness,
                        where,
                        cells=cells.get(f, ()),
                        step=first_failure(c, state),
                    )
                )
        else:
            for i, f in enumerate(machine.constraints):
                text = words.get(f) or to_text(f)
                views.append(
                    ConstraintView(i, text, machine.texts[i], "open", None, "", cells=cells.get(f, ()))
                )
        return LiveCheck(
            status=verdict.status if (complete or why is not None) else "incomplete",
            complete=complete,
            reward=verdict.reward,
            constraints=tuple(views),
            reason=verdict.reason,
            verdict=verdict,
        )

    def suggest(self, env: pp.PathEnv) -> list[Any]:
        if isinstance(env, pp.TypedPathEnv):
            raise ConfigError("the planner solves the paper's path specifications only, not typed formulas")
        plan = planner.shortest_plan(env)
        if plan is None:
            raise ConfigError("the planner found no safe path for this map and time window")
        return [(int(c[0]), int(c[1])) for c in plan]


PATHPLANNING = PathPlanningTask()
"""The path-planning task (the one instance)."""

# mypy checks here that the class meets the protocol with its real types (not only with Any).
_TYPED: Task[pp.PathEnv, Route, prompts.PathPromptVariant] = PATHPLANNING
