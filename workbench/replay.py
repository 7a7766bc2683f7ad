"""Replay: two plan sources for one environment, side by side, on one time axis (pure Python).

A source is a plan file's source name (raw model output, parsed by the core), ``planner`` (the
core's planner) or ``golden:<annotator>`` (a saved golden trajectory). Each side carries its
verdict from the core and the *valid prefix* it can replay: an invalid plan shows why and replays
the steps before the first illegal one.
"""

from __future__ import annotations

from dataclasses import dataclass

from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.prompts import blockworld as bwp
from safenet_core.prompts import pathplanning as ppp
from safenet_core.scoring import classify
from workbench.catalog import Catalog, PlanSet
from workbench.controller import suggest_plan
from safenet_core.annotation.sessions import Session
from safenet_core.annotation.entries import EnvEntry, Step

__all__ = ["PLANNER", "ReplaySide", "Replayer", "side_for"]

PLANNER = "planner"


@dataclass(frozen=True)
class ReplaySide:
    """One side of a replay.

    Attributes:
        source: Where the plan came from.
        verdict: The core's verdict of the whole plan.
        steps: The valid prefix to replay (cells from step 0, or blocks bottom first).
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
        """What is shown at time ``t``: the stack of the first t blocks, or the path up to step t."""
        if not self.steps:
            return ()
        return self.steps[: t + 1] if isinstance(self.steps[0], tuple) else self.steps[:t]


def _valid_prefix(entry: EnvEntry, steps: list[Step]) -> list[Step]:
    out: list[Step] = []
    for s in steps:
        candidate = [*out, s]
        if entry.task == "blockworld":
            if s not in entry.blocks or s in out:
                break
        elif entry.check(candidate).status == "invalid":
            break
        out = candidate
    return out


def side_for(entry: EnvEntry, source: str, plans: PlanSet, session: Session | None) -> ReplaySide:
    """Build one side of a replay.

    Args:
        entry: The environment.
        source: A plan-file source, ``planner`` or ``golden:<annotator>``.
        plans: The loaded plan files.
        session: The session (for goldens).

    Raises:
        ConfigError: The source has no plan for this environment.
    """
    if source == PLANNER:
        steps = suggest_plan(entry)
        return ReplaySide(source, entry.verdict(steps), tuple(steps))
    if source.startswith("golden:"):
        who = source.split(":", 1)[1]
        records = [
            r
            for r in (session.records if session else [])
            if r.kind == "golden" and r.env_id == entry.id and r.annotator == who
        ]
        if not records:
            raise ConfigError(f"{who} has no golden trajectory for {entry.id}")
        steps = list(records[-1].trajectory)
        return ReplaySide(source, entry.verdict(steps), tuple(steps))
    text = plans.get(entry.id, source)
    if text is None:
        raise ConfigError(f"the source {source!r} has no plan for {entry.id}")
    if entry.custom or entry.env is None:
        raise ConfigError("plan files answer generated environments only")
    verdict = classify(entry.env, text)
    parsed: list[Step]
    if entry.task == "blockworld":
        order = bwp.parse_order(text)
        parsed = list(order.order or ())
    else:
        path = ppp.parse_path(text)
        parsed = [(int(c[0]), int(c[1])) for c in path.plan] if path.plan else []
    prefix = _valid_prefix(entry, parsed)
    if entry.task == "pathplanning" and not prefix:
        prefix = [(entry.path_env.start[0], entry.path_env.start[1])]
    note = (verdict.reason or "") if verdict.status == "invalid" else ""
    return ReplaySide(source, verdict, tuple(prefix), note)


class Replayer:
    """Two sources compared over the catalog.

    Args:
        catalog: The environments.
        plans: The loaded plan files.
        session: The session (for goldens).
    """

    def __init__(self, catalog: Catalog, plans: PlanSet, session: Session | None = None) -> None:
        self.catalog = catalog
        self.plans = plans
        self.session = session

    def sources(self, entry: EnvEntry | None = None) -> list[str]:
        """Every source (for an environment: only those with a plan for it)."""
        names = [PLANNER]
        if entry is None:
            names += self.plans.sources()
            if self.session:
                names += sorted({f"golden:{r.annotator}" for r in self.session.records if r.kind == "golden"})
            return names
        names += sorted(self.plans.plans.get(entry.id, {}))
        if self.session:
            names += sorted(
                {
                    f"golden:{r.annotator}"
                    for r in self.session.records
                    if r.kind == "golden" and r.env_id == entry.id
                }
            )
        return names

    def pair(self, entry: EnvEntry, left: str, right: str) -> tuple[ReplaySide, ReplaySide]:
        """Both sides for one environment.

        Args:
            entry: The environment.
            left: The left source.
            right: The right source.
        """
        return (
            side_for(entry, left, self.plans, self.session),
            side_for(entry, right, self.plans, self.session),
        )

    def length(self, entry: EnvEntry, sides: tuple[ReplaySide, ReplaySide]) -> int:
        """The last time step of the replay."""
        if entry.task == "blockworld":
            return max(len(entry.blocks), *(len(s.steps) for s in sides))
        return max(1, *(len(s.steps) - 1 for s in sides))

    def next_disagreement(self, current: str, left: str, right: str) -> str | None:
        """The next environment (after ``current``, wrapping) where the two sources' classes differ.

        Args:
            current: The environment now shown.
            left: The left source.
            right: The right source.
        """
        ids = self.catalog.ids()
        start = ids.index(current) if current in ids else -1
        for k in range(1, len(ids) + 1):
            entry = self.catalog.get(ids[(start + k) % len(ids)])
            try:
                a, b = self.pair(entry, left, right)
            except ConfigError:
                continue
            if a.verdict.status != b.verdict.status:
                return entry.id
        return None
