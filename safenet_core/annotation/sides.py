"""One plan source's side of a comparison: its verdict and the steps that can be shown.

A *side* is what the workbench's Replay tab and a published figure show of one plan for one
environment: the source's name, the core's verdict of the whole plan, and its *valid prefix*
(an invalid plan shows why and the steps before the first illegal one). The workbench builds
sides from every kind of source it knows (plan files, model sources, the planner, goldens);
``safenet plans figure`` builds them from plan files and the planner. Both go through
:func:`plan_side` or :func:`steps_side`, so the verdict is the core's in both.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.tasks import Scene
from safenet_core.tasks.entries import EnvEntry, Step

__all__ = ["PlanSide", "as_steps", "is_path", "plan_side", "start_steps", "steps_side", "valid_prefix"]


@dataclass(frozen=True)
class PlanSide:
    """One plan source's side of a comparison.

    Attributes:
        source: Where the plan came from.
        verdict: The core's verdict of the whole plan.
        steps: The valid prefix to show (cells from step 0, blocks bottom first, or one path per
            robot).
        note: Why the plan is invalid (``""`` otherwise).
    """

    source: str
    verdict: Verdict
    steps: tuple[Step, ...]
    note: str = ""

    @property
    def label(self) -> str:
        """``source: status`` (with the reason for an invalid plan)."""
        text = f"{self.source}: {self.verdict.status}"
        return f"{text} ({self.note})" if self.note else text

    def at(self, t: int) -> tuple[Step, ...]:
        """What is shown at time ``t``: the stack of the first t blocks, the path up to step t, or
        (several robots) every robot's path up to step t."""
        if not self.steps:
            return ()
        if is_path(self.steps[0]):
            return tuple(p[: t + 1] for p in self.steps)
        return self.steps[: t + 1] if isinstance(self.steps[0], tuple) else self.steps[:t]


def is_path(step: Step) -> bool:
    """Whether a step is one robot's whole path (a plan of several robots), not a cell or a block."""
    return isinstance(step, tuple) and bool(step) and isinstance(step[0], tuple)


def valid_prefix(entry: EnvEntry, steps: Sequence[Step]) -> list[Step]:
    """The longest prefix the domain's rules allow (every prefix is classified in one batch).

    A plan of several robots is cut at one time step for all of them.

    Args:
        entry: The environment.
        steps: The plan as steps (:func:`as_steps`).
    """
    steps = list(steps)
    if steps and is_path(steps[0]):
        longest = max(len(p) for p in steps)
        cuts = [[p[: k + 1] for p in steps] for k in range(longest)]
        statuses = entry.final_statuses(cuts)
        k = statuses.index("invalid") if "invalid" in statuses else longest
        return [p[:k] for p in steps] if k else []
    statuses = entry.final_statuses([steps[: k + 1] for k in range(len(steps))])
    return steps[: statuses.index("invalid")] if "invalid" in statuses else steps


def _cell(c: Sequence[int]) -> tuple[int, int]:
    return (int(c[0]), int(c[1]))


def as_steps(scene: Scene, plan: Sequence[Any]) -> list[Step]:
    """A parsed plan as steps: labels stay, cells become integer pairs.

    A grid with several agents keeps one path per agent (a tuple of cells each).

    Args:
        scene: The environment's scene.
        plan: The plan (a task's parsed plan, or a trajectory read from a session).
    """
    if scene.kind == "grid" and len(scene.agents) > 1:
        return [tuple(_cell(c) for c in path) for path in plan]
    return [s if isinstance(s, str) else _cell(s) for s in plan]


def start_steps(scene: Scene) -> list[Step]:
    """Where a grid plan that shows nothing stands: every agent at its start."""
    if scene.kind != "grid":
        return []
    if len(scene.agents) == 1:
        return [scene.agents[0].start]
    return [(a.start,) for a in scene.agents]


def steps_side(entry: EnvEntry, source: str, steps: Sequence[Any]) -> PlanSide:
    """The side of a plan given as steps (a planner's plan, a saved golden trajectory).

    Args:
        entry: The environment.
        source: Its source's name.
        steps: The plan.
    """
    shown = as_steps(entry.scene, steps)
    return PlanSide(source, entry.verdict(shown), tuple(shown))


def plan_side(entry: EnvEntry, source: str, text: str) -> PlanSide:
    """The side of a model's raw answer: the task's verdict of the text and its valid prefix.

    Args:
        entry: A generated environment.
        source: Its source's name.
        text: The raw model output.

    Raises:
        ConfigError: A typed environment (plan files answer generated environments only).
    """
    if entry.custom or entry.env is None:
        raise ConfigError("plan files answer generated environments only")
    task = entry.domain
    verdict = task.classify(entry.env, text)
    scene = entry.scene
    plan = task.parse(text).plan
    prefix = valid_prefix(entry, as_steps(scene, plan or ())) or start_steps(scene)
    note = (verdict.reason or "") if verdict.status == "invalid" else ""
    return PlanSide(source, verdict, tuple(prefix), note)
