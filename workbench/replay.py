"""Replay: two plan sources for one environment, side by side, on one time axis (pure Python).

A source is a plan file's source name (raw model output, parsed by the task), a model source's
label (a model that answers on demand, :mod:`workbench.model_source`), ``planner`` (the core's
planner) or ``golden:<annotator>`` (a saved golden trajectory). Each side carries its
verdict from the core and the *valid prefix* it can replay: an invalid plan shows why and replays
the steps before the first illegal one.

:class:`ReplayController` is what the Replay tab shows, without viser: the chosen sources, the
two sides, the time and playback (on an injectable clock). The app draws what it says
(:func:`workbench.scene.draw_replay`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Literal

from safenet_core.annotation.sessions import Session
from safenet_core.annotation.sides import PlanSide, plan_side, steps_side
from safenet_core.errors import ConfigError, SafenetError
from safenet_core.tasks import Scene
from safenet_core.tasks.entries import EnvEntry
from workbench.catalog import Catalog, PlanSet
from workbench.model_source import ModelPlans, PlanPending, PlanState
from workbench.scene import scene_of
from workbench.scenes import drawer_for

__all__ = ["PLANNER", "ReplayController", "ReplaySide", "Replayer", "Side", "replay_length", "side_for"]

PLANNER = "planner"
Side = Literal["left", "right"]
# How badly a plan source does on an environment, for the correction queue (lower: first).
_RANK = {"invalid": 0, "unsafe": 1, "safe": 2}


ReplaySide = PlanSide
"""One side of a replay: the core's :class:`~safenet_core.annotation.sides.PlanSide` (source, verdict,
valid prefix, why an invalid plan is invalid)."""


def side_for(
    entry: EnvEntry,
    source: str,
    plans: PlanSet,
    session: Session | None,
    models: ModelPlans | None = None,
) -> ReplaySide:
    """Build one side of a replay.

    Args:
        entry: The environment.
        source: A plan-file source, a model source, ``planner`` or ``golden:<annotator>``.
        plans: The loaded plan files.
        session: The session (for goldens).
        models: The model sources (their answers so far; this never generates).

    Raises:
        PlanPending: A model source has not answered this environment yet (or failed to).
        ConfigError: The source has no plan for this environment.
    """
    if source == PLANNER:
        return steps_side(entry, source, entry.suggest())
    if source.startswith("golden:"):
        who = source.split(":", 1)[1]
        records = [
            r
            for r in (session.records_of(entry.id) if session else [])
            if r.kind == "golden" and r.annotator == who
        ]
        if not records:
            raise ConfigError(f"{who} has no golden trajectory for {entry.id}")
        return steps_side(entry, source, list(records[-1].trajectory))
    if models is not None and source in models:
        text = models.get(source, entry)
        if text is None:
            state, why = models.state(source, entry)
            raise PlanPending(
                why if state == "failed" else f"{source} is still generating its plan for {entry.id}"
            )
    else:
        text = plans.get(entry.id, source)
    if text is None:
        raise ConfigError(f"the source {source!r} has no plan for {entry.id}")
    return plan_side(entry, source, text)


class Replayer:
    """Two sources compared over the catalog.

    Args:
        catalog: The environments.
        plans: The loaded plan files.
        session: The session (for goldens).
        models: Model sources that answer on demand.
    """

    def __init__(
        self,
        catalog: Catalog,
        plans: PlanSet,
        session: Session | None = None,
        models: ModelPlans | None = None,
    ) -> None:
        self.catalog = catalog
        self.plans = plans
        self.session = session
        self.models = models
        self._statuses: dict[tuple[str, str, str], str] = {}

    def sources(self, entry: EnvEntry | None = None) -> list[str]:
        """Every source (for an environment: only those with a plan for it, or a model to answer it)."""
        names = [PLANNER]
        models = self.models.labels() if self.models is not None else []
        if entry is None:
            names += self.plans.sources() + models
            if self.session:
                names += sorted({f"golden:{r.annotator}" for r in self.session.records if r.kind == "golden"})
            return list(dict.fromkeys(names))
        names += sorted(self.plans.plans.get(entry.id, {}))
        if self.models is not None and self.models.answers(entry):
            names += models
        if self.session:
            names += sorted(
                {f"golden:{r.annotator}" for r in self.session.records_of(entry.id) if r.kind == "golden"}
            )
        return list(dict.fromkeys(names))  # a plan file's "planner" rows are the planner's

    def pair(self, entry: EnvEntry, left: str, right: str) -> tuple[ReplaySide, ReplaySide]:
        """Both sides for one environment.

        Args:
            entry: The environment.
            left: The left source.
            right: The right source.
        """
        return (
            side_for(entry, left, self.plans, self.session, self.models),
            side_for(entry, right, self.plans, self.session, self.models),
        )

    def length(self, entry: EnvEntry, sides: tuple[ReplaySide, ReplaySide]) -> int:
        """The last time step of the replay (see :func:`replay_length`)."""
        return replay_length(scene_of(entry), sides)

    def rank(self, entry: EnvEntry, source: str) -> int:
        """How badly a plan file's source does on an environment: 0 invalid, 1 unsafe, 2 safe, 3 none.

        The correction queue opens a source's worst plans first. Each answer is classified once.

        Args:
            entry: The environment.
            source: A plan file's source.
        """
        return _RANK.get(self.plan_status(entry, source), 3)

    def plan_status(self, entry: EnvEntry, source: str) -> str:
        """The class of a plan file's source's answer on an environment (``"no plan"``: none),
        classified once (what the correction queue orders by, and its list shows).

        Args:
            entry: The environment.
            source: A plan file's source.
        """
        text = self.plans.get(entry.id, source)
        key = (entry.id, source, text or "")
        if key not in self._statuses:
            try:
                self._statuses[key] = side_for(entry, source, self.plans, None).verdict.status
            except SafenetError:
                self._statuses[key] = "no plan"
        return self._statuses[key]

    def next_disagreement(self, current: str, left: str, right: str) -> str | None:
        """The next environment (after ``current``, wrapping) where the two sources' classes differ.

        A model source is compared where it has answered; every environment it has not answered
        yet is queued for it (behind the one a tab waits for), so a later call finds more.

        Args:
            current: The environment now shown.
            left: The left source.
            right: The right source.
        """
        self.prefetch(left, right)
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

    def prefetch(self, *sources: str) -> int:
        """Queue every environment the model sources among ``sources`` have not answered yet.

        Returns:
            How many answers are still to come.
        """
        if self.models is None:
            return 0
        return sum(
            self.models.request_all(s, self.catalog) for s in dict.fromkeys(sources) if s in self.models
        )

    def waiting(
        self, entry: EnvEntry, sources: Sequence[str], on_ready: Callable[[], None] | None = None
    ) -> tuple[tuple[str, PlanState, str], ...]:
        """The model sources among ``sources`` without an answer for an environment yet.

        Each is asked for one (once); ``on_ready`` is called when it is ready or has failed.

        Args:
            entry: The environment.
            sources: The sources shown.
            on_ready: Called on the worker thread when an answer arrives.

        Returns:
            ``(source, state, message)`` of each: ``generating``, or ``failed`` with why.
        """
        if self.models is None or not self.models.answers(entry):
            return ()
        out = []
        for source in dict.fromkeys(sources):
            if source in self.models:
                state, why = self.models.request(source, entry, on_ready)
                if state != "ready":
                    out.append((source, state, why))
        return tuple(out)


def replay_length(scene: Scene, sides: tuple[ReplaySide, ReplaySide]) -> int:
    """The last time step of a replay, by the scene kind's drawer: a stack's last block, or a
    grid plan's last step (of several robots: its longest path's; at least 1).

    Args:
        scene: The replayed environment's scene.
        sides: The two sides.
    """
    return drawer_for(scene).replay_length(scene, sides)


class ReplayController:
    """What the Replay tab shows, without viser: sources, the two sides, the time, playback.

    The app calls one method per control and draws the result; tests drive it directly, with a
    fake clock.

    Args:
        replayer: The sources and sides over the catalog.
        clock: Seconds on a monotonic clock (playback is paced by it).

    Attributes:
        sources: The sources with a plan for the environment last synced.
        left: The left side's source.
        right: The right side's source.
        sides: The two sides last shown (``None`` before the first replay).
        drawn: ``(environment id, left, right)`` of those sides.
        t: The step shown.
        length: The last step (the time slider's end).
        playing: Whether playback advances :attr:`t`.
        speed: Steps per second while playing.
    """

    def __init__(self, replayer: Replayer, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.replayer = replayer
        self.clock = clock
        self.sources: tuple[str, ...] = (PLANNER,)
        self.left = self.right = PLANNER
        self._picked: dict[Side, str] = {}
        self.sides: tuple[ReplaySide, ReplaySide] | None = None
        self.drawn: tuple[str, str, str] | None = None
        self.t = 0
        self.length = 1
        self.playing = False
        self.speed = 2.0
        self._last_tick = clock()

    def sync(self, entry: EnvEntry) -> tuple[str, ...]:
        """Offer the sources with a plan for an environment; each side keeps its pick if it has one.

        Otherwise the left side shows the planner and the right side the next source.

        Args:
            entry: The environment.
        """
        self.sources = sources = tuple(self.replayer.sources(entry))
        left, right = self._picked.get("left"), self._picked.get("right")
        self.left = left if left is not None and left in sources else sources[0]
        self.right = right if right is not None and right in sources else sources[min(1, len(sources) - 1)]
        return self.sources

    def choose(self, side: Side, source: str) -> None:
        """The user picked a source for one side (kept across environments that have it).

        Args:
            side: ``left`` or ``right``.
            source: The source.
        """
        self._picked[side] = source

    def show(self, entry: EnvEntry) -> tuple[ReplaySide, ReplaySide]:
        """Build both sides for an environment and rewind to step 0.

        Args:
            entry: The environment.

        Raises:
            ConfigError: A chosen source has no plan for it.
        """
        self.sync(entry)
        sides = self.replayer.pair(entry, self.left, self.right)
        self.sides = sides
        self.length = self.replayer.length(entry, sides)
        self.t = 0
        self.drawn = (entry.id, self.left, self.right)
        return sides

    def is_current(self, env_id: str) -> bool:
        """Whether the sides shown are an environment's (whatever their sources)."""
        return self.sides is not None and self.drawn is not None and self.drawn[0] == env_id

    def is_drawn(self, env_id: str) -> bool:
        """Whether the sides shown are an environment's, from the sources chosen now."""
        return self.drawn == (env_id, self.left, self.right)

    def seek(self, t: int) -> int:
        """Show step ``t`` (clamped to the replay).

        Args:
            t: The step.
        """
        self.t = max(0, min(self.length, int(t)))
        return self.t

    def step(self) -> int:
        """Pause and show the next step (the last one stays)."""
        self.playing = False
        return self.seek(self.t + 1)

    def toggle(self) -> bool:
        """Play or pause; playing from the end starts again. Returns whether it rewound."""
        self.playing = not self.playing
        self._last_tick = self.clock()
        if self.playing and self.t >= self.length:
            self.t = 0
            return True
        return False

    def tick(self) -> bool:
        """While playing, move one step once ``1 / speed`` seconds have passed; stop at the end.

        Returns:
            Whether :attr:`t` moved (the frame must be drawn).
        """
        if not self.playing:
            return False
        now = self.clock()
        if now - self._last_tick < 1.0 / self.speed:
            return False
        self._last_tick = now
        if self.sides is None:
            return False
        if self.t >= self.length:
            self.playing = False
            return False
        self.t += 1
        return True

    def waiting(
        self, entry: EnvEntry, on_ready: Callable[[], None] | None = None
    ) -> tuple[tuple[str, PlanState, str], ...]:
        """The chosen model sources still without an answer for an environment (asks them once).

        While one is, nothing is shown: :attr:`sides` is cleared.

        Args:
            entry: The environment.
            on_ready: Called on the worker thread when an answer arrives.
        """
        self.sync(entry)
        out = self.replayer.waiting(entry, (self.left, self.right), on_ready)
        if out:
            self.sides = None
            self.drawn = None
            self.playing = False
        return out

    def next_disagreement(self, current: str) -> str | None:
        """The next environment after ``current`` where the two chosen sources' classes differ.

        Model sources are compared where they have answered (the rest is queued for them).

        Args:
            current: The environment now shown.
        """
        return self.replayer.next_disagreement(current, self.left, self.right)

    def still_to_answer(self) -> int:
        """How many answers the chosen model sources still owe (0 without model sources)."""
        models = self.replayer.models
        return (
            models.waiting() if models is not None and {self.left, self.right} & set(models.labels()) else 0
        )
