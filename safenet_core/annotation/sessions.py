"""Annotation sessions on disk: ``sessions/<name>/`` holds the log, ``session.json`` and drafts.

The log is append-only, one record a line, in one of two stores
(:mod:`safenet_core.annotation.stores`): ``records.jsonl`` (JSON Lines, flushed and fsynced per
line under an ``flock``) or ``records.sqlite`` (one committed transaction a save, WAL,
``synchronous=FULL``). :meth:`Session.append` makes the record durable before it returns, under
a thread lock and the store's exclusive hold, so every record the UI confirms survives a crash.
Several processes may share a session: a save first reads what the others wrote and is checked
against it, and :meth:`Session.refresh` reads their records for a live server. On open, a torn
last JSON Lines line (a crash mid-write) is reported, moved aside to ``records.jsonl.torn`` and
cut off; every line before it is kept. A write the store refuses leaves the log as it was
(:class:`~safenet_core.errors.StoreError` says why). Opened ``read_only`` (``session list``,
``session export``), a session reads and reports, and writes, cuts and sweeps nothing.

Every record is re-checked when it is loaded (and when it is imported): its environment must
validate and have the id the record names, a golden must be complete and safe, a negative
complete and unsafe (see :mod:`safenet_core.annotation.recheck`; lines that passed before on this
machine are read from the verdict cache, :mod:`safenet_core.annotation.verdicts`, and the lines an
earlier open of the same code already read are indexed from its snapshot without being parsed
again, :mod:`safenet_core.annotation.snapshot`). A record that
fails is skipped and reported with its line and reason, like a torn line; it never reaches an
export.

The log is append-only, so a wrong record is corrected by a ``retraction`` record naming it:
:attr:`Session.records` leaves retracted records out (so export honours retractions). A
reviewer's decision is a ``review`` record (``accept`` or ``reject``, with a note) naming the
record it judges; the latest review of a record counts (:meth:`Session.review_of`). And
:meth:`Session.save` is idempotent: saving a trajectory the annotator already saved for that
environment, with the same kind, returns the saved record and writes nothing.

``session.json`` holds the name, creation time, package version and, per annotator, the
environment they were on (so reopening a session resumes it). It is replaced atomically.
Each annotator's work in progress (drafts) is kept where the log is: see :mod:`.drafts`.
"""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import heapq
import json
import math
import operator
import os
import re
import threading
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import pydantic_core

from safenet_core import __version__
from safenet_core.annotation import snapshot, stores
from safenet_core.annotation.drafts import Drafts, FolderDrafts, PostgresDrafts, SqliteDrafts
from safenet_core.annotation.gcpause import paused_gc
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError, NotFoundError, StoreError
from safenet_core.tasks import get_task, task_names

__all__ = [
    "LOG_NAME",
    "META_NAME",
    "Agreement",
    "Drafts",
    "Record",
    "RecordKind",
    "Session",
    "TeamDigest",
    "TeamSummary",
    "new_record_id",
    "save_curves",
    "validate_name",
]

LOG_NAME = stores.JSONL_NAME
META_NAME = "session.json"
RecordKind = Literal["golden", "negative", "retraction", "review", "flag"]
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_KINDS = ("golden", "negative", "retraction", "review", "flag")
_DECISIONS = ("accept", "reject")
# Coordinates beyond this are no map of ours (and keep numbers far from float/int limits).
_MAX_STEPS = 10_000
# A temporary session.json older than this (seconds) was left by a killed writer; a younger one
# may be another process's atomic replace in flight (which takes milliseconds).
_STALE_TMP = 600.0
_VALID_NAMES: set[str] = set()  # names that passed validate_name (only str is ever added)
_REQUIRED = ("record_id", "kind", "env_id", "task", "trajectory", "status", "annotator", "saved_at")


def validate_name(name: str, what: str = "session") -> str:
    """Check a session (or annotator) name: letters, digits, ``. _ -``; no path, no ``..``.

    Args:
        name: The name to check.
        what: What the name is for, in the error message.

    Raises:
        ConfigError: The name is empty, too long, or could leave the sessions folder.
    """
    if type(name) is str and name in _VALID_NAMES:
        return name
    if not isinstance(name, str) or not _NAME.fullmatch(name) or ".." in name:
        raise ConfigError(
            f"`{what}` name {name!r} is not allowed: use 1-64 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit (no '/', no '..')"
        )
    if len(_VALID_NAMES) < 4096:  # the names seen (a session's annotators): each checked once
        _VALID_NAMES.add(name)
    return name


@dataclass(frozen=True)
class Record:
    """One line of the log: a saved trajectory, or the retraction of one.

    Attributes:
        record_id: A unique id.
        kind: ``golden`` (complete and safe), ``negative`` (a labelled unsafe one for DPO),
            ``retraction`` (withdraws the record :attr:`retracts` names; append-only log) or
            ``review`` (a reviewer's :attr:`decision` on the record :attr:`retracts` names) or
            ``flag`` (an annotator's comment on the environment itself, in :attr:`note`).
        env_id: The environment id.
        task: ``blockworld`` or ``pathplanning``.
        trajectory: Block labels bottom first, or cells ``[x, y]`` from step 0 (empty for a
            retraction).
        status: The verdict's class (``retracted`` for a retraction).
        reward: The reward machine's total reward.
        violated: Violated sub-constraints (canonical STL).
        annotator: Who saved it.
        started_at: When work on it began (Unix seconds).
        saved_at: When it was saved (Unix seconds).
        seconds: Time spent on it.
        version: The package version that checked it.
        env: The environment's JSON (so a log is readable without the dataset).
        retracts: For a retraction or a review: the id of the record it withdraws or judges.
        note: The annotator's comment (a retraction's or a rejection's reason).
        provenance: How the trajectory was made: ``origin`` (``hand``, ``suggest``,
            ``corrected`` or ``copied``), ``edits`` (edits made in the editor), for a correction of
            a model's plan ``source``, ``original`` (the model's answer) and ``original_status``,
            and for a copy of another annotator's record ``copied_from`` (its record id) and
            ``copied_from_annotator`` (a copy never counts in :class:`Agreement`).
        decision: For a review: ``accept`` or ``reject``.
    """

    record_id: str
    kind: RecordKind
    env_id: str
    task: str
    trajectory: tuple[Any, ...]
    status: str
    reward: float | None
    violated: tuple[str, ...]
    annotator: str
    started_at: float
    saved_at: float
    seconds: float
    version: str = __version__
    env: dict[str, Any] = field(default_factory=dict)
    retracts: str | None = None
    note: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    decision: str | None = None

    @property
    def key(self) -> tuple[str, str, str, tuple[Any, ...]]:
        """What makes two records the same save: environment, kind, annotator and trajectory."""
        return (self.env_id, self.kind, self.annotator, self.trajectory)

    def to_json(self) -> dict[str, Any]:
        """The record as a JSON object (the line in ``records.jsonl``)."""
        obj: dict[str, Any] = {
            "record_id": self.record_id,
            "kind": self.kind,
            "env_id": self.env_id,
            "task": self.task,
            "trajectory": [list(s) if isinstance(s, tuple | list) else s for s in self.trajectory],
            "status": self.status,
            "reward": self.reward,
            "violated": list(self.violated),
            "annotator": self.annotator,
            "started_at": self.started_at,
            "saved_at": self.saved_at,
            "seconds": self.seconds,
            "version": self.version,
            "env": self.env,
        }
        if self.retracts is not None:
            obj["retracts"] = self.retracts
        if self.note:
            obj["note"] = self.note
        if self.provenance:
            obj["provenance"] = self.provenance
        if self.decision is not None:
            obj["decision"] = self.decision
        return obj

    @classmethod
    def from_json(cls, obj: Any) -> Record:
        """Validate a JSON object as a record (types, ranges and the trajectory's shape).

        The limits are the core's (:mod:`safenet_core.inputs`), so a record read from a session
        log, an upload or a command line is held to the same ones: ids of at most
        :data:`~safenet_core.inputs.MAX_ID_CHARS` characters, times between 0 and the year 3000,
        ``seconds`` between 0 and a year.

        Raises:
            ConfigError: A required key is missing, or a value has the wrong type or range.
        """
        from safenet_core.inputs import MAX_ID_CHARS, MAX_SECONDS, MAX_TIMESTAMP

        if not isinstance(obj, dict):
            raise ConfigError("a record must be a JSON object")
        missing = [k for k in _REQUIRED if k not in obj]
        if missing:
            raise ConfigError(f"a record lacks {', '.join(missing)}")
        kind = obj["kind"]
        if kind not in _KINDS:
            raise ConfigError(f"record kind must be 'golden', 'negative' or 'retraction', got {kind!r}")
        steps = _steps(obj["trajectory"], obj["task"])
        task = obj["task"]
        retracts = obj.get("retracts")
        if kind in ("retraction", "review") and not isinstance(retracts, str):
            raise ConfigError(f"a {kind} must name the record it is about (`retracts`)")
        decision = obj.get("decision")
        if kind == "review" and decision not in _DECISIONS:
            raise ConfigError(f"a review's `decision` must be 'accept' or 'reject', got {decision!r:.40}")
        for key in ("record_id", "env_id", "status", "annotator"):
            if not isinstance(obj[key], str):
                raise ConfigError(f"a record's `{key}` must be a string, got {type(obj[key]).__name__}")
        for key in ("record_id", "env_id", "retracts"):
            value = obj.get(key)
            if isinstance(value, str) and not 0 < len(value) <= MAX_ID_CHARS:
                raise ConfigError(
                    f"a record's `{key}` must be 1 to {MAX_ID_CHARS} characters, got {len(value):,}"
                )
        saved_at = _number(obj["saved_at"], "saved_at", 0.0, MAX_TIMESTAMP)
        env = obj.get("env") or {}
        provenance = obj.get("provenance") or {}
        if not isinstance(env, dict) or not isinstance(provenance, dict):
            raise ConfigError("a record's `env` and `provenance` must be JSON objects")
        violated = obj.get("violated", ())
        if not isinstance(violated, list | tuple):
            raise ConfigError("a record's `violated` must be a list")
        return cls(
            record_id=obj["record_id"],
            kind=kind,
            env_id=obj["env_id"],
            task=task,
            trajectory=steps,
            status=obj["status"],
            reward=None if obj.get("reward") is None else _number(obj["reward"], "reward"),
            violated=tuple(str(v) for v in violated),
            annotator=validate_name(obj["annotator"], "annotator"),
            started_at=_number(obj.get("started_at") or saved_at, "started_at", 0.0, MAX_TIMESTAMP),
            saved_at=saved_at,
            seconds=_number(obj.get("seconds") or 0.0, "seconds", 0.0, MAX_SECONDS),
            version=str(obj.get("version", "unknown")),
            env=env,
            retracts=retracts if isinstance(retracts, str) else None,
            note=str(obj.get("note") or ""),
            provenance=provenance,
            decision=decision if kind == "review" else None,
        )


_FIELDS = tuple(f.name for f in dataclasses.fields(Record))
_row = operator.attrgetter(*_FIELDS)  # a record's fields as a tuple, in field order


def _from_row(row: tuple[Any, ...]) -> Record:
    """The record whose fields ``_row`` gave, without ``__init__`` (a frozen dataclass's sets
    each field through ``object.__setattr__``: 3x slower, and the row was a record already)."""
    record = object.__new__(Record)
    record.__dict__.update(zip(_FIELDS, row, strict=True))
    return record


def _load_line(raw: bytes) -> Any:
    """One log line's JSON value, exactly as ``json.loads(raw.decode("utf-8"))`` reads it.

    pydantic's Rust parser (a core dependency) reads a line in about half the time; it agrees
    with ``json`` on every line it accepts (numbers, escapes, ``NaN``/``Infinity``, duplicate
    keys: the last wins) and refuses some that ``json`` takes (a lone surrogate escape, nesting
    past 200), so any line it refuses is read by ``json`` again: the same values, and the same
    errors for a bad line, as before.
    """
    try:
        return pydantic_core.from_json(raw, cache_strings="keys")
    except ValueError:
        return json.loads(raw.decode("utf-8"))


def _number(value: Any, key: str, low: float | None = None, high: float | None = None) -> float:
    """A finite JSON number (not a bool, not Infinity/NaN), within ``[low, high]`` when given."""
    if type(value) is float and low is not None and high is not None and low <= value <= high:
        return value  # the common case, decided by the checks below in the same way
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"a record's `{key}` must be a number, got {value!r:.40}")
    try:
        x = float(value)
    except OverflowError:  # an integer past the float range, e.g. 10**400
        raise ConfigError(f"a record's `{key}` is out of range (an integer past 1.8e308)") from None
    if not math.isfinite(x):
        raise ConfigError(f"a record's `{key}` must be finite, got {value!r:.40}")
    lo, hi = -math.inf if low is None else low, math.inf if high is None else high
    if not lo <= x <= hi:
        raise ConfigError(f"a record's `{key}` must be between {lo:g} and {hi:g}, got {x:g}")
    return x


def _canonical(record: Record) -> Record:
    """The record with its trajectory in its task's own form, as a loaded record has it.

    A record built in Python may hold a plan as lists (a multi-robot plan: a list of cells per
    robot); the task's JSON codec gives the hashable tuples the session's index needs. An
    invalid trajectory is refused here, before anything is written.

    Raises:
        ConfigError: The trajectory is not one of the record's task.
    """
    steps = _steps(record.to_json()["trajectory"], record.task)
    return record if steps == record.trajectory else dataclasses.replace(record, trajectory=steps)


def _steps(traj: Any, task: Any) -> tuple[Any, ...]:
    """A trajectory's steps, read by the record's task (block labels, cells ``[x, y]``, …)."""
    try:
        found = get_task(task) if type(task) is str else None
    except ConfigError:
        found = None
    if found is None:
        names = ", ".join(map(repr, task_names()))
        raise ConfigError(f"record task must be one of {names}, got {task!r:.40}")
    if not isinstance(traj, list):
        raise ConfigError("a record's `trajectory` must be a list")
    if len(traj) > _MAX_STEPS:
        raise ConfigError(f"a record's `trajectory` has {len(traj)} steps; at most {_MAX_STEPS} are allowed")
    try:
        return tuple(found.plan_from_json(traj))
    except ValueError as e:
        raise ConfigError(f"the trajectory: {e}") from None


@dataclass(frozen=True)
class Agreement:
    """How the annotators of one environment agree.

    Attributes:
        env_id: The environment.
        annotators: Who saved a golden trajectory for it.
        records: How many independent golden records it has (copies of another annotator's
            record are not counted here, nor in any pair below).
        identical: Pairs of records (from different annotators) with the same trajectory.
        pairs: Pairs of records from different annotators.
        verdict_pairs: Pairs of annotators who saved anything (golden or negative) here.
        verdict_agree: Those pairs whose verdicts agree (see :attr:`verdict_rate`).
    """

    env_id: str
    annotators: tuple[str, ...]
    records: int
    identical: int
    pairs: int

    verdict_pairs: int = 0
    verdict_agree: int = 0

    @property
    def rate(self) -> float | None:
        """The share of identical pairs; ``None`` without two annotators."""
        return self.identical / self.pairs if self.pairs else None

    @property
    def verdict_rate(self) -> float | None:
        """The share of annotator pairs with the same verdict on the environment.

        An annotator's verdict is *safe* when they saved a golden here (any safe path: two
        different safe paths agree), else *unsafe* when they saved only negatives.
        """
        return self.verdict_agree / self.verdict_pairs if self.verdict_pairs else None


def _copied(record: Record) -> bool:
    """Whether a record started from another annotator's record (``provenance.origin == "copied"``).

    Such a record agrees with its source by construction, so agreement never counts it.

    Args:
        record: A golden or negative record.
    """
    return record.provenance.get("origin") == "copied"


@dataclass(frozen=True)
class _TeamCounts:
    """The counts :class:`TeamSummary` and :class:`TeamDigest` both hold (see their attributes)."""

    annotators: frozenset[str]
    golden: dict[str, int]
    negative: dict[str, int]
    retracted: dict[str, int]
    accepted: dict[str, int]
    rejected: dict[str, int]


@dataclass(frozen=True)
class TeamSummary(_TeamCounts):
    """Per annotator, what a session's summary shows (a snapshot: :meth:`Session.team`).

    Attributes:
        annotators: Everyone with a golden, a negative or a retraction in the log.
        golden: Active goldens by annotator.
        negative: Active negatives by annotator.
        retracted: Retractions by who wrote them.
        accepted: Active records whose latest review accepts them, by the record's annotator.
        rejected: The same for rejections.
        seconds: Each annotator's seconds per active record (those with a time), sorted.
        all_seconds: Everyone's, sorted.
        saved_at: When each golden and negative of the log was saved (retracted ones too), by
            annotator, in log order.
    """

    seconds: dict[str, list[float]]
    all_seconds: list[float]
    saved_at: dict[str, list[float]]


@dataclass(frozen=True)
class TeamDigest(_TeamCounts):
    """What the workbench's team summary draws, made without copying the session's times
    (:meth:`Session.team_digest`): its cost grows with the annotators and the plot's points, not
    with the records (a :class:`TeamSummary` copies every time: 0.2 s at 1,000,000 records, in
    every tab after every save).

    Attributes:
        annotators: As :class:`TeamSummary`.
        golden: As :class:`TeamSummary`.
        negative: As :class:`TeamSummary`.
        retracted: As :class:`TeamSummary`.
        accepted: As :class:`TeamSummary`.
        rejected: As :class:`TeamSummary`.
        median_seconds: Each annotator's median seconds per active record (those with a time).
        team_median_seconds: Everyone's (``None``: no times).
        saves: How many goldens and negatives each annotator saved (retracted ones too).
        first_saved: The earliest of those saves (``None``: none).
        last_saved: The latest.
        curves: For the ``lines`` annotators with the most saves (ties by name), their cumulative
            saves as ``(k, time of the k-th save)`` at every ``stride``-th save and the last, with
            ``stride`` = ceil(saves / ``points``) (see :func:`save_curves`).
    """

    median_seconds: dict[str, float]
    team_median_seconds: float | None
    saves: dict[str, int]
    first_saved: float | None
    last_saved: float | None
    curves: dict[str, list[tuple[int, float]]]


def _median(values: list[float]) -> float:
    """The median of sorted ``values`` (as :func:`statistics.median` computes it)."""
    n = len(values)
    return values[n // 2] if n % 2 else (values[n // 2 - 1] + values[n // 2]) / 2


def save_curves(
    by: dict[str, list[float]], lines: int = 8, points: int = 120
) -> dict[str, list[tuple[int, float]]]:
    """Cumulative saves per annotator, sampled: see :attr:`TeamDigest.curves`.

    Args:
        by: Each annotator's save times, sorted.
        lines: The most annotators given a curve (those with the most saves; ties by name).
        points: The most samples of one curve.
    """
    shown = heapq.nsmallest(lines, by, key=lambda w: (-len(by[w]), w))
    out: dict[str, list[tuple[int, float]]] = {}
    for who in sorted(shown):
        times = by[who]
        stride = max(1, -(-len(times) // points))
        out[who] = [(k, times[k - 1]) for k in [*range(stride, len(times), stride), len(times)]]
    return out


class _SortedOnRead:
    """Floats handed out sorted: an add appends, the first read after adds sorts once.

    ``bisect.insort`` per record moved half the list each time: opening a log whose records
    take varied times went quadratic (1,000,000 records: 172 s, 53 s sorted on read). Timsort finds
    the sorted part and merges the new tail in, so a save between reads costs O(n) once, when
    read, and an open O(n log n).
    """

    __slots__ = ("_dirty", "_values")

    def __init__(self) -> None:
        self._values: list[float] = []
        self._dirty = False

    def add(self, x: float) -> None:
        self._values.append(x)
        self._dirty = True

    def remove(self, x: float) -> None:
        values = self.sorted()
        del values[bisect.bisect_left(values, x)]

    def sorted(self) -> list[float]:
        """The values, sorted (the list itself: copy it to keep it)."""
        if self._dirty:
            self._values.sort()
            self._dirty = False
        return self._values

    def __len__(self) -> int:
        return len(self._values)


class _Team:
    """:class:`TeamSummary`'s counts, kept up to date per record as the log grows.

    The workbench rebuilt its session summary from every record after every save, in every tab
    (15 ms at 3,000 records, every tab, every save); this keeps it O(log n) per record.
    """

    def __init__(self) -> None:
        self.annotators: set[str] = set()
        self.counts: dict[str, dict[str, int]] = {
            k: {} for k in ("golden", "negative", "retracted", "accepted", "rejected")
        }
        self.seconds: dict[str, _SortedOnRead] = {}
        self.all_seconds = _SortedOnRead()
        self.saved_at: dict[str, list[float]] = {}
        self.saved_sorted: dict[str, _SortedOnRead] = {}  # the same times, handed out sorted

    def _bump(self, what: str, who: str, sign: int) -> None:
        d = self.counts[what]
        n = d.get(who, 0) + sign
        if n:
            d[who] = n
        else:
            d.pop(who, None)

    def _time(self, r: Record, sign: int) -> None:
        if r.seconds <= 0:
            return
        mine = self.seconds.get(r.annotator)
        if mine is None:
            mine = self.seconds[r.annotator] = _SortedOnRead()
        if sign > 0:  # _SortedOnRead.add, inlined: twice per record loaded
            mine._values.append(r.seconds)
            mine._dirty = True
            everyone = self.all_seconds
            everyone._values.append(r.seconds)
            everyone._dirty = True
            return
        mine.remove(r.seconds)
        self.all_seconds.remove(r.seconds)
        if not mine:
            del self.seconds[r.annotator]

    def saved(self, r: Record) -> None:
        """A golden or negative joined the active records."""
        self.annotators.add(r.annotator)
        self._bump(r.kind, r.annotator, +1)
        self._time(r, +1)
        at = self.saved_at.get(r.annotator)
        if at is None:
            at = self.saved_at[r.annotator] = []
            self.saved_sorted[r.annotator] = _SortedOnRead()
        at.append(r.saved_at)
        ordered = self.saved_sorted[r.annotator]  # _SortedOnRead.add, inlined: once per record loaded
        ordered._values.append(r.saved_at)
        ordered._dirty = True

    def reviewed(self, target: Record | None, old: Record | None, new: Record) -> None:
        """``target``'s latest review went from ``old`` to ``new`` (``target``: ``None`` if not active)."""
        if target is None:
            return
        if old is not None:
            self._bump("accepted" if old.decision == "accept" else "rejected", target.annotator, -1)
        self._bump("accepted" if new.decision == "accept" else "rejected", target.annotator, +1)

    def retracted(self, r: Record, target: Record, review: Record | None) -> None:
        """``r`` retracted the active record ``target`` (whose latest review is ``review``)."""
        self.annotators.add(r.annotator)
        self._bump("retracted", r.annotator, +1)
        self._bump(target.kind, target.annotator, -1)
        self._time(target, -1)
        if review is not None:
            self._bump("accepted" if review.decision == "accept" else "rejected", target.annotator, -1)

    def digest(self, lines: int, points: int) -> TeamDigest:
        c = self.counts
        times = {who: v.sorted() for who, v in self.saved_sorted.items()}
        everyone = self.all_seconds.sorted()
        return TeamDigest(
            annotators=frozenset(self.annotators),
            golden=dict(c["golden"]),
            negative=dict(c["negative"]),
            retracted=dict(c["retracted"]),
            accepted=dict(c["accepted"]),
            rejected=dict(c["rejected"]),
            median_seconds={k: _median(v.sorted()) for k, v in self.seconds.items()},
            team_median_seconds=_median(everyone) if everyone else None,
            saves={who: len(v) for who, v in times.items()},
            first_saved=min((v[0] for v in times.values()), default=None),
            last_saved=max((v[-1] for v in times.values()), default=None),
            curves=save_curves(times, lines, points),
        )

    def snapshot(self) -> TeamSummary:
        c = self.counts
        return TeamSummary(
            frozenset(self.annotators),
            dict(c["golden"]),
            dict(c["negative"]),
            dict(c["retracted"]),
            dict(c["accepted"]),
            dict(c["rejected"]),
            {k: list(v.sorted()) for k, v in self.seconds.items()},
            list(self.all_seconds.sorted()),
            {k: list(v) for k, v in self.saved_at.items()},
        )


def _bump(d: dict[Any, int], k: Any, sign: int) -> int:
    """Add ``sign`` to ``d[k]`` (a count: 0 is no key); returns the change of its square."""
    old = d.get(k, 0)
    new = old + sign
    if new:
        d[k] = new
    else:
        del d[k]
    return new * new - old * old


class _Tally:
    """Pair counts of one environment's goldens, kept up to date in O(1) per record.

    Pairs of records from different annotators: ``(n² − Σ_a n_a²) / 2``; identical ones:
    ``Σ_t (m_t² − Σ_a m_{t,a}²) / 2`` (``m_t``: records with trajectory ``t``). A golden copied
    from another annotator's record (:func:`_copied`) is no second opinion: it is counted in
    :attr:`copies` only, never in a pair.
    """

    def __init__(self) -> None:
        self.n = 0
        self.copies = 0
        self.by_annotator: dict[str, int] = {}
        self.by_traj: dict[tuple[Any, ...], int] = {}
        self.by_both: dict[tuple[tuple[Any, ...], str], int] = {}
        self.sq_annotator = 0  # Σ_a n_a²
        self.sq_traj = 0  # Σ_t m_t²
        self.sq_both = 0  # Σ_{t,a} m_{t,a}²

    def add(self, r: Record, sign: int) -> None:
        if _copied(r):
            self.copies += sign
            return
        self.n += sign
        self.sq_annotator += _bump(self.by_annotator, r.annotator, sign)
        self.sq_traj += _bump(self.by_traj, r.trajectory, sign)
        self.sq_both += _bump(self.by_both, (r.trajectory, r.annotator), sign)

    def agreement(self, env_id: str) -> Agreement:
        pairs = (self.n * self.n - self.sq_annotator) // 2
        identical = (self.sq_traj - self.sq_both) // 2
        return Agreement(env_id, tuple(sorted(self.by_annotator)), self.n, identical, pairs)


class Session:
    """One session folder: the append-only log and the metadata.

    Args:
        root: The sessions folder (``sessions/``).
        name: The session name (validated).
        create: Create the session if it does not exist (else a missing one is an error).
        check: Re-check every record with the reward machine on load (skip and report those
            that fail). Only tests of the log mechanics turn it off.
        read_only: Open to read (``session list``, ``session export``): nothing in the folder is
            created, cut, swept or written, so a live server's files are left alone; a torn last
            line is reported and skipped but stays on disk; :meth:`append` refuses.

    Attributes:
        warnings: What was wrong with the log on open (a torn last line, skipped lines).
        rechecked: How many saves the reward machine re-checked on open; the others passed the
            same check before on this machine (see :mod:`safenet_core.annotation.verdicts`).
        from_snapshot: How many log lines (from the first) the open took from the session's
            snapshot instead of reading them (see :mod:`safenet_core.annotation.snapshot`).
    """

    def __init__(
        self,
        root: str | Path,
        name: str,
        *,
        create: bool = True,
        check: bool = True,
        read_only: bool = False,
        store: str | None = None,
    ) -> None:
        self.name = validate_name(name)
        self.root = Path(root)
        self.dir = self.root / self.name
        self.read_only = read_only
        if self.dir.is_symlink():
            raise ConfigError(f"session folder {self.dir} is a symbolic link; sessions must be real folders")
        shared = stores.is_postgres(store)  # the log is the database's; the folder keeps drafts
        if not self.dir.is_dir() and not (shared and read_only):
            if (not create or read_only) and not shared:
                raise NotFoundError(f"no session {name!r} in {self.root}")
            try:
                self.dir.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise StoreError(f"cannot create the session folder {self.dir}: {_why_os(e)}") from None
        self.meta_path = self.dir / META_NAME
        for path in (self.dir / stores.JSONL_NAME, self.dir / stores.SQLITE_NAME, self.meta_path):
            if path.is_symlink():
                raise ConfigError(f"{path} is a symbolic link; a session's files must be real files")
        self._lock = threading.Lock()
        self._check = check
        self.warnings: list[str] = []
        self.rechecked = 0  # saves the reward machine re-checked (the rest: the verdict cache)
        self.from_snapshot = 0  # log lines the open took from the snapshot (see .snapshot)
        self._log: list[Record] = []  # every accepted line, retractions included
        self._active: dict[str, Record] = {}  # record_id -> golden/negative record not retracted
        self._by_env: dict[str, dict[str, Record]] = {}  # env_id -> its part of _active, in order
        self._ids: set[str] = set()
        self._keys: dict[tuple[Any, ...], str] = {}  # Record.key -> record_id of the active one
        self._tally: dict[str, _Tally] = {}
        self._reviews: dict[str, Record] = {}  # record_id -> its latest review
        self._team = _Team()
        self._saves: dict[str, dict[str, list[int]]] = {}  # env -> annotator -> [goldens, negatives]
        self._verdicts: dict[str, list[int]] = {}  # env -> [annotators who saved, those with a golden]
        self._rejected: dict[str, int] = {}  # env -> its active goldens whose latest review rejects them
        self._annotated: set[str] = set()  # envs with more active goldens than rejected ones
        self._annotated_view: frozenset[str] | None = frozenset()  # what annotated() hands out
        self._unreviewed: dict[str, int] = {}  # record_id -> its save number, active records with no review
        self._unreviewed_by: dict[str, int] = {}  # annotator -> how many of theirs are in _unreviewed
        self._saves_made = 0  # save numbers, in log order
        self._flags: dict[str, list[Record]] = {}  # env -> its flags
        self._envs: dict[str, dict[str, Any]] = {}  # env_id -> the first record's environment JSON
        self._plans: dict[tuple[Any, ...], tuple[Any, ...]] = {}  # each trajectory read, once
        self._cells: dict[Any, Any] = {}  # each step (a cell, a block) of those, once
        self._listeners: list[Any] = []
        self._save_problem: str | None = None  # why the last save failed in the store (None: it worked)
        self._rechecker: Any = None
        self._cache: Any = None
        kind = stores.store_kind(self.dir, store)
        if kind == "sqlite" and read_only and not (self.dir / stores.SQLITE_NAME).exists():
            kind = "jsonl"  # a read-only open moves nothing: it reads the log that is there
        elif kind == "sqlite" and not read_only:
            # Moves a records.jsonl into SQLite, or finishes a move a crash cut between its renames.
            moved = stores.migrate_jsonl(self.dir)
            if moved is not None:
                self.warnings.append(moved)
        if shared:
            beside = [n for n in (stores.JSONL_NAME, stores.SQLITE_NAME) if (self.dir / n).exists()]
            if beside:
                self.warnings.append(
                    f"{self.dir} also holds {' and '.join(beside)}, which this session does not read "
                    "(its records are the database's; `safenet session import` adds them to it)"
                )
        self._store: stores.LogStore = stores.open_store(self.dir, kind, read_only=read_only, url=store)
        self.log_path = self._store.path
        self.location = self._store.name  # the log as messages and the UI name it (no password)
        self.drafts = self._drafts(read_only)
        with paused_gc():  # the records it loads are long-lived: see gcpause
            self._recover()
        if not read_only and not self.meta_path.exists():
            self._write_meta(
                {"name": self.name, "created_at": time.time(), "version": __version__, "current": {}}
            )

    def _drafts(self, read_only: bool) -> Drafts:
        """The annotators' drafts, kept where the log is (see :mod:`.drafts`)."""
        folder = self.dir / "drafts"
        check = lambda who: validate_name(who, "annotator")  # noqa: E731
        store = self._store
        if read_only or isinstance(store, stores.JsonlStore):
            return Drafts(FolderDrafts(folder), check_name=check)
        if isinstance(store, stores.SqliteStore):
            return Drafts(SqliteDrafts(store.path), legacy=folder, check_name=check)
        assert isinstance(store, stores.PostgresStore)
        return Drafts(PostgresDrafts(store.url, store.session, store.name), legacy=folder, check_name=check)

    @property
    def store(self) -> str:
        """Where the log lives: ``jsonl``, ``sqlite`` or ``postgresql`` (see :mod:`.stores`)."""
        return self._store.kind

    def close(self) -> None:
        """Release the store (a database connection); the session is not used after this."""
        with self._lock:
            self._store.close()
            self.drafts.close()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading ------------------------------------------------------------------------------

    def _recover(self) -> None:
        """Load the log: skip (and report) bad lines; the store reports a torn last line.

        The lines the folder's snapshot covers (:mod:`.snapshot`: what an earlier open of the
        same lines with the same code made of them) are indexed from it, without parsing or
        re-checking them again; a writable open that read many lines past it writes a new one.
        Read-only, the torn line is reported and left where it is, and nothing is swept or written.
        """
        lines = self._store.load()
        known = snapshot.read(self.dir, lines) if self._check else None
        covered = self.from_snapshot = 0 if known is None else known.covered
        skipped: list[tuple[int, str]] = []
        if known is not None:
            envs = self._envs
            for row in known.rows:
                record = _from_row(row)
                envs.setdefault(record.env_id, record.env)
                self._index(record)
            skipped += known.skipped
            self.warnings += [f"{self._store.where(n)}: {text}" for n, text in known.skipped]
        self._ingest(lines[covered:], skipped)
        self._take_store_warnings()
        if self.read_only:
            return
        self._sweep_temporary()
        if self._check and len(lines) - covered >= max(snapshot.MIN_NEW_LINES, len(lines) // 10):
            snapshot.write(self.dir, lines, [_row(r) for r in self._log], skipped)

    def _take_store_warnings(self) -> None:
        self.warnings += self._store.warnings
        self._store.warnings.clear()

    def _ingest(
        self, lines: list[tuple[int, bytes]], skips: list[tuple[int, str]] | None = None
    ) -> list[Record]:
        """Parse, re-check and index log lines (the caller holds the lock or is the constructor).

        Args:
            lines: ``(line number, bytes)`` of each line, in log order.
            skips: Where to add ``(line number, reason)`` of each line skipped, besides :attr:`warnings`.

        Returns:
            The records that joined the session; the others are reported in :attr:`warnings`.
        """
        if not lines:
            return []
        parsed: list[tuple[int, Record]] = []
        raws: dict[int, bytes] = {}  # id(record) -> its line, for the verdict cache
        skipped: list[tuple[int, str]] = []  # reported in line order
        envs, plans, cells = self._envs, self._plans, self._cells
        for lineno, raw in lines:
            try:
                record = Record.from_json(_load_line(raw))
            except (UnicodeDecodeError, ValueError, RecursionError, OverflowError) as e:
                skipped.append((lineno, f"skipped a bad record ({_short(e)})"))
                continue
            shared = envs.setdefault(record.env_id, record.env)
            if shared is not record.env and shared == record.env:
                # One environment's records share its JSON object: 5 records an environment
                # held 5 copies (50,000 records: ~700 MB).
                object.__setattr__(record, "env", shared)
            plan = plans.get(record.trajectory)
            if plan is None:  # a plan not seen yet: its steps (cells) shared with the others'
                plan = plans[record.trajectory] = tuple([cells.setdefault(x, x) for x in record.trajectory])
            if plan is not record.trajectory:
                # Equal plans (annotators who agree) and equal cells share one tuple: a path's
                # cells were a tuple each, all tracked by the cycle collector until it ran.
                object.__setattr__(record, "trajectory", plan)
            parsed.append((lineno, record))
            raws[id(record)] = raw
        # The reward machine re-checks every saved trajectory, batched per environment, but
        # for the lines it passed before on this machine with this checker (the cache).
        saves = [r for _, r in parsed if r.kind in ("golden", "negative")]
        verdicts: dict[int, str | None] = {}
        if self._check and saves:
            from safenet_core.annotation.recheck import Rechecker
            from safenet_core.annotation.verdicts import VerdictCache

            if self._rechecker is None:
                self._rechecker = Rechecker()
                self._cache = VerdictCache(self.dir, writable=not self.read_only)
            keys = self._cache.keys([raws[id(r)] for r in saves])
            known = self._cache.known(keys)
            todo = [r for r, k in zip(saves, keys, strict=True) if k not in known]
            verdicts = dict(zip(map(id, todo), self._rechecker.many(todo), strict=True))
            self._cache.add(
                k for r, k in zip(saves, keys, strict=True) if id(r) in verdicts and verdicts[id(r)] is None
            )
            self.rechecked += len(todo)
        accepted: list[Record] = []
        for lineno, record in parsed:
            why = self._refuse(record) or verdicts.get(id(record))
            if why is not None:
                skipped.append((lineno, f"skipped record {record.record_id} ({why})"))
                continue
            self._index(record)
            accepted.append(record)
        skipped.sort()
        self.warnings += [f"{self._store.where(n)}: {text}" for n, text in skipped]
        if skips is not None:
            skips += skipped
        return accepted

    def refresh(self) -> list[Record]:
        """Read the records other processes wrote to this session since it last read.

        Each is re-checked and indexed as on open, and every :meth:`on_change` listener is
        called with it (a workbench server polls this, so the records another server saves
        reach its tabs). Cheap when nothing changed.

        Returns:
            The records that joined.
        """
        was_down = self._store.unreachable is not None
        if not self._store.changed():  # outside the lock: a slow database never holds up a save
            if was_down and self._store.unreachable is None:
                self._save_problem = None  # the database is back: the next save will say how it went
            return []
        with self._lock:
            new = self._ingest(self._store.read_new())
            self._take_store_warnings()
        for record in new:
            self._notify(record)
        return new

    def health(self) -> str | None:
        """Why saves are failing now, in words (``None``: they work, as far as is known).

        Set by a save the store refused (a full disk, a database that went away) until a save
        succeeds, and for a database by :meth:`refresh`'s look while it cannot reach it. The
        workbench shows it in every tab until it clears.
        """
        return self._store.unreachable or self._save_problem

    def export_log(self) -> bytes:
        """The whole log as JSON Lines, from whichever store holds it (a download of the log)."""
        with self._lock:
            return self._store.dump()

    def _sweep_temporary(self) -> None:
        """Delete the temporary files a writer killed mid-replace left, and only those: a file
        younger than :data:`_STALE_TMP` seconds may be a live server's replace in flight."""
        now = time.time()
        for pattern in (f"{META_NAME[:-5]}.*.tmp", f"{snapshot.SNAPSHOT_NAME}.*.tmp"):
            for tmp in self.dir.glob(pattern):
                with contextlib.suppress(OSError):
                    if now - tmp.lstat().st_mtime > _STALE_TMP:
                        tmp.unlink()

    def _refuse(self, record: Record) -> str | None:
        """Why a record may not join the log, the reward machine's re-check aside (``None``: it may).

        The rules are the workbench's, whichever way a record arrives (the UI, an import, a log
        opened from disk): only a record's annotator retracts it; a reviewer judges other
        annotators' records, never their own, and says why they reject one.
        """
        if record.record_id in self._ids:
            return "its record_id is already in the log"
        bad = _provenance_problem(record.provenance)
        if bad is not None:
            return bad
        if record.kind in ("retraction", "review"):
            target = self._active.get(record.retracts or "")
            if target is None:
                return f"it is about {record.retracts}, which is not an active record"
            if record.kind == "retraction" and record.annotator != target.annotator:
                return (
                    f"{record.annotator} retracts {target.annotator}'s record; only a record's "
                    "annotator may retract it"
                )
            if record.kind == "review" and record.annotator == target.annotator:
                return (
                    f"{record.annotator} reviews their own record; a reviewer judges other "
                    "annotators' records"
                )
            if record.kind == "review" and record.decision == "reject" and not record.note.strip():
                return "a rejection must say why (its note is empty)"
        return None

    def _index(self, record: Record) -> None:
        self._log.append(record)
        self._ids.add(record.record_id)
        if record.kind == "review":
            judged = record.retracts or ""
            target, old = self._active.get(judged), self._reviews.get(judged)
            self._team.reviewed(target, old, record)
            self._reviews[judged] = record
            if target is not None:
                self._reviewed(target)
            if target is not None and target.kind == "golden":
                was = old is not None and old.decision == "reject"
                self._rejected_goldens(target.env_id, (record.decision == "reject") - was)
            return
        if record.kind == "flag":
            self._flags.setdefault(record.env_id, []).append(record)
            return
        if record.kind == "retraction":
            target = self._active.pop(record.retracts or "")
            here = self._by_env[target.env_id]
            del here[target.record_id]
            if not here:
                del self._by_env[target.env_id]
            self._team.retracted(record, target, self._reviews.get(target.record_id))
            self._reviewed(target)
            self._keys.pop(target.key, None)
            if target.kind == "golden":
                self._tally[target.env_id].add(target, -1)
                review = self._reviews.get(target.record_id)
                self._rejected_goldens(target.env_id, -(review is not None and review.decision == "reject"))
            self._count_save(target, -1)
            return
        env_id = record.env_id
        self._active[record.record_id] = record
        mine = self._by_env.get(env_id)
        if mine is None:
            mine = self._by_env[env_id] = {}
        mine[record.record_id] = record
        self._team.saved(record)
        self._saves_made += 1
        self._unreviewed[record.record_id] = self._saves_made
        self._unreviewed_by[record.annotator] = self._unreviewed_by.get(record.annotator, 0) + 1
        self._keys.setdefault(record.key, record.record_id)
        if record.kind == "golden":
            tally = self._tally.get(env_id)
            if tally is None:
                tally = self._tally[env_id] = _Tally()
            tally.add(record, +1)
            # A golden joined: the environment may become annotated, never stop being so.
            if env_id not in self._annotated and tally.n + tally.copies > self._rejected.get(env_id, 0):
                self._annotated.add(env_id)
                self._annotated_view = None
        self._count_save(record, +1)

    def _reviewed(self, target: Record) -> None:
        """``target`` left the review queue (its first review, or its retraction)."""
        if self._unreviewed.pop(target.record_id, None) is not None:
            self._unreviewed_by[target.annotator] -= 1

    def _rejected_goldens(self, env_id: str, change: int) -> None:
        """Add ``change`` to the environment's active goldens whose latest review rejects them,
        and say again whether it counts as annotated (see :meth:`annotated`)."""
        rejected = self._rejected.get(env_id, 0) + change
        if rejected:
            self._rejected[env_id] = rejected
        else:
            self._rejected.pop(env_id, None)
        tally = self._tally.get(env_id)
        was = env_id in self._annotated
        if tally is not None and tally.n + tally.copies > rejected:
            self._annotated.add(env_id)
        else:
            self._annotated.discard(env_id)
        if was != (env_id in self._annotated):
            self._annotated_view = None

    def _count_save(self, record: Record, sign: int) -> None:
        if _copied(record):  # a copy's verdict is its source's, not a second opinion
            return
        per = self._saves.get(record.env_id)
        if per is None:
            per = self._saves[record.env_id] = {}
            self._verdicts[record.env_id] = [0, 0]
        counts = per.get(record.annotator)
        if counts is None:
            counts = per[record.annotator] = [0, 0]
        verdicts = self._verdicts[record.env_id]
        saved, golden = bool(counts[0] or counts[1]), counts[0] > 0
        counts[0 if record.kind == "golden" else 1] += sign
        now_saved = bool(counts[0] or counts[1])
        verdicts[0] += now_saved - saved
        verdicts[1] += (counts[0] > 0) - golden
        if not now_saved:
            del per[record.annotator]

    @property
    def records(self) -> list[Record]:
        """The active records (goldens and negatives not retracted), in log order (a copy)."""
        with self._lock:
            return list(self._active.values())

    @property
    def log_length(self) -> int:
        """How many lines the log holds (changes whenever a record is written)."""
        return len(self._log)

    @property
    def log(self) -> list[Record]:
        """Every record of the log, retractions included, in log order (a copy)."""
        with self._lock:
            return list(self._log)

    def team(self) -> TeamSummary:
        """Per annotator: goldens, negatives, retractions, reviews, times (kept as records join)."""
        with self._lock:
            return self._team.snapshot()

    def team_digest(self, lines: int = 8, points: int = 120) -> TeamDigest:
        """What the workbench's summary draws (:class:`TeamDigest`), without copying the times."""
        with self._lock:
            return self._team.digest(lines, points)

    @property
    def active_count(self) -> int:
        """How many records :attr:`records` holds, without copying them."""
        with self._lock:
            return len(self._active)

    def review_of(self, record_id: str) -> Record | None:
        """The latest review of a record, or ``None``."""
        with self._lock:
            return self._reviews.get(record_id)

    def reviews(self) -> dict[str, Record]:
        """Every record's latest review, by the id of the record it judges (a copy)."""
        with self._lock:
            return dict(self._reviews)

    def review_queue(self, reviewer: str) -> list[Record]:
        """Active records of other annotators that nobody has reviewed yet, oldest first."""
        with self._lock:
            return [
                r
                for r in self._active.values()
                if r.annotator != reviewer and r.record_id not in self._reviews
            ]

    def left_to_review(self, reviewer: str) -> int:
        """How many records :meth:`review_queue` holds for ``reviewer``, without making it."""
        with self._lock:
            return len(self._unreviewed) - self._unreviewed_by.get(reviewer, 0)

    def next_to_review(self, reviewer: str, first: Iterable[str] = ()) -> Record | None:
        """The first record of :meth:`review_queue`, those on the environments ``first`` names
        (flagged ones, for the workbench) before the others, each group oldest first.

        Without making the queue: the environments in ``first`` are looked through, then the
        unreviewed records in order until one is another annotator's.
        """
        with self._lock:
            best: tuple[int, Record] | None = None
            for env_id in first:
                for r in self._by_env.get(env_id, {}).values():
                    n = self._unreviewed.get(r.record_id)
                    if n is not None and r.annotator != reviewer and (best is None or n < best[0]):
                        best = (n, r)
            if best is not None:
                return best[1]
            for record_id in self._unreviewed:
                r = self._active[record_id]
                if r.annotator != reviewer:
                    return r
            return None

    def to_review_on(self, env_id: str, reviewer: str) -> bool:
        """Whether :meth:`review_queue` holds a record on ``env_id`` for ``reviewer``."""
        with self._lock:
            return any(
                r.record_id in self._unreviewed and r.annotator != reviewer
                for r in self._by_env.get(env_id, {}).values()
            )

    def review(self, record_id: str, reviewer: str, decision: str, note: str = "") -> Record:
        """Accept or reject an active record (a review record; the latest one counts).

        Args:
            record_id: The record judged.
            reviewer: Who judges it (not its annotator).
            decision: ``accept`` or ``reject``.
            note: Why (required to reject).

        Raises:
            ConfigError: No such active record, a self-review, a bad decision or a rejection without a reason.
        """
        target = self.get(record_id)
        if target is None:
            raise NotFoundError(f"there is no active record {record_id!r} to review")
        if target.annotator == reviewer:
            raise ConfigError("a reviewer judges other annotators' records, not their own")
        if decision not in _DECISIONS:
            raise ConfigError(f"`decision` must be 'accept' or 'reject', got {decision!r}")
        if decision == "reject" and not note.strip():
            raise ConfigError("say why the record is rejected (the note is the annotator's feedback)")
        return self._meta_record(
            "review", target.env_id, target.task, reviewer, note, retracts=target.record_id, decision=decision
        )

    def _meta_record(
        self, kind: RecordKind, env_id: str, task: str, who: str, note: str, **extra: Any
    ) -> Record:
        """Append a record without a trajectory: a retraction, a review or a flag."""
        now = time.time()
        status = {"retraction": "retracted", "review": "reviewed", "flag": "flagged"}[kind]
        return self.append(
            Record(
                record_id=new_record_id(),
                kind=kind,
                env_id=env_id,
                task=task,
                trajectory=(),
                status=status,
                reward=None,
                violated=(),
                annotator=validate_name(who, "annotator"),
                started_at=now,
                saved_at=now,
                seconds=0.0,
                note=note,
                **extra,
            )
        )

    def get(self, record_id: str) -> Record | None:
        """An active record by id."""
        with self._lock:
            return self._active.get(record_id)

    def find(self, env_id: str, annotator: str) -> list[Record]:
        """The active records one annotator saved for one environment, newest first (O(records
        of that environment): the workbench asks on every environment it opens)."""
        with self._lock:
            return [r for r in reversed(self._by_env.get(env_id, {}).values()) if r.annotator == annotator]

    def records_of(self, env_id: str) -> list[Record]:
        """The active records of one environment, in log order (a copy; O(its records))."""
        with self._lock:
            return list(self._by_env.get(env_id, {}).values())

    def saved_as(self, env_id: str, annotator: str, trajectory: tuple[Any, ...]) -> Record | None:
        """The active golden (else negative) record of exactly this save, if any (O(1))."""
        with self._lock:
            for kind in ("golden", "negative"):
                rid = self._keys.get((env_id, kind, annotator, trajectory))
                if rid is not None:
                    return self._active[rid]
        return None

    def meta(self) -> dict[str, Any]:
        """The metadata (``session.json``)."""
        try:
            obj = json.loads(self.meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {"name": self.name, "current": {}}
        return obj if isinstance(obj, dict) else {"name": self.name, "current": {}}

    def annotated(self) -> frozenset[str]:
        """Ids of environments with an active golden record that no review rejects.

        A golden whose latest review is a rejection is sent back to its annotator: it does not
        count until they save another one. Kept as records join (a pass over the environments
        and reviews took 60 ms at 1,000,000 records, three times per redraw of every tab), and
        handed out as one frozen set until it changes (a copy of 200,000 ids took 11 ms).
        """
        with self._lock:
            if self._annotated_view is None:
                self._annotated_view = frozenset(self._annotated)
            return self._annotated_view

    def current(self, annotator: str) -> str | None:
        """The environment an annotator was last on (for resuming)."""
        if self.drafts.shared:
            value = self.drafts.position(annotator)
            if value is not None:
                return value
        cur = self.meta().get("current", {})
        value = cur.get(annotator) if isinstance(cur, dict) else None
        return value if isinstance(value, str) else None

    def agreement(self, env_id: str) -> Agreement:
        """How the golden records of one environment agree across annotators (O(1)).

        Args:
            env_id: The environment.
        """
        with self._lock:
            tally = self._tally.get(env_id)
            got = tally.agreement(env_id) if tally is not None else Agreement(env_id, (), 0, 0, 0)
            n, safe = self._verdicts.get(env_id, (0, 0))
        agree = safe * (safe - 1) // 2 + (n - safe) * (n - safe - 1) // 2
        return Agreement(
            got.env_id, got.annotators, got.records, got.identical, got.pairs, n * (n - 1) // 2, agree
        )

    def flag(self, env_id: str, task: str, annotator: str, note: str, env: dict[str, Any]) -> Record:
        """Flag an environment with a comment (ambiguous, broken, worth a second look).

        Args:
            env_id: The environment.
            task: Its task.
            annotator: Who flags it.
            note: The comment (required).
            env: The environment's JSON.

        Raises:
            ConfigError: No comment.
        """
        if not note.strip():
            raise ConfigError("say why the environment is flagged (the comment is what a reviewer reads)")
        return self._meta_record("flag", env_id, task, annotator, note.strip(), env=env)

    def flags(self, env_id: str) -> list[Record]:
        """The flags raised on an environment, oldest first."""
        with self._lock:
            return list(self._flags.get(env_id, ()))

    def flagged(self) -> set[str]:
        """Ids of environments with a flag."""
        with self._lock:
            return set(self._flags)

    # -- writing ------------------------------------------------------------------------------

    def on_change(self, fn: Any) -> None:
        """Call ``fn(record)`` after every record written (e.g. to refresh other tabs)."""
        self._listeners.append(fn)

    def _notify(self, record: Record) -> None:
        for fn in list(self._listeners):
            fn(record)

    def append(self, record: Record) -> Record:
        """Append one record: durable in the store before this returns (under a lock).

        First the records other processes wrote since this one last read are read (see
        :meth:`refresh`), under the store's exclusive hold, so the rules below see all of them.

        Args:
            record: The record to save.

        Raises:
            ConfigError: Its id is already in the log, it is about a record that is not active, or it
                breaks a rule of :meth:`_refuse` (a self-review, another annotator's retraction).
            StoreError: The store refused the write; the log and this session are unchanged.
        """
        return self._append(_canonical(record), idempotent=False)[0]

    def _append(self, record: Record, *, idempotent: bool) -> tuple[Record, bool]:
        """Write a record unless refused; with ``idempotent``, an active same save is returned instead.

        ``record`` is in its task's own form (:func:`_canonical`), so its key indexes: nothing
        after the write can fail."""
        line = (dumps(record.to_json()) + "\n").encode("utf-8")
        if self.read_only:
            raise StoreError(
                f"record {record.record_id} was not saved: session {self.name!r} is open read-only"
            )
        caught: list[Record] = []
        result: tuple[Record, bool] | None = None
        refused: str | None = None
        try:
            with self._lock:
                try:
                    with self._store.writing():
                        caught = self._ingest(self._store.read_new())
                        earlier = self._keys.get(record.key) if idempotent else None
                        if earlier is not None:
                            result = (self._active[earlier], False)
                        else:
                            refused = self._refuse(record)
                            if refused is None:
                                self._store.write(line, record.record_id)
                                self._index(record)
                                result = (record, True)
                    self._save_problem = None  # the store was held and read (and written, unless refused)
                except StoreError as e:  # the store could not be held or read: say which record
                    why = str(e)
                    if "was not saved" not in why:
                        why = f"record {record.record_id} was not saved: {why}"
                    self._save_problem = why
                    raise StoreError(why) from None
                finally:
                    self._take_store_warnings()
        finally:
            for r in caught:
                self._notify(r)
        if refused is not None:
            raise ConfigError(f"record {record.record_id} was not saved: {refused}")
        assert result is not None
        if result[1]:
            self._notify(record)
        return result

    def save(self, record: Record) -> tuple[Record, bool]:
        """Append a record unless the same save is already active (idempotent).

        Returns:
            ``(record, True)`` when written; ``(the earlier record, False)`` when the annotator
            had already saved this trajectory for this environment with this kind (in this
            process or another one sharing the session).
        """
        record = _canonical(record)
        with self._lock:
            earlier = self._keys.get(record.key)
            if earlier is not None:
                return self._active[earlier], False
        return self._append(record, idempotent=True)

    def retract(self, record_id: str, annotator: str, note: str = "") -> Record:
        """Withdraw an active record by appending a retraction (the log stays append-only).

        Args:
            record_id: The record to withdraw.
            annotator: Who withdraws it (the record's own annotator).
            note: Why.

        Raises:
            ConfigError: No active record has that id, or another annotator saved it.
        """
        target = self.get(record_id)
        if target is None:
            raise NotFoundError(f"there is no active record {record_id!r} to retract")
        if target.annotator != annotator:
            raise ConfigError(f"only {target.annotator}, who saved record {record_id}, may retract it")
        return self._meta_record(
            "retraction", target.env_id, target.task, annotator, note, retracts=record_id
        )

    def extend(self, records: Iterable[Record]) -> tuple[int, list[str]]:
        """Append several records (an import), each re-checked like a loaded one.

        What an imported record says about its making is taken as a claim, not a fact: its
        provenance is written with ``"verified": false`` (whatever the file said), so an export
        leaves the model answers it claims to correct out of D_DPO unless asked to keep them.

        Returns:
            ``(how many were new, why each other one was not added)``; a record already in the
            log (same id, or the same save by the same annotator) is counted as not new.
        """
        from safenet_core.annotation.recheck import Rechecker

        records = list(records)
        saves = [r for r in records if r.kind in ("golden", "negative")]
        # Batched per environment, as on load (one verdict at a time took ~8 ms a record).
        verdicts = dict(zip(map(id, saves), Rechecker().many(saves), strict=True)) if self._check else {}
        n = 0
        refused: list[str] = []
        for i, r in enumerate(records, start=1):
            with self._lock:
                why = self._refuse(r) or verdicts.get(id(r))
                if why is None and r.kind in ("golden", "negative") and r.key in self._keys:
                    why = "the same annotator already saved this trajectory here"
            if why is not None:
                refused.append(f"entry {i} (record {r.record_id}): {why}")
                continue
            if r.provenance:
                r = dataclasses.replace(r, provenance={**r.provenance, "verified": False})
            try:  # another process may have saved (or retracted) meanwhile: the store decides
                written = self._append(r, idempotent=r.kind in ("golden", "negative"))[1]
            except ConfigError as e:
                refused.append(f"entry {i} (record {r.record_id}): {str(e).split(': ', 1)[-1]}")
                continue
            if not written:
                refused.append(
                    f"entry {i} (record {r.record_id}): the same annotator already saved this trajectory here"
                )
                continue
            n += 1
        return n, refused

    def set_current(self, annotator: str, env_id: str) -> bool:
        """Remember where an annotator is: in ``session.json`` (replaced atomically), or in the
        database with the drafts when the log is in one (so another server resumes it too).

        Only a convenience for resuming: a disk that refuses the write (full, read-only) leaves the
        old position and a warning (a database: :attr:`Drafts.error`), and never stops the work.

        Args:
            annotator: The annotator.
            env_id: The environment they are on.

        Returns:
            Whether the position is stored.
        """
        if self.read_only:
            return False
        if self.drafts.shared:
            return self.drafts.set_position(annotator, env_id)
        with self._lock:
            meta = self.meta()
            cur = meta.get("current")
            if not isinstance(cur, dict):
                cur = {}
            if cur.get(annotator) == env_id:
                return True
            cur[annotator] = env_id
            meta["current"] = cur
            try:
                self._write_meta(meta)
            except OSError as e:
                self.warnings.append(f"{self.meta_path}: the resume position was not stored: {_why_os(e)}")
                return False
        return True

    def _write_meta(self, meta: dict[str, Any]) -> None:
        _replace_json(self.meta_path, meta)


# A record's provenance is a few fields and a model's answer: past these it is no answer of ours.
PROVENANCE_MAX_BYTES = 64 * 1024


def _provenance_problem(provenance: dict[str, Any]) -> str | None:
    """Why a record's provenance is refused (``None``: it is fine): a non-string model answer or
    source, or more than :data:`PROVENANCE_MAX_BYTES` of JSON."""
    if not provenance:
        return None
    for key in ("origin", "source", "original", "original_status"):
        if key in provenance and not isinstance(provenance[key], str):
            return f"its provenance's `{key}` must be a string"
    size = len(dumps(provenance).encode("utf-8"))
    if size > PROVENANCE_MAX_BYTES:
        return f"its provenance is {size:,} bytes; at most {PROVENANCE_MAX_BYTES:,} are allowed"
    return None


def _why_os(e: OSError) -> str:
    """What a failed write means for the annotator, in words."""
    return stores.why_os(e)


def _short(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else type(e).__name__
    return text if len(text) <= 200 else text[:200] + "…"


def _replace_json(path: Path, obj: Any, *, fsync: bool = True, indent: int | None = 1) -> None:
    """Write ``obj`` to ``path`` atomically (a temporary file, then ``os.replace``)."""
    tmp = path.with_name(f"{path.stem}.{uuid.uuid4().hex}.tmp")
    try:
        with tmp.open("w", encoding="utf-8") as f:
            f.write(json.dumps(obj, sort_keys=True, indent=indent) + "\n")
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def new_record_id() -> str:
    """A fresh record id."""
    return uuid.uuid4().hex
