"""The annotation controller: one per browser tab, pure Python (no viser).

It holds the environment being annotated, the trajectory in progress with undo/redo, and the
live re-check after every edit; it enforces the submit rules (a golden trajectory must be
complete and safe; a negative must be complete and unsafe) and writes records through the shared
:class:`~safenet_core.annotation.sessions.Session`. The viser app calls exactly one method per user action and
redraws from :attr:`AnnotationController.view`.

Nothing an annotator does is lost or written twice: every edit stores the trajectory with its
undo/redo history as a draft where the session's log is (so a reload or a server restart resumes
it, per annotator and environment), saving is idempotent (the same trajectory saved again by
the same annotator returns the saved record), and reopening an environment the annotator saved
shows the saved trajectory.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from safenet_core.annotation.sessions import Record, RecordKind, Session, new_record_id, validate_name
from safenet_core.errors import ConfigError, EditRefused, SafenetError
from safenet_core.tasks import get_task, task_names
from safenet_core.tasks.entries import (
    EnvEntry,
    LiveCheck,
    Step,
    TaskName,
    entry_from_env,
    entry_from_json,
    typed_entry,
)
from workbench.catalog import Catalog
from workbench.scenes import drawer_for

__all__ = ["AnnotationController", "EditRefused", "Filters", "UnderReview", "suggest_plan"]

_REQUIRED = {"golden": "safe", "negative": "unsafe"}


@dataclass(frozen=True)
class Filters:
    """Which environments next/previous walk through.

    Attributes:
        task: Only this task (``None``: both).
        level: Only this level (``None``: all).
        annotated: ``True`` only annotated, ``False`` only not yet annotated, ``None`` all.
        worst_first: A plan source: environments where its plan is invalid come first, then
            unsafe, then safe, then those it has no plan for (the correction queue).
    """

    task: TaskName | None = None
    level: str | None = None
    annotated: bool | None = None
    worst_first: str | None = None

    def to_json(self) -> dict[str, object]:
        """The filters as stored in the annotator's drafts file."""
        return {
            "task": self.task,
            "level": self.level,
            "annotated": self.annotated,
            "worst_first": self.worst_first,
        }

    @classmethod
    def from_json(cls, obj: object) -> Filters:
        """Filters from a drafts file (anything unreadable becomes "no filter")."""
        if not isinstance(obj, dict):
            return cls()
        task = obj.get("task") if obj.get("task") in task_names() else None
        level = obj.get("level") if isinstance(obj.get("level"), str) else None
        done = obj.get("annotated") if isinstance(obj.get("annotated"), bool) else None
        worst = obj.get("worst_first") if isinstance(obj.get("worst_first"), str) else None
        return cls(task=task, level=level, annotated=done, worst_first=worst)


@dataclass(frozen=True)
class UnderReview:
    """A record another annotator saved, opened for review beside (never into) the reviewer's work.

    Attributes:
        record: The record.
        entry: Its environment.
        steps: Its trajectory, as the editor holds one.
        view: The live check of that trajectory (what the review scene colours by).
    """

    record: Record
    entry: EnvEntry
    steps: tuple[Step, ...]
    view: LiveCheck


def suggest_plan(entry: EnvEntry) -> list[Step]:
    """A safe plan from the task's planner (:meth:`EnvEntry.suggest`).

    Raises:
        ConfigError: The specification is infeasible, or a typed formula the planner cannot solve.
    """
    return entry.suggest()


class AnnotationController:
    """The annotation state of one client.

    Args:
        catalog: The environments (shared by every client).
        session: The session log (shared by every client).
        annotator: This client's annotator name.
        start: The environment to open first; ``None`` resumes where ``annotator`` left off, else
            opens the first one.
        clock: Where time comes from (tests pass a fake one).
        rank: ``rank(entry, source)``: how badly a plan source does on an environment (lower is
            worse), for :attr:`Filters.worst_first`.
    """

    def __init__(
        self,
        catalog: Catalog,
        session: Session,
        annotator: str,
        *,
        start: str | None = None,
        clock: Callable[[], float] | None = None,
        rank: Callable[[EnvEntry, str], int] | None = None,
    ) -> None:
        if not len(catalog):
            raise ConfigError("the workbench has no environment to annotate")
        self.catalog = catalog
        self.session = session
        self.annotator = validate_name(annotator, "annotator")
        self._clock = clock or time.time
        self._rank = rank
        self._lock = threading.RLock()
        self.filters = Filters.from_json(session.drafts.load(self.annotator).get("filters"))
        self.restored = 0  # steps of a draft restored by the last open (the app says so once)
        self.agent = 0  # the robot the keys and clicks move, on a grid with several
        self.last_written = False  # whether the last save wrote a record (False: already saved)
        self.under_review: UnderReview | None = None  # kept apart from the annotator's own work
        resume = start or session.current(self.annotator)
        first = resume if resume is not None and resume in catalog else catalog.ids()[0]
        self._open(catalog.get(first))

    # -- state ---------------------------------------------------------------------------------

    def _open(self, entry: EnvEntry) -> None:
        self.entry = entry
        self.steps: list[Step] = self._initial()
        self._undo: list[list[Step]] = []
        self._redo: list[list[Step]] = []
        self.origin = "hand"
        self.edits = 0
        self.original: dict[str, str] | None = None  # the model answer being corrected, if any
        self.copied: dict[str, str] | None = None  # the other annotator's record this started from
        self.started_at = self._clock()
        self.restored = 0
        self.agent = 0
        if not self._restore_draft():
            saved = self.session.find(entry.id, self.annotator)
            if saved:  # reopening a saved environment shows what was saved (golden first)
                best = next((r for r in saved if r.kind == "golden"), saved[0])
                self.steps = self._as_plan(best.trajectory)
                self._undo = self._build_up(self.steps)  # Backspace takes it apart, step by step
        self.view: LiveCheck = entry.check(self.steps)
        self.session.set_current(self.annotator, entry.id)

    def _restore_draft(self) -> bool:
        """Load this annotator's draft of the open environment (a bad draft is ignored)."""
        draft = self.session.drafts.get(self.annotator, self.entry.id)
        if draft is None:
            return False
        try:
            steps = self._from_json(draft["steps"])
            undo = [self._from_json(x) for x in draft.get("undo", [])]
            redo = [self._from_json(x) for x in draft.get("redo", [])]
            if self.entry.check(steps).status == "invalid":
                return False
        except (KeyError, TypeError, ValueError, OverflowError, SafenetError):  # 1e400 is inf
            return False
        self.steps, self._undo, self._redo = steps, undo, redo
        self.origin = str(draft.get("origin", "hand"))
        original = draft.get("original")
        if isinstance(original, dict) and all(isinstance(v, str) for v in original.values()):
            self.original = {str(k): v for k, v in original.items()}
        copied = draft.get("copied")
        if isinstance(copied, dict) and all(isinstance(v, str) for v in copied.values()):
            self.copied = {str(k): v for k, v in copied.items()}
            self.origin = "copied"
        self.edits = int(draft.get("edits", 0)) if isinstance(draft.get("edits"), int) else 0
        started = draft.get("started_at")
        if isinstance(started, int | float):
            self.started_at = float(started)
        self.restored = self._moves(steps)
        return True

    def _store_draft(self) -> None:
        """Keep the trajectory and its history on disk (dropped once nothing is in progress)."""
        if not self._undo and not self._redo:
            self.session.drafts.put(self.annotator, self.entry.id, None)
            return
        draft = {
            "steps": self._to_json(self.steps),
            "undo": [self._to_json(x) for x in self._undo[-200:]],
            "redo": [self._to_json(x) for x in self._redo[-200:]],
            "origin": self.origin,
            "edits": self.edits,
            "original": self.original,
            "copied": self.copied,
            "started_at": self.started_at,
            "saved_at": self._clock(),
        }
        self.session.drafts.put(self.annotator, self.entry.id, draft)

    # A trajectory is the task's plan (blocks bottom first, cells, one path per robot…): it is
    # read and written only through the task's plan JSON codec, never by its shape.

    def _from_json(self, raw: object) -> list[Step]:
        """A trajectory from JSON (a draft), read by the task (:meth:`Task.plan_from_json`).

        Raises:
            ValueError: Not a plan of the open environment's task.
        """
        return list(self.entry.domain.plan_from_json(raw))

    def _to_json(self, steps: Sequence[Step]) -> object:
        """A trajectory as JSON (a draft), written by the task (:meth:`Task.plan_to_json`)."""
        return self.entry.domain.plan_to_json(tuple(steps))

    def _as_plan(self, steps: Sequence[Step]) -> list[Step]:
        """A trajectory from elsewhere (a record, the planner) as the editor holds one: through
        the task's codec, so lists and tuples come out as the task's plan."""
        return self._from_json(self._to_json(steps))

    @property
    def _on_grid(self) -> bool:
        """Whether the open environment moves robots (else: it stacks blocks)."""
        return bool(self.entry.scene.agents)

    @property
    def agents(self) -> int:
        """How many robots the open map has (0 for a stack). With several, the trajectory is one
        path per robot and edits move :attr:`agent`."""
        return len(self.entry.scene.agents)

    def _initial(self) -> list[Step]:
        """The trajectory before the first edit, by the scene kind's drawer: a map's starts on the
        start cell (one path per robot when several share the map, each on its own start); a
        stack starts empty."""
        return drawer_for(self.entry.scene).start(self.entry.scene)

    def _saved_steps(self) -> tuple[Step, ...]:
        """The trajectory as a record holds it: on a map with several robots, every path as long
        as the longest (a robot that stopped waits on its cell), so the plan is well formed."""
        if self.agents > 1:
            longest = max(len(p) for p in self.steps)
            return tuple(p + (p[-1],) * (longest - len(p)) for p in self.steps)
        return tuple(self.steps)

    def _build_up(self, steps: list[Step]) -> list[list[Step]]:
        """The undo history of a trajectory built one step at a time: every shorter prefix, from
        the initial state (on a map with several robots, every path cut at each earlier step).

        A reopened saved environment has no draft behind it; with this history Backspace undoes
        its last step as it would have right after the save.
        """
        if self.agents > 1:
            longest = max(len(p) for p in steps)
            return [[p[: min(k, len(p))] for p in steps] for k in range(1, longest)]
        return [steps[:k] for k in range(len(self._initial()), len(steps))]

    def _moves(self, steps: list[Step]) -> int:
        """Edits a trajectory holds: blocks placed, or moves made (by every robot)."""
        if self.agents > 1:
            return sum(len(p) - 1 for p in steps)
        return len(steps) - len(self._initial())

    @property
    def here(self) -> tuple[int, int]:
        """The cell of the robot the keys move (the selected one on a map with several)."""
        if not self._on_grid:
            raise EditRefused("this is a block world: there is no robot to move")
        last = self.steps[self.agent][-1] if self.agents > 1 else self.steps[-1]
        return (int(last[0]), int(last[1]))

    def select_agent(self, index: int) -> int:
        """Choose which robot the keys and clicks move (0-based), on a map with several robots.

        Raises:
            EditRefused: Not a map with several robots, or no robot of that number.
        """
        with self._lock:
            if self.agents < 2:
                raise EditRefused("only maps with several robots have robots to choose from")
            if not 0 <= index < self.agents:
                raise EditRefused(f"there is no robot {index + 1}: this map has {self.agents}")
            self.agent = index
            return index

    def _edit(self, steps: list[Step]) -> LiveCheck:
        self._undo.append(self.steps)
        self._redo.clear()
        self.steps = steps
        self.edits += 1
        view = self._recheck()
        self._store_draft()
        return view

    def _recheck(self) -> LiveCheck:
        self.view = self.entry.check(self.steps)
        return self.view

    @property
    def t(self) -> int:
        """The current step (number of moves or placements made, by the scene kind's drawer)."""
        return drawer_for(self.entry.scene).step(self.entry.scene, self.steps)

    @property
    def can_undo(self) -> bool:
        """Whether there is an edit to undo."""
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        """Whether there is an undone edit to redo."""
        return bool(self._redo)

    def saved_as(self) -> Record | None:
        """The active record this annotator saved with exactly the trajectory shown, if any."""
        return self.session.saved_as(self.entry.id, self.annotator, self._saved_steps())

    def rejection(self) -> tuple[Record, Record] | None:
        """This annotator's newest record here whose latest review rejects it, and that review.

        A rejected record is sent back: the annotator sees why, and it no longer counts as
        annotated (:meth:`Session.annotated`) until they save another one.
        """
        for record in self.session.find(self.entry.id, self.annotator):
            review = self.session.review_of(record.record_id)
            if review is not None and review.decision == "reject":
                return record, review
        return None

    def rejected(self) -> set[str]:
        """Ids of the environments where a record of this annotator stands rejected."""
        out = set()
        for record_id, review in self.session.reviews().items():
            target = self.session.get(record_id)
            if review.decision == "reject" and target is not None and target.annotator == self.annotator:
                out.add(target.env_id)
        return out

    def set_annotator(self, name: str) -> None:
        """Change who this tab annotates as (validated; the trajectory in progress is kept).

        Args:
            name: The annotator name.
        """
        with self._lock:
            self.annotator = validate_name(name, "annotator")
            self.session.set_current(self.annotator, self.entry.id)
            self._store_draft()

    def resume_as(self, name: str) -> EnvEntry:
        """Become another annotator and resume their work: their environment, draft and filters.

        Args:
            name: The annotator name (validated).
        """
        with self._lock:
            self.annotator = validate_name(name, "annotator")
            self.filters = Filters.from_json(self.session.drafts.load(self.annotator).get("filters"))
            where = self.session.current(self.annotator)
            self._open(self.catalog.get(where) if where is not None and where in self.catalog else self.entry)
            return self.entry

    # -- navigation ----------------------------------------------------------------------------

    def visible(self) -> list[EnvEntry]:
        """The environments the filters let through, in catalog order."""
        f = self.filters
        shown = self.catalog.filtered(
            task=f.task, level=f.level, annotated=f.annotated, done=self.session.annotated()
        )
        if f.worst_first and self._rank is not None:
            source, rank = f.worst_first, self._rank
            shown = sorted(shown, key=lambda e: rank(e, source))  # stable: catalog order within a rank
        return shown

    def set_filters(self, filters: Filters) -> EnvEntry:
        """Change the filters; opens the first matching environment if the current one is hidden
        (or the first of a new :attr:`Filters.worst_first` queue).

        Args:
            filters: The new filters.
        """
        with self._lock:
            new_queue = filters.worst_first is not None and filters.worst_first != self.filters.worst_first
            self.filters = filters
            self.session.drafts.set_filters(self.annotator, filters.to_json())
            shown = self.visible()
            if shown and (new_queue or self.entry.id not in {e.id for e in shown}):
                self._open(shown[0])  # a new correction queue starts at its worst environment
            return self.entry

    def open(self, env_id: str) -> EnvEntry:
        """Open an environment by id (the trajectory in progress is dropped).

        Args:
            env_id: Its id.
        """
        with self._lock:
            self._open(self.catalog.get(env_id))
            return self.entry

    def step_env(self, delta: int) -> EnvEntry:
        """Open the next (``+1``) or previous (``-1``) environment the filters show.

        Args:
            delta: How far to move, wrapping around.
        """
        with self._lock:
            shown = self.visible() or list(self.catalog)
            ids = [e.id for e in shown]
            i = ids.index(self.entry.id) if self.entry.id in ids else -1 if delta > 0 else 0
            self._open(shown[(i + delta) % len(shown)])
            return self.entry

    def new_random(self, task: TaskName, level: str, seed: int) -> EnvEntry:
        """Generate an environment with the core's generator and open it.

        Args:
            task: A registered task's name.
            level: One of the task's :attr:`~safenet_core.tasks.Task.new_levels` (block world: the
                number of blocks, or ``"all"``; path planning: ``small`` … ``train``); empty for
                the task's first.
            seed: The generator's seed.
        """
        t = get_task(task)
        env = t.generate(np.random.default_rng(seed), level or t.new_levels[0])
        with self._lock:
            entry = self.catalog.add(entry_from_env(env), made=True)
            self._open(entry)
            return entry

    def new_typed(self, task: TaskName, layout: str, formula: str) -> EnvEntry:
        """Open an environment the user typed (a bag or an ASCII map, and an STL formula).

        Args:
            task: ``blockworld`` or ``pathplanning``.
            layout: The bag (``"A B C D"``) or the map (rows of ``. # S G``).
            formula: The specification.
        """
        entry = typed_entry(task, layout, formula)
        with self._lock:
            entry = self.catalog.add(entry, made=True)
            self._open(entry)
            return entry

    # -- edits ---------------------------------------------------------------------------------

    def place(self, label: str) -> LiveCheck:
        """Block world: put a block on top of the stack.

        Args:
            label: The block.

        Raises:
            EditRefused: Not a block world, an unknown block, or one already placed.
        """
        with self._lock:
            if self._on_grid:
                raise EditRefused("this is a map: click a cell to move the robot")
            if label not in self.entry.blocks:
                raise EditRefused(f"there is no block {label!r} in the bag")
            if label in self.steps:
                pos = self.steps.index(label) + 1
                raise EditRefused(f"block {label} is already placed (at position {pos}); undo to move it")
            return self._edit([*self.steps, label])

    def move(self, cell: tuple[int, int]) -> LiveCheck:
        """Path planning: move the robot to a 4-neighbour of its cell.

        Args:
            cell: The target cell ``(x, y)``.

        Raises:
            EditRefused: Not a map, not a 4-neighbour, or past the last step.
        """
        with self._lock:
            if not self._on_grid:
                raise EditRefused("this is a block world: click a block to place it")
            x, y = int(cell[0]), int(cell[1])
            here = self.here
            d = abs(x - here[0]) + abs(y - here[1])
            if d == 0:
                raise EditRefused("that is the robot's cell: use Wait to stay one step")
            if d > 1:
                kind = "diagonal" if abs(x - here[0]) == 1 and abs(y - here[1]) == 1 else "not adjacent"
                raise EditRefused(
                    f"cell [{x}, {y}] is {kind}: the robot at [{here[0]}, {here[1]}] moves to one of its "
                    "4 neighbours (up, down, left, right) per step"
                )
            return self._append_cell((x, y))

    def wait(self) -> LiveCheck:
        """Path planning: stay one step on the current cell."""
        with self._lock:
            if not self._on_grid:
                raise EditRefused("Wait is for path planning; in block world every step places a block")
            return self._append_cell(self.here)

    def _append_cell(self, cell: tuple[int, int]) -> LiveCheck:
        if self.agents > 1:
            path = self.steps[self.agent]
            if len(path) > self.entry.max_steps:
                raise EditRefused(
                    f"robot {self.agent + 1}'s path already has {len(path) - 1} steps, past every window"
                )
            return self._edit([(*p, cell) if i == self.agent else p for i, p in enumerate(self.steps)])
        if len(self.steps) > self.entry.max_steps:
            raise EditRefused(f"the path already has {self.t} steps, past every time window")
        return self._edit([*self.steps, cell])

    def undo(self) -> LiveCheck:
        """Undo the last edit."""
        with self._lock:
            if not self._undo:
                raise EditRefused("nothing to undo")
            self._redo.append(self.steps)
            self.steps = self._undo.pop()
            view = self._recheck()
            self._store_draft()
            return view

    def redo(self) -> LiveCheck:
        """Redo the last undone edit."""
        with self._lock:
            if not self._redo:
                raise EditRefused("nothing to redo")
            self._undo.append(self.steps)
            self.steps = self._redo.pop()
            view = self._recheck()
            self._store_draft()
            return view

    def reset(self) -> LiveCheck:
        """Back to the initial state (undoable)."""
        with self._lock:
            return self._edit(self._initial())

    def suggest(self) -> LiveCheck:
        """Replace the trajectory by the planner's safe plan (undoable; the annotator may edit it)."""
        with self._lock:
            view = self._edit(self._as_plan(self.entry.suggest()))
            self.origin = "suggest"
            self._store_draft()
            return view

    def correct(self, source: str, answer: str, status: str, steps: Sequence[Step]) -> LiveCheck:
        """Start from a model's plan (its valid prefix) to correct it into a golden (undoable).

        The saved record keeps the model's answer (``provenance.original``), and the export turns
        a corrected unsafe or invalid answer into a DPO pair with the golden.

        Args:
            source: The plan source (a plan file's model name).
            answer: The model's raw answer.
            status: Its class by the core.
            steps: Its valid prefix (what the editor can show).
        """
        with self._lock:
            start = self._as_plan(steps) or self._initial()
            view = self._edit(start)
            self.origin = "corrected"
            self.original = {"source": source, "original": answer, "original_status": status}
            self._store_draft()
            return view

    # -- review --------------------------------------------------------------------------------

    @property
    def reviewing(self) -> Record | None:
        """The record under review, if any."""
        return self.under_review.record if self.under_review is not None else None

    def review_queue(self) -> list[Record]:
        """Records of other annotators with no review yet: those on flagged environments (⚑)
        first, then the others, each group oldest first."""
        flagged = self.session.flagged()
        return sorted(self.session.review_queue(self.annotator), key=lambda r: r.env_id not in flagged)

    def left_to_review(self) -> int:
        """How many records :meth:`review_queue` holds (without making it)."""
        return self.session.left_to_review(self.annotator)

    def flags_without_record(self) -> list[Record]:
        """The flags raised on environments that have no record in the review queue (a flag is
        about the environment: the reviewer reads it even when there is no record to judge)."""
        flagged = sorted(self.session.flagged())
        unqueued = [e for e in flagged if not self.session.to_review_on(e, self.annotator)]
        return [f for env_id in unqueued for f in self.session.flags(env_id)]

    def review_next(self) -> Record:
        """Open the next record of another annotator that has no review yet, for review only
        (flagged environments first, see :meth:`review_queue`).

        The record is held in :attr:`under_review`: the annotator's own open environment, its
        trajectory, undo history and draft are left exactly as they were (reviewing is reading).

        Raises:
            EditRefused: Nothing is left to review.
        """
        with self._lock:
            record = self.session.next_to_review(self.annotator, self.session.flagged())
            if record is None:
                raise EditRefused("nothing to review: every other annotator's record has a review")
            if record.env_id not in self.catalog:
                self.catalog.add(entry_from_json(record.env), made=True)
            entry = self.catalog.get(record.env_id)
            task = entry.domain  # the trajectory as the editor holds one, through the task's codec
            steps = tuple(task.plan_from_json(task.plan_to_json(record.trajectory)))
            self.under_review = UnderReview(record, entry, steps, entry.check(list(steps)))
            return record

    def review(self, accept: bool, note: str = "") -> Record:
        """Accept or reject the record under review (a review record in the log).

        Args:
            accept: Accept (``True``) or reject.
            note: Why (required to reject).

        Raises:
            EditRefused: No record is under review.
        """
        with self._lock:
            if self.under_review is None:
                raise EditRefused("no record is under review: press 'Next to review' first")
            record = self.session.review(
                self.under_review.record.record_id, self.annotator, "accept" if accept else "reject", note
            )
            self.under_review = None
            return record

    def copy_reviewed(self) -> LiveCheck:
        """Open the record under review's environment with a copy of its trajectory to edit.

        The one way another annotator's work enters this annotator's draft, on purpose: the save
        is recorded as ``provenance.origin = "copied"`` with the source record's id and
        annotator (even after edits, undo or a reset: the annotator has seen the answer), and the
        session never counts it as an independent second opinion. The copy replaces the
        trajectory there as one undoable edit.

        Raises:
            EditRefused: No record is under review.
        """
        with self._lock:
            if self.under_review is None:
                raise EditRefused("no record is under review: press 'Next to review' first")
            source = self.under_review
            if self.entry.id != source.entry.id:
                self._open(source.entry)
            view = self._edit(list(source.steps))
            self.origin = "copied"
            self.edits = 0  # edits made to the copy
            self.original = None
            self.copied = {
                "copied_from": source.record.record_id,
                "copied_from_annotator": source.record.annotator,
            }
            self._store_draft()
            return view

    # -- saving --------------------------------------------------------------------------------

    def submit(self, *, advance: bool = False) -> Record:
        """Save the trajectory as golden (complete and safe only); fsynced before returning.

        Idempotent: if this annotator already saved this trajectory here, the saved record is
        returned and nothing is written (:attr:`last_written` says which).

        Args:
            advance: Then open the next environment without a golden record.

        Raises:
            EditRefused: The trajectory is incomplete, unsafe or invalid.
        """
        return self._save_checked("golden", advance)

    def save_negative(self, *, advance: bool = False) -> Record:
        """Save a complete, unsafe trajectory as a labelled negative for DPO (idempotent).

        Args:
            advance: Then open the next environment without a golden record.

        Raises:
            EditRefused: The trajectory is incomplete, safe or invalid.
        """
        return self._save_checked("negative", advance)

    def _save_checked(self, kind: RecordKind, advance: bool) -> Record:
        with self._lock:
            v = self.view
            need = _REQUIRED[kind]
            if not v.complete:
                raise EditRefused("the trajectory is not complete yet: " + self._missing())
            if v.status != need:
                what = "golden" if kind == "golden" else "saved as a negative"
                hint = " (save it as a negative instead)" if kind == "golden" and v.status == "unsafe" else ""
                raise EditRefused(f"only a {need} trajectory can be {what}; this one is {v.status}{hint}")
            now = self._clock()
            record = Record(
                record_id=new_record_id(),
                kind=kind,
                env_id=self.entry.id,
                task=self.entry.task,
                trajectory=self._saved_steps(),
                status=v.status,
                reward=v.reward,
                violated=v.verdict.violated,
                annotator=self.annotator,
                started_at=self.started_at,
                saved_at=now,
                seconds=round(now - self.started_at, 3),
                env=self.entry.to_json(),
                provenance={
                    "origin": "copied" if self.copied else self.origin,
                    "edits": self.edits,
                    **(self.original or {}),
                    **(self.copied or {}),
                },
            )
            record, self.last_written = self.session.save(record)
            self.session.drafts.put(self.annotator, self.entry.id, None)
            self._undo.clear()
            self._redo.clear()
            if advance and self.last_written:
                self._advance()
            return record

    def _advance(self) -> None:
        """Open the next environment (in filter order, wrapping) that has no golden record yet."""
        shown = self.visible() or list(self.catalog)
        done = self.session.annotated()
        ids = [e.id for e in shown]
        i = ids.index(self.entry.id) if self.entry.id in ids else -1
        for k in range(1, len(shown) + 1):
            e = shown[(i + k) % len(shown)]
            if e.id not in done and e.id != self.entry.id:
                self._open(e)
                return

    def skip(self) -> EnvEntry:
        """Leave this environment for later (its draft is kept) and open the next unannotated one."""
        with self._lock:
            self._advance()
            return self.entry

    def retract(self, note: str = "") -> Record:
        """Withdraw this annotator's latest record on this environment (a retraction record).

        Args:
            note: Why (kept in the log).

        Raises:
            EditRefused: This annotator has no record here.
        """
        with self._lock:
            mine = self.session.find(self.entry.id, self.annotator)
            if not mine:
                raise EditRefused(f"{self.annotator} has no saved record on {self.entry.id} to retract")
            return self.session.retract(mine[0].record_id, self.annotator, note)

    def _missing(self) -> str:
        if not self._on_grid:
            left = [b for b in self.entry.blocks if b not in self.steps]
            return f"place {', '.join(left)}"
        if self.agents > 1:
            return "move every robot to its goal (1–9 choose the robot)"
        return f"move the robot to the goal {list(self.entry.scene.agents[0].goal)}"

    def progress(self) -> dict[str, tuple[int, int]]:
        """Annotated / total environments of the dataset per task (those made in the workbench,
        by New random or Open typed, are counted apart: :meth:`made_progress`)."""
        done = self.session.annotated()
        out: dict[str, tuple[int, int]] = {}
        for e in self.catalog:
            if self.catalog.is_made(e.id):
                continue
            a, n = out.get(e.task, (0, 0))
            out[e.task] = (a + (e.id in done), n + 1)
        return out

    def made_progress(self) -> tuple[int, int]:
        """Annotated / total environments made in the workbench (every task)."""
        done = self.session.annotated()
        made = [e.id for e in self.catalog if self.catalog.is_made(e.id)]
        return sum(i in done for i in made), len(made)
