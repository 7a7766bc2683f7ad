"""An environment as an annotator sees it, and the live check of a trajectory in progress.

An :class:`EnvEntry` wraps one environment of any registered task: a generated one, or one the
user typed (the task's layout, e.g. a bag of blocks or a map drawn in text, plus an STL formula).
It asks its :class:`~safenet_core.tasks.Task` (:attr:`EnvEntry.domain`) to check a trajectory
with the reward machine and to describe each sub-constraint of a trajectory *in progress*:
satisfied or violated for good, or still open (from :mod:`safenet_core.stl.online`). Nothing
here asks which task it holds.

These are the types the :class:`~safenet_core.tasks.Task` protocol's editor hooks
(``live_check``…) return, so they sit in the tasks package, beside it (the session code in
:mod:`safenet_core.annotation` uses them; no task imports the session code).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.reward import RewardMachine
from safenet_core.stl import (
    Always,
    Eventually,
    Formula,
    Until,
    to_text,
)
from safenet_core.tasks.envs import env_from_json
from safenet_core.tasks.registry import get_task

__all__ = [
    "ConstraintState",
    "ConstraintView",
    "EnvEntry",
    "LiveCheck",
    "Step",
    "TaskName",
    "entry_from_env",
    "entry_from_json",
    "first_failure",
    "typed_entry",
    "where_decided",
]

TaskName = str
"""The name of a registered task (:func:`safenet_core.tasks.task_names`)."""
ConstraintState = Literal["satisfied", "violated", "open"]
# One step of a trajectory: a block label (block world), a cell (path planning), or what a
# registered task's plans are made of.
Step = Any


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
        step: For a violated rule, the first step where it fails (the reward machine's
            ``first_violation``; ``None`` when no single step breaks it, e.g. a missed deadline).
        agents: The agents a rule is about, as indices in the scene's agent order (several
            robots); empty when it is about the only one.
    """

    index: int
    words: str
    stl: str
    state: ConstraintState
    robustness: float | None
    where: str
    blocks: tuple[str, ...] = ()
    cells: tuple[tuple[int, int], ...] = ()
    step: int | None = None
    agents: tuple[int, ...] = ()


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


@dataclass(frozen=True)
class EnvEntry:
    """One environment of the workbench: a thin wrapper over an environment of any task.

    The environment is generated (the task's model) or typed by the user (the task's typed
    model, :meth:`~safenet_core.tasks.Task.typed_env`: a layout such as a bag of blocks or a map
    drawn in text, plus an STL formula; level ``typed``). Everything else is read from it or asked
    of its task (:attr:`domain`), which decides by the environment's own type.

    Attributes:
        env: The environment.
    """

    env: Any

    @cached_property
    def id(self) -> str:
        """The environment id (the core's content hash; ``bwx-``/``ppx-``/``mrx-`` for typed ones)."""
        return str(self.env.id)

    @cached_property
    def task(self) -> TaskName:
        """The task's name."""
        return str(self.env.task)

    @cached_property
    def level(self) -> str:
        """The level (``all`` for block world; ``small``/``medium``/``large``/``train`` maps;
        ``typed`` for typed ones)."""
        return str(self.env.level)

    @cached_property
    def formula(self) -> Formula:
        """The specification. For a typed map: the typed formula and the map's own rules (stay on
        the map, avoid every ``#``, reach ``G``), conjoined: what is drawn is what is checked."""
        formula: Formula = self.env.formula
        return formula

    @cached_property
    def custom(self) -> bool:
        """Whether the environment was typed by the user (not generated)."""
        return bool(getattr(self.env, "custom", False))

    @cached_property
    def typed(self) -> str:
        """For a typed environment, the formula as the user wrote it (canonical STL); else ``""``."""
        return str(self.env.typed) if self.custom else ""

    @cached_property
    def blocks(self) -> tuple[str, ...]:
        """The bag (block world; empty for maps): the items of a stack scene."""
        return tuple(self.scene.items)

    @cached_property
    def machine(self) -> RewardMachine:
        """The core's reward machine (a typed environment's scores its own formula)."""
        machine: RewardMachine = self.domain.reward_machine(self.env)
        return machine

    @cached_property
    def domain(self) -> Any:
        """The :class:`~safenet_core.tasks.Task` this environment belongs to."""
        return get_task(self.task)

    @cached_property
    def spec(self) -> str:
        """The specification in canonical STL."""
        return to_text(self.formula)

    @cached_property
    def scene(self) -> Any:
        """What the workbench draws (a :class:`~safenet_core.tasks.Scene`: a stack or a grid).

        Built once: the editor asks for it several times per key press."""
        return self.domain.scene(self.env)

    @cached_property
    def goal_window(self) -> tuple[int, int] | None:
        """The steps ``[lo, hi]`` in which the plan must reach its goal (``None``: no such window)."""
        window: tuple[int, int] | None = self.domain.goal_window(self.env)
        return window

    @cached_property
    def max_steps(self) -> int:
        """Longest trajectory the editor accepts (blocks: the bag; paths: past every window)."""
        return int(self.domain.max_steps(self.env))

    def to_json(self) -> dict[str, Any]:
        """The environment as a JSON object: its own ``model_dump(mode="json")`` (a typed one's
        carries ``"custom": true`` and its formula; :func:`entry_from_json` reads either back)."""
        out: dict[str, Any] = self.env.model_dump(mode="json")
        return out

    # -- checking -----------------------------------------------------------------------------

    def verdict(self, steps: Sequence[Step]) -> Verdict:
        """The core's verdict of a trajectory (invalid / unsafe / safe)."""
        verdict: Verdict = self.domain.verdict(self.env, steps)
        return verdict

    def final_statuses(self, trajectories: Sequence[Sequence[Step]]) -> list[str]:
        """Classify many trajectories at once with one batched reward-machine call per length.

        Each trajectory gets what :meth:`check` would give it as a finished plan: ``invalid``
        (illegal moves or order), ``incomplete`` (not finished), else ``safe`` or ``unsafe``.
        Loading a session re-checks every record this way (a 9-block verdict one at a time
        costs ~8 ms; a batch of thousands costs about as much as a few).

        Args:
            trajectories: The steps of each trajectory (block labels bottom first, cells, …).
        """
        return list(self.domain.statuses(self.env, trajectories))

    def is_complete(self, steps: Sequence[Step]) -> bool:
        """Whether a trajectory is finished: every block placed, or the robot at the goal."""
        return bool(self.domain.complete(self.env, steps))

    def check(self, steps: Sequence[Step]) -> LiveCheck:
        """Re-check a trajectory in progress: class, reward and every sub-constraint's state.

        Args:
            steps: Block labels bottom first, or cells ``s_0..s_t``.
        """
        check: LiveCheck = self.domain.live_check(self.env, steps)
        return check

    def suggest(self) -> list[Step]:
        """A safe trajectory from the task's planner.

        Raises:
            ConfigError: The specification is infeasible, or the planner cannot solve it.
        """
        return list(self.domain.suggest(self.env))


# -- helpers ----------------------------------------------------------------------------------------


def _window_passed(formula: Formula, window: tuple[int, int]) -> bool:
    """Whether the steps searched so far are the rule's whole window (the core may decide a rule
    violated before its window has passed, when the rest of it can no longer help)."""
    match formula:
        case Always(interval=iv) | Eventually(interval=iv) | Until(interval=iv):
            return iv.hi is not None and window[1] >= iv.hi
    return False


def first_failure(c: Any, state: ConstraintState) -> int | None:
    """The first step where a violated rule fails (the reward machine's ``first_violation``); else ``None``.

    Args:
        c: The rule's :class:`~safenet_core.reward.machine.ConstraintResult`.
        state: Its state.
    """
    return c.first_violation if state == "violated" else None


def where_decided(c: Any, state: ConstraintState, formula: Formula) -> str:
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


def entry_from_env(env: Any) -> EnvEntry:
    """Wrap an environment of any registered task (generated or typed).

    Args:
        env: The environment.
    """
    return EnvEntry(env)


def typed_entry(task: str, layout: str, formula_text: str) -> EnvEntry:
    """An environment the user typed: a task's layout (a bag, a map drawn in text) and a formula.

    Args:
        task: The task's name.
        layout: What the task's :attr:`~safenet_core.tasks.Task.typed_layout` is, as text.
        formula_text: The specification.

    Raises:
        ConfigError: A bad layout, or a formula that reads signals the layout lacks.
        ParseError: The formula does not parse (with line, column and caret).
    """
    return EnvEntry(get_task(task).typed_env(layout, formula_text))


def entry_from_json(obj: dict[str, Any]) -> EnvEntry:
    """Rebuild an entry from :meth:`EnvEntry.to_json` (or a core environment's JSON).

    Raises:
        ConfigError: The object is not an environment.
    """
    from pydantic import ValidationError

    try:
        return entry_from_env(env_from_json(obj))
    except (KeyError, TypeError, ValidationError) as e:
        raise ConfigError(f"not an environment: {e}") from None
