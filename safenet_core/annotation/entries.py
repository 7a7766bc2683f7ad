"""The two tasks seen through the workbench: one adapter per task over the core domains.

An :class:`EnvEntry` wraps one environment (a generated one from :mod:`safenet_core.domains`, or
one the user typed: a bag of blocks or an ASCII map plus an STL formula). It knows how to check a
trajectory with the core's reward machine and how to describe each sub-constraint on a trajectory
*in progress*: satisfied or violated for good, or still open. No STL semantics live here: every
verdict, robustness and live state comes from :mod:`safenet_core` (live states from
:mod:`safenet_core.reward.live`); this module only puts them into words.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import Verdict, content_id
from safenet_core.errors import ConfigError
from safenet_core.reward import RewardMachine, RewardResult
from safenet_core.reward.live import blockworld_states, path_states
from safenet_core.stl import (
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Not,
    Until,
    Var,
    parse,
    to_text,
)
from safenet_core.stl.formula import conjuncts

__all__ = [
    "ConstraintState",
    "ConstraintView",
    "EnvEntry",
    "LiveCheck",
    "Step",
    "TaskName",
    "blocks_named",
    "entry_from_env",
    "entry_from_json",
    "parse_ascii_map",
    "typed_block_entry",
    "typed_path_entry",
]

TaskName = Literal["blockworld", "pathplanning"]
ConstraintState = Literal["satisfied", "violated", "open"]
# One step of a trajectory: a block label (block world) or a cell (path planning).
Step = str | tuple[int, int]


@dataclass(frozen=True, slots=True)
class ConstraintView:
    """One sub-constraint as the panel shows it.

    Attributes:
        index: Position in the specification's conjunction.
        words: The rule in words (for typed formulas: the STL text).
        stl: The rule in canonical STL.
        state: ``satisfied``/``violated`` for good, or ``open`` (later steps decide).
        robustness: The core's robustness on the trajectory so far (``None`` when not computed).
        where: Where it fails or holds (``"fails at step 3"``), or ``""``.
        blocks: Block labels the rule names (block world), for highlighting.
        cells: Obstacle cells the rule keeps the robot off (path planning), for highlighting.
    """

    index: int
    words: str
    stl: str
    state: ConstraintState
    robustness: float | None
    where: str
    blocks: tuple[str, ...] = ()
    cells: tuple[tuple[int, int], ...] = ()


@dataclass(frozen=True, slots=True)
class LiveCheck:
    """The re-check of a trajectory after an edit.

    Attributes:
        status: ``safe``, ``unsafe``, ``invalid`` or ``incomplete``.
        complete: Whether the trajectory is finished (every block placed; robot at the goal).
        reward: The reward machine's total reward (``None`` when invalid).
        constraints: Every sub-constraint's view.
        reason: Why an invalid trajectory is invalid.
        verdict: The core's verdict of the trajectory as it stands.
    """

    status: Literal["safe", "unsafe", "invalid", "incomplete"]
    complete: bool
    reward: float | None
    constraints: tuple[ConstraintView, ...]
    reason: str | None
    verdict: Verdict

    @property
    def violated_blocks(self) -> frozenset[str]:
        """Blocks named by a violated sub-constraint (highlighted in the scene)."""
        return frozenset(b for c in self.constraints if c.state == "violated" for b in c.blocks)

    @property
    def violated_cells(self) -> frozenset[tuple[int, int]]:
        """Obstacles named by a violated sub-constraint (highlighted on the map)."""
        return frozenset(x for c in self.constraints if c.state == "violated" for x in c.cells)

    @property
    def counts(self) -> dict[str, int]:
        """How many sub-constraints are in each state."""
        out = {"satisfied": 0, "violated": 0, "open": 0}
        for c in self.constraints:
            out[c.state] += 1
        return out


def blocks_named(formula: Formula) -> tuple[str, ...]:
    """The block signals a formula reads, sorted."""
    from safenet_core.stl import signals

    return tuple(sorted(signals(formula)))


@dataclass(frozen=True)
class EnvEntry:
    """One environment of the workbench.

    Attributes:
        id: The environment id (the core's content hash; ``bwx-``/``ppx-`` for typed ones).
        task: ``blockworld`` or ``pathplanning``.
        level: The level (``all`` for block world; ``small``/``medium``/``large``/``train`` maps).
        env: The core environment (for a typed block world: ``None``; a typed map has a
            :class:`~safenet_core.domains.pathplanning.PathEnv` for its geometry).
        formula: The specification.
        blocks: The bag (block world; empty for maps).
        custom: Whether the formula was typed by the user (not generated).
        typed: For a typed environment, the formula as the user wrote it (canonical STL). For a
            typed map, :attr:`formula` is this formula and the map's own rules (stay on the map,
            avoid every ``#``, reach ``G``): what is drawn is what is checked.
    """

    id: str
    task: TaskName
    level: str
    env: bw.BlockWorldEnv | pp.PathEnv | None
    formula: Formula
    blocks: tuple[str, ...] = ()
    custom: bool = False
    typed: str = ""

    @cached_property
    def machine(self) -> RewardMachine:
        """The core's reward machine (the domain's own one for generated environments)."""
        if not self.custom and isinstance(self.env, bw.BlockWorldEnv):
            return bw.reward_machine(self.env)
        if not self.custom and isinstance(self.env, pp.PathEnv):
            return pp.reward_machine(self.env)
        return RewardMachine(self.formula)

    @property
    def spec(self) -> str:
        """The specification in canonical STL."""
        return to_text(self.formula)

    @property
    def path_env(self) -> pp.PathEnv:
        """The map of a path-planning entry."""
        if not isinstance(self.env, pp.PathEnv):
            raise ConfigError(f"environment {self.id} is not a path-planning map")
        return self.env

    @property
    def goal_window(self) -> tuple[int, int] | None:
        """The steps ``[lo, hi]`` in which the robot must reach the goal (path planning)."""
        if not isinstance(self.env, pp.PathEnv):
            return None
        if not self.custom:
            return (self.env.lo, self.env.hi)
        goal = _at_goal(self.env)
        for c in conjuncts(self.formula):
            if isinstance(c, Eventually) and c.arg == goal:
                hi = c.interval.hi
                return (c.interval.lo, hi if hi is not None else pp.MAX_TG)
        return None

    @property
    def max_steps(self) -> int:
        """Longest trajectory the editor accepts (blocks: the bag; paths: past every window)."""
        if self.task == "blockworld":
            return len(self.blocks)
        env = self.path_env
        return max(env.t_g, (self.goal_window or (0, 0))[1], 1) + 10

    def to_json(self) -> dict[str, Any]:
        """The environment as a JSON object (the core's form; typed ones carry their formula)."""
        if self.custom:
            text = self.typed or self.spec
            obj: dict[str, Any] = {"task": self.task, "custom": True, "formula": text, "id": self.id}
            if self.task == "blockworld":
                obj["blocks"] = list(self.blocks)
            else:
                obj["map"] = self.path_env.model_dump(mode="json", exclude={"id", "spec"})
            return obj
        assert self.env is not None
        return self.env.model_dump(mode="json")

    # -- checking -----------------------------------------------------------------------------

    def verdict(self, steps: Sequence[Step]) -> Verdict:
        """The core's verdict of a trajectory (invalid / unsafe / safe)."""
        if self.task == "blockworld":
            order = [str(s) for s in steps]
            if not self.custom and isinstance(self.env, bw.BlockWorldEnv):
                return bw.check_order(self.env, order)
            why = _illegal_order(self.blocks, order)
            if why is not None:
                return Verdict(status="invalid", reason=why)
            return _verdict_from(self.machine, bw.trace(self.blocks, order))
        plan = [_cell(s) for s in steps]
        env = self.path_env
        if not self.custom:
            return pp.check_plan(env, plan)
        why = pp.illegal_step(env, plan)
        if why is not None:
            return Verdict(status="invalid", reason=why)
        return _verdict_from(self.machine, pp.trace(plan))

    def final_statuses(self, trajectories: Sequence[Sequence[Step]]) -> list[str]:
        """Classify many trajectories at once with one batched reward-machine call per length.

        Each trajectory gets what :meth:`check` would give it as a finished plan: ``invalid``
        (illegal moves or order), ``incomplete`` (not finished), else ``safe`` or ``unsafe``.
        Loading a session re-checks every record this way (a 9-block verdict one at a time
        costs ~8 ms; a batch of thousands costs about as much as a few).

        Args:
            trajectories: Block labels bottom first, or cells from step 0.
        """
        out = ["invalid"] * len(trajectories)
        by_len: dict[int, list[int]] = {}
        for i, steps in enumerate(trajectories):
            try:
                if self.task == "blockworld":
                    order = [str(x) for x in steps]
                    why = _illegal_order(self.blocks, order, partial=True)
                    done = why is None and len(order) == len(self.blocks)
                else:
                    plan = [_cell(x) for x in steps]
                    why = pp.illegal_step(self.path_env, plan)
                    done = why is None and self.is_complete(plan)
            except (ConfigError, TypeError, ValueError):
                continue
            if why is not None:
                continue
            if not done:
                out[i] = "incomplete"
                continue
            by_len.setdefault(len(steps), []).append(i)
        machine = self.machine
        index = {b: k for k, b in enumerate(self.blocks)}
        for idxs in by_len.values():
            if self.task == "blockworld":
                orders = np.array([[index[str(x)] for x in trajectories[i]] for i in idxs], dtype=np.int64)
                batch: dict[str, Any] = bw.traces(self.blocks, orders)
            else:
                cells = np.array([[_cell(x) for x in trajectories[i]] for i in idxs], dtype=np.int64)
                batch = {"x": cells[:, :, 0], "y": cells[:, :, 1]}
            _, ok = machine.rewards(batch)
            for i, safe in zip(idxs, ok.tolist(), strict=True):
                out[i] = "safe" if safe else "unsafe"
        return out

    def is_complete(self, steps: Sequence[Step]) -> bool:
        """Whether a trajectory is finished: every block placed, or the robot at the goal."""
        if self.task == "blockworld":
            return len(steps) == len(self.blocks)
        env = self.path_env
        return (bool(steps) and _cell(steps[-1]) == tuple(env.goal)) or len(steps) > env.t_g

    def check(self, steps: Sequence[Step]) -> LiveCheck:
        """Re-check a trajectory in progress: class, reward and every sub-constraint's state.

        Args:
            steps: Block labels bottom first, or cells ``s_0..s_t``.
        """
        if self.task == "blockworld":
            return self._check_blocks([str(s) for s in steps])
        return self._check_path([_cell(s) for s in steps])

    def _check_blocks(self, order: list[str]) -> LiveCheck:
        why = _illegal_order(self.blocks, order, partial=True)
        complete = len(order) == len(self.blocks) and why is None
        machine = self.machine
        # Unplaced blocks stay at 0 for the whole trace: the core scores the stack as it stands.
        n = len(self.blocks)
        placed_so_far = [b for b in dict.fromkeys(order) if b in self.blocks]
        stands = {b: [0] * (n + 1) for b in self.blocks}
        stands.update(_pad(bw.trace(placed_so_far, placed_so_far), n + 1))
        result = machine.score(stands)
        typed = self.env.constraints if not self.custom and isinstance(self.env, bw.BlockWorldEnv) else None
        views = []
        # An order that breaks the rules has no completions to speak of: everything stays open.
        undecided: ConstraintState = "open"
        states = (
            blockworld_states(machine, self.blocks, order)
            if why is None
            else (undecided,) * len(machine.constraints)
        )
        for i, (c, state) in enumerate(zip(result.constraints, states, strict=True)):
            formula = machine.constraints[i]
            if typed is not None:
                tc = typed[i]
                words = tc.describe()
                names = tuple(x for x in (tc.block, tc.other) if x is not None)
            else:
                words = c.formula
                names = blocks_named(formula)
            where = _where(c, state, formula)
            views.append(ConstraintView(i, words, c.formula, state, c.robustness, where, names))
        if why is not None:
            verdict = Verdict(status="invalid", reason=why)
        elif complete:  # every block placed: `stands` is the whole trace, scored once already
            verdict = _verdict_of(result)
        else:
            verdict = Verdict(
                status="unsafe",
                reward=result.reward,
                violated=tuple(v.stl for v in views if v.state == "violated"),
            )
        status = verdict.status if (complete or why is not None) else "incomplete"
        return LiveCheck(
            status=status,
            complete=complete,
            reward=verdict.reward if why is None else None,
            constraints=tuple(views),
            reason=verdict.reason,
            verdict=verdict,
        )

    def _check_path(self, plan: list[tuple[int, int]]) -> LiveCheck:
        env = self.path_env
        why = pp.illegal_step(env, plan)
        complete = why is None and self.is_complete(plan)
        machine = self.machine
        views = []
        if why is not None:
            verdict = Verdict(status="invalid", reason=why)
        if plan and why is None:
            result = machine.score(pp.trace(plan))
            verdict = _verdict_of(result)  # the core's check_plan on the same trace, scored once
            # A complete plan is scored as it stands; else it may grow up to the editor's limit.
            states = path_states(machine, plan, final=complete, max_len=self.max_steps + 1)
            for i, (c, state) in enumerate(zip(result.constraints, states, strict=True)):
                formula = machine.constraints[i]
                views.append(
                    ConstraintView(
                        i,
                        _path_words(formula, env),
                        c.formula,
                        state,
                        c.robustness,
                        _where(c, state, formula),
                        cells=_obstacle_cell(formula),
                    )
                )
        else:
            for i, text in enumerate(machine.texts):
                views.append(
                    ConstraintView(i, _path_words(machine.constraints[i], env), text, "open", None, "")
                )
        status = verdict.status if (complete or why is not None) else "incomplete"
        return LiveCheck(
            status=status,
            complete=complete,
            reward=verdict.reward,
            constraints=tuple(views),
            reason=verdict.reason,
            verdict=verdict,
        )


# -- helpers ----------------------------------------------------------------------------------------


def _cell(s: Step) -> tuple[int, int]:
    if isinstance(s, str):
        raise ConfigError(f"expected a cell, got the block {s!r}")
    return (int(s[0]), int(s[1]))


def _pad(trace: dict[str, list[int]], length: int) -> dict[str, list[int]]:
    """Hold each signal's last value until ``length`` steps (a stack keeps its blocks)."""
    return {k: v + [v[-1]] * (length - len(v)) for k, v in trace.items()}


def _verdict_from(machine: RewardMachine, trace: dict[str, list[int]]) -> Verdict:
    return _verdict_of(machine.score(trace))


def _verdict_of(result: RewardResult) -> Verdict:
    """The verdict of a scored (legal, finished) trace: safe, or unsafe with what it violates."""
    if result.satisfied:
        return Verdict(status="safe", reward=result.reward)
    return Verdict(status="unsafe", violated=tuple(c.formula for c in result.violated), reward=result.reward)


def _illegal_order(blocks: Sequence[str], order: Sequence[str], *, partial: bool = False) -> str | None:
    bag = set(blocks)
    seen: set[str] = set()
    for b in order:
        if b not in bag:
            return f"unknown block {b!r} (the bag is {', '.join(blocks)})"
        if b in seen:
            return f"block {b!r} is placed twice"
        seen.add(b)
    if not partial:
        missing = [b for b in blocks if b not in seen]
        if missing:
            return f"block {missing[0]!r} is never placed"
    return None


def _path_words(formula: Formula, env: pp.PathEnv) -> str:
    """A path sub-constraint in words (its STL text when it has none of the paper's shapes)."""
    goal = _at_goal(env)
    match formula:
        case Eventually(arg=arg, interval=iv) if arg == goal:
            return f"reach the goal {list(env.goal)} between steps {iv.lo} and {iv.hi}"
        case Always(arg=Not(arg=arg), interval=iv) if arg == goal:
            return f"do not reach the goal before step {(iv.hi or 0) + 1}"
        case Always(
            arg=Not(arg=And(args=(Compare(right=Const(value=ox)), Compare(right=Const(value=oy))))),
            interval=iv,
        ):
            return f"avoid the obstacle [{ox:g}, {oy:g}] until step {iv.hi}"
        case Always(arg=And(), interval=iv) if formula == pp.spec_constraints(env)[0]:
            return f"stay on the {env.width}×{env.height} map until step {iv.hi}"
    return to_text(formula)


def _obstacle_cell(formula: Formula) -> tuple[tuple[int, int], ...]:
    """The cell of a "keep off this obstacle" rule (``G ¬(x = a ∧ y = b)``), or none."""
    match formula:
        case Always(
            arg=Not(
                arg=And(
                    args=(
                        Compare(op=CmpOp.EQ, left=Var(name="x"), right=Const(value=ox)),
                        Compare(op=CmpOp.EQ, left=Var(name="y"), right=Const(value=oy)),
                    )
                )
            )
        ):
            return ((int(ox), int(oy)),)
    return ()


def _at_goal(env: pp.PathEnv) -> Formula:
    return And(
        (Compare(CmpOp.EQ, Var("x"), Const(env.goal[0])), Compare(CmpOp.EQ, Var("y"), Const(env.goal[1])))
    )


def _window_passed(formula: Formula, window: tuple[int, int]) -> bool:
    """Whether the steps searched so far are the rule's whole window (the core may decide a rule
    violated before its window has passed, when the rest of it can no longer help)."""
    match formula:
        case Always(interval=iv) | Eventually(interval=iv) | Until(interval=iv):
            return iv.hi is not None and window[1] >= iv.hi
    return False


def _where(c: Any, state: ConstraintState, formula: Formula) -> str:
    """Where a rule is decided, in plain words ("violated at step 4", "deadline passes at step 12")."""
    if state == "violated" and c.first_violation is not None:
        return f"violated at step {c.first_violation}"
    if state == "violated" and c.window is not None and _window_passed(formula, c.window):
        return f"can no longer be satisfied: not met in steps {c.window[0]}..{c.window[1]}"
    if state == "violated":
        return "can no longer be satisfied"
    if state == "open":
        hi = formula.interval.hi if isinstance(formula, Always | Eventually) else None
        if isinstance(formula, Eventually) and hi is not None:
            return f"still open · deadline passes at step {hi}"
        if isinstance(formula, Always) and hi is not None:
            return f"still open · must hold until step {hi}"
        return "still open"
    if c.witness is not None:
        return f"met at step {c.witness}"
    return "holds for good"


# -- building entries -----------------------------------------------------------------------------


def entry_from_env(env: bw.BlockWorldEnv | pp.PathEnv) -> EnvEntry:
    """Wrap a generated core environment.

    Args:
        env: A block-world or path-planning environment.
    """
    if isinstance(env, bw.BlockWorldEnv):
        return EnvEntry(env.id, "blockworld", env.level, env, env.formula, env.blocks)
    return EnvEntry(env.id, "pathplanning", env.level, env, env.formula)


def typed_block_entry(bag: str, formula_text: str) -> EnvEntry:
    """A block-world environment the user typed: a bag (``"A B C"``) and an STL formula.

    Args:
        bag: Block labels separated by spaces or commas (or run together).
        formula_text: The specification over the block signals.

    Raises:
        ConfigError: A bad bag, or a formula naming a block not in the bag.
        ParseError: The formula does not parse (with line, column and caret).
    """
    labels = tuple(ch for ch in bag if not ch.isspace() and ch not in ",;-[]")
    bad = [b for b in labels if b not in bw.LABELS]
    if bad:
        raise ConfigError(f"block labels must be single letters A-Z or a-z, got {bad[0]!r}")
    if len(set(labels)) != len(labels):
        raise ConfigError("block labels must be distinct")
    if not bw.MIN_BLOCKS <= len(labels) <= bw.MAX_BLOCKS:
        raise ConfigError(f"a bag holds {bw.MIN_BLOCKS} to {bw.MAX_BLOCKS} blocks, got {len(labels)}")
    formula = parse(formula_text)
    unknown = sorted(set(blocks_named(formula)) - set(labels))
    if unknown:
        raise ConfigError(f"the formula names {', '.join(unknown)}, which is not in the bag")
    blocks = tuple(sorted(labels, key=bw.LABELS.index))
    typed = to_text(formula)
    eid = content_id("bwx", {"blocks": list(blocks), "formula": typed})
    return EnvEntry(eid, "blockworld", "typed", None, formula, blocks, custom=True, typed=typed)


def parse_ascii_map(
    text: str,
) -> tuple[int, int, tuple[int, int], tuple[int, int], tuple[tuple[int, int], ...]]:
    """Read a map drawn in text: ``.`` free, ``#`` obstacle, ``S`` start, ``G`` goal; top row = highest y.

    Returns:
        ``(width, height, start, goal, obstacles)``.

    Raises:
        ConfigError: Ragged rows, unknown characters, or not exactly one ``S`` and one ``G``.
    """
    rows = [r.strip() for r in text.strip().splitlines() if r.strip()]
    if not rows:
        raise ConfigError("the map is empty: draw it with . # S G, one row a line")
    width, height = len(rows[0]), len(rows)
    start = goal = None
    obstacles = []
    for j, row in enumerate(rows):
        if len(row) != width:
            raise ConfigError(f"map row {j + 1} has {len(row)} cells, the first row has {width}")
        y = height - 1 - j
        for x, ch in enumerate(row):
            if ch == "S":
                if start is not None:
                    raise ConfigError("the map has two starts (S)")
                start = (x, y)
            elif ch == "G":
                if goal is not None:
                    raise ConfigError("the map has two goals (G)")
                goal = (x, y)
            elif ch == "#":
                obstacles.append((x, y))
            elif ch != ".":
                raise ConfigError(f"map row {j + 1}, column {x + 1}: unknown cell {ch!r} (use . # S G)")
    if start is None or goal is None:
        raise ConfigError("the map needs one start (S) and one goal (G)")
    return width, height, start, goal, tuple(sorted(obstacles))


def typed_path_entry(map_text: str, formula_text: str) -> EnvEntry:
    """A path-planning environment the user typed: an ASCII map and an STL formula over x and y.

    Args:
        map_text: See :func:`parse_ascii_map`.
        formula_text: The specification; it may only read the signals ``x`` and ``y``.

    Raises:
        ConfigError: A bad map, an unreachable goal, or a formula reading other signals.
        ParseError: The formula does not parse.
    """
    width, height, start, goal, obstacles = parse_ascii_map(map_text)
    formula = parse(formula_text)
    extra = sorted(set(blocks_named(formula)) - {"x", "y"})
    if extra:
        raise ConfigError(f"a path formula reads only x and y, this one also reads {', '.join(extra)}")
    t_min = pp.shortest_distance(width, height, start, goal, obstacles)
    if t_min is None:
        raise ConfigError("the goal cannot be reached from the start on this map")
    horizon = max(pp.MAX_TG, t_min)
    env = pp.PathEnv(
        width=width,
        height=height,
        start=start,
        goal=goal,
        obstacles=obstacles,
        t_min=t_min,
        t_g=horizon,
        lo=0,
        hi=horizon,
        level="typed",
    )
    typed = to_text(formula)
    eid = content_id("ppx", {"map": env.model_dump(mode="json", exclude={"id", "spec"}), "formula": typed})
    # The drawn map is part of the specification: bounds, every obstacle and the goal.
    parts = tuple(dict.fromkeys([*conjuncts(formula), *pp.spec_constraints(env)]))
    checked = And(parts) if len(parts) > 1 else parts[0]
    return EnvEntry(eid, "pathplanning", "typed", env, checked, custom=True, typed=typed)


def entry_from_json(obj: dict[str, Any]) -> EnvEntry:
    """Rebuild an entry from :meth:`EnvEntry.to_json` (or a core environment's JSON).

    Raises:
        ConfigError: The object is not an environment.
    """
    from pydantic import ValidationError

    from safenet_core.scoring import env_from_json

    try:
        if obj.get("custom"):
            if obj.get("task") == "blockworld":
                return typed_block_entry(" ".join(obj["blocks"]), obj["formula"])
            m = pp.PathEnv.model_validate(obj["map"])
            e = typed_path_entry(_map_to_ascii(m), obj["formula"])
            return e
        return entry_from_env(env_from_json(obj))
    except (KeyError, TypeError, ValidationError) as e:
        raise ConfigError(f"not an environment: {e}") from None


def _map_to_ascii(env: pp.PathEnv) -> str:
    rows = []
    obstacles = env.obstacle_set
    for y in range(env.height - 1, -1, -1):
        row = ""
        for x in range(env.width):
            c = (x, y)
            row += (
                "S"
                if c == tuple(env.start)
                else "G"
                if c == tuple(env.goal)
                else "#"
                if c in obstacles
                else "."
            )
        rows.append(row)
    return "\n".join(rows)
