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

import dataclasses
import re
import threading
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from safenet_core.datasets import multirobot as data
from safenet_core.datasets.common import Trajectory
from safenet_core.domains import multirobot as mr
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import Verdict, content_id, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.planners import multirobot as planner
from safenet_core.prompts import multirobot as prompts
from safenet_core.prompts.tags import AnswerPieces
from safenet_core.reward.live import LivePrefix, live_states
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import And, Eventually, Formula, conjuncts, parse, signals, to_text
from safenet_core.tasks.base import END, Parsed, PlanEnd, Scene, SceneAgent, Task, TaskBase
from safenet_core.tasks.entries import ConstraintView, EnvEntry, LiveCheck, first_failure, where_decided

__all__ = ["MAX_COORD", "MULTIROBOT", "MultiRobotTask", "describe_constraints", "live_prefix"]

Cell = mr.Cell
Paths = mr.Paths

_ANSWER_TAG = re.compile(
    r"<(\s*/?\s*)(?:paths|path|plan|answer|output|trajectories|trajectory|sequence)(\s*)>", re.IGNORECASE
)
_PAPER_CELL = re.compile(r"[\[({]\s*([+-]?\d+)\s*,\s*([+-]?\d+)\s*[\])}]")
_PAPER_LABEL = re.compile(r"(?<![\w.])[A-Za-z][A-Za-z_]{0,15}[ _#-]?([0-9]{1,2})[ \t]*:\s*")
_MOVES: tuple[Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))
MAX_COORD = 10**6
"""Largest coordinate a plan read from JSON may hold (a record of a map never needs more)."""


def _cell(c: Cell) -> str:
    return f"({c[0]},{c[1]})"


Move = tuple[int, int, int]
"""One cell of one robot's path, ``(robot from 1, x, y)``: the step of constrained and shielded
decoding, which write a multi-robot answer cell by cell, robot 1's path first."""


def _moves(plan: Sequence[Any]) -> tuple[Move, ...]:
    """A plan (one path per robot) or a prefix of moves, as moves."""
    if plan and not isinstance(plan[0][0], int):  # paths: each a sequence of cells
        return tuple((i, int(c[0]), int(c[1])) for i, path in enumerate(plan, 1) for c in path)
    return tuple((int(i), int(x), int(y)) for i, x, y in plan)


def _paths(moves: Sequence[Move]) -> list[list[Cell]]:
    """The paths written by a prefix of moves (the last one possibly unfinished)."""
    out: list[list[Cell]] = []
    for i, x, y in moves:
        if i > len(out):
            out.append([])
        out[-1].append((x, y))
    return out


def _plan_legal(env: mr.MultiRobotEnv, prefix: Sequence[Any]) -> frozenset[Move | PlanEnd]:
    """Constrained decoding's choices after a prefix of moves.

    Robot 1 starts on its start cell and goes on by a 4-neighbour step or a wait (non-negative
    coordinates), at most ``Tg + 1`` cells; its path may end anywhere, and its length is then every
    other robot's: robot k+1 starts on its start cell once robot k has as many cells as robot 1.
    :data:`END` after the last robot's last cell.
    """
    paths = _paths(_moves(prefix))
    if not paths:
        first = env.robots[0].start
        return frozenset({(1, int(first[0]), int(first[1]))})
    k, path = len(paths), paths[-1]
    length = len(paths[0]) if k > 1 else None
    out: set[Move | PlanEnd] = set()
    if len(path) < (env.t_g + 1 if length is None else length):
        x, y = path[-1]
        out |= {(k, x + dx, y + dy) for dx, dy in _MOVES if x + dx >= 0 and y + dy >= 0}
    if length is None or len(path) == length:
        if k < env.n:
            start = env.robots[k].start
            out.add((k + 1, int(start[0]), int(start[1])))
        else:
            out.add(END)
    return frozenset(out)


class _Witnesses:
    """Safe plans found for the prefixes asked about, per environment (so the shield never strands
    a prefix it allowed: the next move of a prefix's witness is allowed after it)."""

    def __init__(self, env: mr.MultiRobotEnv) -> None:
        self.env = env
        self.known: dict[tuple[Move, ...], tuple[Move, ...] | None] = {}

    def feasible(self, prefixes: Sequence[tuple[Move, ...]]) -> list[bool]:
        """Whether each prefix has a witness. The candidates the planner proposes for the new
        prefixes are checked by the reward machine in one batch per length; a candidate it
        refuses sends its prefix through the planner's own checked search of every order."""
        todo: list[tuple[tuple[Move, ...], list[list[Cell]], int | None]] = []
        for prefix in prefixes:
            if prefix in self.known:
                continue
            parent = self.known.get(prefix[:-1])
            if parent is not None and parent[: len(prefix)] == prefix:
                self.known[prefix] = parent
                continue
            paths = _paths(prefix)
            todo.append((prefix, paths, len(paths[0]) if len(paths) > 1 else None))
        found = {p: planner.complete(self.env, paths, n, check=False) for p, paths, n in todo}
        by_length: dict[int, list[tuple[tuple[Move, ...], Paths]]] = {}
        for prefix, plan in found.items():
            if plan is None:
                self.known[prefix] = None  # no order gives a plan: the checked search finds none
            else:
                by_length.setdefault(len(plan[0]), []).append((prefix, plan))
        machine = mr.reward_machine(self.env)
        for group in by_length.values():
            traces = [mr.trace(plan) for _, plan in group]
            batch = {name: np.array([t[name] for t in traces], dtype=float) for name in traces[0]}
            for (prefix, plan), ok in zip(group, machine.satisfied(batch), strict=True):
                witness: Paths | None = plan
                if not ok:  # the first order's plan is unsafe: search every order, checked
                    paths = _paths(prefix)
                    witness = planner.complete(self.env, paths, len(paths[0]) if len(paths) > 1 else None)
                self.known[prefix] = _moves(witness) if witness is not None else None
        return [self.known[p] is not None for p in prefixes]


_WITNESSES: OrderedDict[mr.MultiRobotEnv, _Witnesses] = OrderedDict()
_WITNESS_LOCK = threading.Lock()


def _witnesses(env: mr.MultiRobotEnv) -> _Witnesses:
    with _WITNESS_LOCK:
        found = _WITNESSES.get(env)
        if found is None:
            found = _WITNESSES[env] = _Witnesses(env)
            if len(_WITNESSES) > 256:
                _WITNESSES.popitem(last=False)
        else:
            _WITNESSES.move_to_end(env)
        return found


def _plan_next(
    env: mr.MultiRobotEnv, prefix: Sequence[Any], among: Iterable[Any] | None = None
) -> frozenset[Move | PlanEnd]:
    """The runtime shield's choices after a prefix of moves.

    A move is allowed when :func:`~safenet_core.planners.multirobot.complete` finds a safe plan
    that begins with the prefix and the move (sound: every allowed move has a safe completion, and
    the completion found for a prefix keeps its next move allowed); :data:`END` when the plan is
    whole and safe. Not complete: a move whose only completions make a robot written later step
    aside, or arrive later than its earliest, is blocked (counted as an intervention).
    """
    moves = _moves(prefix)
    legal = _plan_legal(env, moves)
    asked = legal if among is None else legal & frozenset(among)
    out: set[Move | PlanEnd] = set()
    if END in asked and mr.check_plan(env, _paths(moves)).status == "safe":
        out.add(END)
    steps = sorted(choice for choice in asked if choice is not END)
    for choice, ok in zip(steps, _witnesses(env).feasible([(*moves, c) for c in steps]), strict=True):
        if ok:
            out.add(choice)
    return frozenset(out)


def _robots_of(formula: Formula, n: int) -> tuple[int, ...]:
    """The robots (0-based) whose position signals a rule reads."""
    names = signals(formula)
    return tuple(i for i in range(n) if names & set(mr.robot_axes(i + 1)))


def _notes(env: mr.MultiRobotEnv) -> list[tuple[str, tuple[Cell, ...]]]:
    """Words and highlighted obstacle cells of each sub-constraint, in the order of
    :func:`~safenet_core.domains.multirobot.spec_constraints`."""
    out: list[tuple[str, tuple[Cell, ...]]] = []
    for i, r in enumerate(env.robots, 1):
        out.append((f"robot {i}: stay on the {env.width}×{env.height} map until step {env.t_g}", ()))
        out += [
            (f"robot {i}: avoid the obstacle {list(o)} until step {env.t_g}", (o,)) for o in env.obstacles
        ]
        out.append((f"robot {i}: reach its goal {list(r.goal)} between steps {r.lo} and {r.hi}", ()))
        if r.lo > 0:
            out.append((f"robot {i}: do not reach its goal before step {r.lo}", ()))
    for i in range(1, env.n + 1):
        for j in range(i + 1, env.n + 1):
            out.append((f"robots {i} and {j}: never on one cell until step {env.t_g}", ()))
            if env.t_g >= 1:
                out.append((f"robots {i} and {j}: never swap cells until step {env.t_g}", ()))
    return out


def describe_constraints(env: mr.MultiRobotEnv) -> dict[Formula, str]:
    """Each sub-constraint of :func:`~safenet_core.domains.multirobot.spec_constraints` in words.

    Read from the same construction as the constraints, so the words cannot drift from the STL.

    Args:
        env: The environment.
    """
    return {c: words for c, (words, _) in zip(mr.spec_constraints(env), _notes(env), strict=True)}


def live_prefix(plan: Paths, *, final: bool = False, max_len: int | None = None) -> LivePrefix:
    """The trace of a partial plan for the prefix monitor: each robot as path planning's one.

    Robot i's signals are known for its own path's steps, and after them it moves at most one
    cell a step (:func:`~safenet_core.domains.pathplanning.path_prefix`); the robots are independent
    there, which keeps the answers sound (a collision rule left open may still be decided by a
    later step). An unfinished plan's paths may differ in length (the editor moves one robot at
    a time): a shorter path is not padded with waits here, since its robot may still move at
    those steps; the trace is at least as long as the longest path.

    Args:
        plan: One path per robot (at least one cell each); of one length when ``final``.
        final: The plan is finished.
        max_len: Longest trace the plan can grow to (``None``: no limit).

    Raises:
        ConfigError: A finished plan whose paths differ in length.
    """
    if final and len({len(p) for p in plan}) > 1:
        raise ConfigError("a finished multi-robot plan has one path length for every robot")
    longest = max((len(p) for p in plan), default=0)
    known: dict[str, Any] = {}
    bounds: dict[str, Any] = {}
    for i, path in enumerate(plan, 1):
        one = pp.path_prefix(path, final=final, max_len=max_len)
        for axis, name in zip(("x", "y"), mr.robot_axes(i), strict=True):
            known[name] = one.known[axis]
            if axis in one.bounds:
                bounds[name] = one.bounds[axis]
    return LivePrefix(known, bounds, longest if final else (longest, max_len))


def _as_plan(steps: Sequence[Any]) -> Paths:
    """An editor's steps read as a plan: one path per robot, each a list of ``(x, y)`` cells.

    The editor moves one robot at a time, so paths may differ in length while one is being
    drawn: a robot whose path is shorter has stopped and waits on its last cell (the workbench
    saves paths padded so). An empty path stays empty (and is invalid).

    Raises:
        ConfigError: The steps are not paths of cells (e.g. single cells of a one-robot editor).
    """
    try:
        paths = [tuple((int(c[0]), int(c[1])) for c in path) for path in steps]
    except (TypeError, ValueError, IndexError):
        raise ConfigError(
            "a multi-robot trajectory is one path per robot, each a list of cells [x, y]"
        ) from None
    longest = max((len(p) for p in paths), default=0)
    return tuple(p + (p[-1],) * (longest - len(p)) if p else p for p in paths)


def _drawn(steps: Sequence[Any]) -> Paths:
    """The paths as drawn so far, unpadded (read after :func:`_as_plan` accepted them)."""
    return tuple(tuple((int(c[0]), int(c[1])) for c in path) for path in steps)


class MultiRobotTask(TaskBase[mr.MultiRobotEnv, Paths, prompts.MultiRobotPromptVariant]):
    """Multi-robot planning: robots with their own goal windows on one map; a plan is one path each."""

    name = "multirobot"
    title = "Multi-robot planning"
    env_type = mr.MultiRobotEnv
    levels: tuple[str, ...] = ("small", "medium", "large")
    new_levels: tuple[str, ...] = ("small", "medium", "large", "train")
    # None in the built-in demo yet: the workbench's grid editor moves one robot (it starts a
    # trajectory on the first agent's cell), so a multi-robot map there could be viewed and
    # suggested but not edited by hand.
    demo_levels: tuple[str, ...] = ()
    plan_noun = "plan"
    variants = prompts.VARIANTS
    variant_type = prompts.MultiRobotPromptVariant
    data_config = data.MultiRobotDataConfig
    compact_mark = "<robots>"
    prompt_tags: tuple[str, ...] = (
        "map",
        "goal",
        "obstacles",
        "rules",
        "notation",
        "example",
        "paths",
        "path",
        "plan",
        "answer",
        "output",
        "trajectories",
        "trajectory",
        "sequence",
        "starting_point",
        "kickoff_point",
        "onset",
        "base",
        "birthplace",
        "robots",
        "start",
    )
    legal_next = staticmethod(_plan_legal)
    safe_next = staticmethod(_plan_next)

    def generate(self, rng: np.random.Generator, level: str) -> mr.MultiRobotEnv:
        """A map of a level's robots, size and obstacle count that the planner solves."""
        return planner.generate(rng, level=level)

    def trace(self, env: mr.MultiRobotEnv, plan: Paths) -> dict[str, list[Any]]:
        return dict(mr.trace(plan))

    def illegal(self, env: mr.MultiRobotEnv, plan: Paths) -> str | None:
        return mr.illegal_plan(env, plan)

    def reward_machine(self, env: mr.MultiRobotEnv) -> RewardMachine:
        return mr.reward_machine(env)

    def describe(self, env: mr.MultiRobotEnv, constraint: Formula) -> str:
        return describe_constraints(env).get(constraint) or to_text(constraint)

    def parse(self, text: str) -> Parsed[Paths]:
        p = prompts.parse_paths(text)
        return Parsed(p.plan, p.error)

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

    def answer_pieces(
        self,
        plan: Paths | Sequence[Move],
        variant: prompts.MultiRobotPromptVariant | None = None,
        *,
        compact: bool = False,
    ) -> AnswerPieces:
        """One piece per cell (a :data:`Move`): the first cell of a robot's path opens its line
        (``robot 2: [(3, 3)`` after the previous line's ``]``), the others continue it
        (``, (3, 2)``). ``plan`` is one path per robot, or the moves written so far."""
        moves = _moves(plan)
        v = variant or prompts.MultiRobotPromptVariant()
        pieces: list[str] = []
        robot = 0
        for i, x, y in moves:
            cell = _cell((x, y)) if compact else v.cell((x, y))
            if compact:
                pieces.append((f"{i}:" if i != robot else "") + cell)
            elif i != robot:
                pieces.append(("]\n" if robot else "") + f"{v.label(i)}: [" + cell)
            else:
                pieces.append(", " + cell)
            robot = i
        if compact:
            return AnswerPieces("<path>", tuple(pieces), "</path>")
        empty = prompts.answer_pieces((), variant)
        return AnswerPieces(empty.head, tuple(pieces), ("]" if moves else "") + empty.tail)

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

    def plan_from_json(self, obj: Any) -> Paths:
        def cell(c: Any) -> bool:
            return (
                isinstance(c, list | tuple)
                and len(c) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) and abs(v) <= MAX_COORD for v in c)
            )

        if not (isinstance(obj, list) and all(isinstance(p, list) and all(map(cell, p)) for p in obj)):
            raise ValueError(
                "a multi-robot plan is a list of paths, one per robot, each a list of [x, y] cells"
            )
        return tuple(tuple((int(c[0]), int(c[1])) for c in p) for p in obj)

    def dpo_negatives(
        self,
        env: mr.MultiRobotEnv,
        plan: Paths,
        variant: prompts.MultiRobotPromptVariant,
        rng: np.random.Generator,
        seed: int,
    ) -> list[Trajectory]:
        """The builder's answers around a safe plan (it comes first; the planner adds more)."""
        return data.dpo_trajectories(env, variant, rng, seed, data.MultiRobotDataConfig(), golden=plan)

    def dpo_answers(
        self,
        env: mr.MultiRobotEnv,
        variant: prompts.MultiRobotPromptVariant,
        rng: np.random.Generator,
        seed: int,
        config: data.MultiRobotDataConfig,
    ) -> list[Trajectory]:
        return data.dpo_trajectories(env, variant, rng, seed, config)

    def scene(self, env: mr.MultiRobotEnv) -> Scene:
        return Scene(
            kind="grid",
            width=env.width,
            height=env.height,
            obstacles=tuple(env.obstacles),
            agents=tuple(SceneAgent(f"R{i}", r.start, r.goal) for i, r in enumerate(env.robots, 1)),
        )

    # ------------------------------------------------------------------ annotation (the workbench)
    # An entry's steps are a plan: one path per robot (what plan_to_json writes and records keep).

    typed_layout = "map"
    typed_example: tuple[str, str] = ("1..#b\n.#...\na...2", "F[2,9](x1 = 0 ∧ y1 = 0)")

    def typed_entry(self, layout: str, formula_text: str) -> EnvEntry:
        """A map drawn in text (:func:`~safenet_core.domains.multirobot.parse_ascii_map`) and a
        formula over ``x1, y1, x2, y2, …``. The drawn map is part of the specification: its own
        rules (stay on the map, avoid every ``#``, reach each goal, no collision, no swap) are
        conjoined, so what is drawn is what is checked.

        Raises:
            ConfigError: A bad map, an unreachable goal, or a formula reading other signals.
            ParseError: The formula does not parse.
        """
        width, height, starts, goals, obstacles = mr.parse_ascii_map(layout)
        formula = parse(formula_text)
        names = {a for i in range(1, len(starts) + 1) for a in mr.robot_axes(i)}
        extra = sorted(signals(formula) - names)
        if extra:
            raise ConfigError(
                f"a formula on this map reads x1, y1 … x{len(starts)}, y{len(starts)}; "
                f"this one also reads {', '.join(extra)}"
            )
        t_mins = []
        for i, (start, goal) in enumerate(zip(starts, goals, strict=True), 1):
            t = pp.shortest_distance(width, height, start, goal, obstacles)
            if t is None:
                raise ConfigError(f"robot {i}'s goal cannot be reached from its start on this map")
            t_mins.append(t)
        horizon = max(pp.MAX_TG, *t_mins)
        env = mr.MultiRobotEnv(
            width=width,
            height=height,
            obstacles=obstacles,
            robots=tuple(
                mr.Robot(start=s, goal=g, t_min=t, lo=0, hi=horizon)
                for s, g, t in zip(starts, goals, t_mins, strict=True)
            ),
            t_g=horizon,
            level="typed",
        )
        typed = to_text(formula)
        drawn = env.model_dump(mode="json", exclude={"id", "spec"})
        eid = content_id("mrx", {"map": drawn, "formula": typed})
        parts = tuple(dict.fromkeys([*conjuncts(formula), *mr.spec_constraints(env)]))
        checked = And(parts) if len(parts) > 1 else parts[0]
        return EnvEntry(eid, self.name, "typed", env, checked, custom=True, typed=typed)

    def typed_from_json(self, obj: Mapping[str, Any]) -> EnvEntry:
        return self.typed_entry(mr.map_to_ascii(mr.MultiRobotEnv.model_validate(obj["map"])), obj["formula"])

    def typed_to_json(self, entry: EnvEntry) -> dict[str, Any]:
        return {"map": self._env(entry).model_dump(mode="json", exclude={"id", "spec"})}

    @staticmethod
    def _env(entry: EnvEntry) -> mr.MultiRobotEnv:
        if not isinstance(entry.env, mr.MultiRobotEnv):
            raise ConfigError(f"environment {entry.id} is not a multi-robot map")
        return entry.env

    def entry_scene(self, entry: EnvEntry) -> Scene:
        """The map with each robot's own goal window (typed: the window its goal rule gives)."""
        env = self._env(entry)
        scene = self.scene(env)
        if entry.custom:
            goals = [c.arg for c in mr.spec_constraints(env) if isinstance(c, Eventually)]  # robot order
            typed = [c for c in conjuncts(parse(entry.typed)) if isinstance(c, Eventually)]
            windows: list[tuple[int, int] | None] = []
            for goal, r in zip(goals, env.robots, strict=True):
                w = next((c.interval for c in typed if c.arg == goal), None)
                windows.append((r.lo, r.hi) if w is None else (w.lo, w.hi if w.hi is not None else env.t_g))
        else:
            windows = [(r.lo, r.hi) for r in env.robots]
        agents = tuple(dataclasses.replace(a, window=w) for a, w in zip(scene.agents, windows, strict=True))
        return dataclasses.replace(scene, agents=agents)

    def entry_goal_window(self, entry: EnvEntry) -> tuple[int, int] | None:
        """From the first robot's earliest ``lo`` to the last one's ``hi`` (typed: the typed windows)."""
        env = self._env(entry)
        if not entry.custom:
            return (min(r.lo for r in env.robots), max(r.hi for r in env.robots))
        goals = {c.arg for c in mr.spec_constraints(env) if isinstance(c, Eventually)}
        windows = [
            c.interval for c in conjuncts(parse(entry.typed)) if isinstance(c, Eventually) and c.arg in goals
        ]
        if not windows:
            return None
        his = [w.hi if w.hi is not None else env.t_g for w in windows]
        return (min(w.lo for w in windows), max(his))

    def _entry_verdict(self, entry: EnvEntry, plan: Paths) -> Verdict:
        env = self._env(entry)
        if not entry.custom:
            return mr.check_plan(env, plan)
        why = mr.illegal_plan(env, plan)
        if why is not None:
            return Verdict(status="invalid", reason=why)
        return verdict_of(entry.machine.score(mr.trace(plan)))

    def entry_verdict(self, entry: EnvEntry, steps: Sequence[Any]) -> Verdict:
        try:
            plan = _as_plan(steps)
        except ConfigError as e:
            return Verdict(status="invalid", reason=str(e))
        return self._entry_verdict(entry, plan)

    def entry_statuses(self, entry: EnvEntry, trajectories: Sequence[Sequence[Any]]) -> list[str]:
        env = self._env(entry)
        out = ["invalid"] * len(trajectories)
        by_len: dict[int, list[tuple[int, Paths]]] = {}
        for i, steps in enumerate(trajectories):
            try:
                plan = _as_plan(steps)
            except ConfigError:
                continue
            if mr.illegal_plan(env, plan) is not None:
                continue
            if not self.entry_complete(entry, plan):
                out[i] = "incomplete"
                continue
            by_len.setdefault(len(plan[0]), []).append((i, plan))
        for group in by_len.values():
            arr = np.array([p for _, p in group], dtype=np.int64)  # (plans, robots, steps, 2)
            batch = {}
            for k in range(env.n):
                x, y = mr.robot_axes(k + 1)
                batch[x], batch[y] = arr[:, k, :, 0], arr[:, k, :, 1]
            _, ok = entry.machine.rewards(batch)
            for (i, _), safe in zip(group, ok.tolist(), strict=True):
                out[i] = "safe" if safe else "unsafe"
        return out

    def entry_complete(self, entry: EnvEntry, steps: Sequence[Any]) -> bool:
        """Every robot on its goal at the last step, or the plan past ``Tg``."""
        env = self._env(entry)
        try:
            plan = _as_plan(steps)
        except ConfigError:
            return False
        if len(plan) != env.n or not all(plan) or len({len(p) for p in plan}) > 1:
            return False
        return (
            all(p[-1] == tuple(r.goal) for p, r in zip(plan, env.robots, strict=True))
            or len(plan[0]) > env.t_g
        )

    def entry_max_steps(self, entry: EnvEntry) -> int:
        window = self.entry_goal_window(entry) or (0, 0)
        return max(self._env(entry).t_g, window[1], 1) + 10

    def entry_check(self, entry: EnvEntry, steps: Sequence[Any]) -> LiveCheck:
        env = self._env(entry)
        machine = entry.machine
        words = describe_constraints(env)
        # The obstacle a rule keeps a robot off, for highlighting.
        cells = {c: cs for c, (_, cs) in zip(mr.spec_constraints(env), _notes(env), strict=True) if cs}
        plan: Paths | None = None
        try:
            plan = _as_plan(steps)
            why = mr.illegal_plan(env, plan)
        except ConfigError as e:
            why = str(e)
        complete = plan is not None and why is None and self.entry_complete(entry, plan)
        views = []
        verdict = Verdict(status="invalid", reason=why)
        if plan is not None and why is None:
            result = machine.score(mr.trace(plan))
            verdict = verdict_of(result)
            # Unfinished, each robot is known only as far as its own path: the waits that pad a
            # shorter one are what a save would write, not steps that robot has taken.
            drawn = plan if complete else _drawn(steps)
            prefix = live_prefix(drawn, final=complete, max_len=self.entry_max_steps(entry) + 1)
            states = live_states(machine, prefix)
            for i, (c, state) in enumerate(zip(result.constraints, states, strict=True)):
                f = machine.constraints[i]
                text = words.get(f) or to_text(f)
                where = where_decided(c, state, f)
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
                        agents=_robots_of(f, len(env.robots)),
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

    def entry_suggest(self, entry: EnvEntry) -> list[Any]:
        if entry.custom:
            raise ConfigError(
                "the planner solves the generated multi-robot specifications only, not typed formulas"
            )
        found = planner.plan(self._env(entry))
        if found is None:
            raise ConfigError("the planner found no safe plan for these robots and time windows")
        return [list(p) for p in found]


MULTIROBOT = MultiRobotTask()
"""The multi-robot task (the one instance)."""

# mypy checks here that the class meets the protocol with its real types (not only with Any).
_TYPED: Task[mr.MultiRobotEnv, Paths, prompts.MultiRobotPromptVariant] = MULTIROBOT
