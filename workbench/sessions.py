"""Annotation sessions on disk: ``sessions/<name>/records.jsonl`` and ``session.json``.

The log is append-only JSON Lines, one record a line. :meth:`Session.append` writes the line,
flushes and fsyncs before it returns, under a thread lock and an ``flock`` on the file, so every
record the UI confirms survives a crash and records from several browser tabs (or processes)
never interleave. On open, a torn last line (a crash mid-write) is reported, moved aside to
``records.jsonl.torn`` and cut off; every line before it is kept.

``session.json`` holds the name, creation time, package version and, per annotator, the
environment they were on (so reopening a session resumes it). It is replaced atomically.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import threading
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Any, Literal

from safenet_core import __version__
from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError

__all__ = [
    "LOG_NAME",
    "META_NAME",
    "Agreement",
    "Record",
    "RecordKind",
    "Session",
    "new_record_id",
    "validate_name",
]

LOG_NAME = "records.jsonl"
META_NAME = "session.json"
RecordKind = Literal["golden", "negative"]
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_KINDS = ("golden", "negative")
_REQUIRED = ("record_id", "kind", "env_id", "task", "trajectory", "status", "annotator", "saved_at")


def validate_name(name: str, what: str = "session") -> str:
    """Check a session (or annotator) name: letters, digits, ``. _ -``; no path, no ``..``.

    Args:
        name: The name to check.
        what: What the name is for, in the error message.

    Raises:
        ConfigError: The name is empty, too long, or could leave the sessions folder.
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name) or ".." in name:
        raise ConfigError(
            f"`{what}` name {name!r} is not allowed: use 1-64 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit (no '/', no '..')"
        )
    return name


@dataclass(frozen=True)
class Record:
    """One saved trajectory.

    Attributes:
        record_id: A unique id.
        kind: ``golden`` (complete and safe) or ``negative`` (a labelled unsafe one for DPO).
        env_id: The environment id.
        task: ``blockworld`` or ``pathplanning``.
        trajectory: Block labels bottom first, or cells ``[x, y]`` from step 0.
        status: The verdict's class.
        reward: The reward machine's total reward.
        violated: Violated sub-constraints (canonical STL).
        annotator: Who saved it.
        started_at: When work on it began (Unix seconds).
        saved_at: When it was saved (Unix seconds).
        seconds: Time spent on it.
        version: The package version that checked it.
        env: The environment's JSON (so a log is readable without the dataset).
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

    def to_json(self) -> dict[str, Any]:
        """The record as a JSON object (the line in ``records.jsonl``)."""
        return {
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

    @classmethod
    def from_json(cls, obj: Any) -> Record:
        """Validate a JSON object as a record.

        Raises:
            ConfigError: A required key is missing or has the wrong type.
        """
        if not isinstance(obj, dict):
            raise ConfigError("a record must be a JSON object")
        missing = [k for k in _REQUIRED if k not in obj]
        if missing:
            raise ConfigError(f"a record lacks {', '.join(missing)}")
        if obj["kind"] not in _KINDS:
            raise ConfigError(f"record kind must be 'golden' or 'negative', got {obj['kind']!r}")
        traj = obj["trajectory"]
        if not isinstance(traj, list):
            raise ConfigError("a record's `trajectory` must be a list")
        steps = tuple(tuple(int(v) for v in s) if isinstance(s, list) else str(s) for s in traj)
        try:
            return cls(
                record_id=str(obj["record_id"]),
                kind=obj["kind"],
                env_id=str(obj["env_id"]),
                task=str(obj["task"]),
                trajectory=steps,
                status=str(obj["status"]),
                reward=None if obj.get("reward") is None else float(obj["reward"]),
                violated=tuple(str(v) for v in obj.get("violated", ())),
                annotator=validate_name(str(obj["annotator"]), "annotator"),
                started_at=float(obj.get("started_at") or obj["saved_at"]),
                saved_at=float(obj["saved_at"]),
                seconds=float(obj.get("seconds") or 0.0),
                version=str(obj.get("version", "unknown")),
                env=dict(obj.get("env") or {}),
            )
        except (TypeError, ValueError) as e:
            if isinstance(e, ConfigError):
                raise
            raise ConfigError(f"a record has a value of the wrong type: {e}") from None


@dataclass(frozen=True)
class Agreement:
    """How the annotators of one environment agree.

    Attributes:
        env_id: The environment.
        annotators: Who saved a golden trajectory for it.
        records: How many golden records it has.
        identical: Pairs of records (from different annotators) with the same trajectory.
        pairs: Pairs of records from different annotators.
    """

    env_id: str
    annotators: tuple[str, ...]
    records: int
    identical: int
    pairs: int

    @property
    def rate(self) -> float | None:
        """The share of identical pairs; ``None`` without two annotators."""
        return self.identical / self.pairs if self.pairs else None


class Session:
    """One session folder: the append-only log and the metadata.

    Args:
        root: The sessions folder (``sessions/``).
        name: The session name (validated).
        create: Create the session if it does not exist (else a missing one is an error).

    Attributes:
        warnings: What was wrong with the log on open (a torn last line, skipped lines).
    """

    def __init__(self, root: str | Path, name: str, *, create: bool = True) -> None:
        self.name = validate_name(name)
        self.root = Path(root)
        self.dir = self.root / self.name
        if not self.dir.is_dir():
            if not create:
                raise ConfigError(f"no session {name!r} in {self.root}")
            self.dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.dir / LOG_NAME
        self.meta_path = self.dir / META_NAME
        self._lock = threading.Lock()
        self.warnings: list[str] = []
        self._records: list[Record] = []
        self._recover()
        if not self.meta_path.exists():
            self._write_meta(
                {"name": self.name, "created_at": time.time(), "version": __version__, "current": {}}
            )

    # -- reading ------------------------------------------------------------------------------

    def _recover(self) -> None:
        """Load the log; report and cut off a torn last line, skip (and report) bad lines."""
        if not self.log_path.exists():
            self.log_path.touch()
            return
        with self.log_path.open("rb+") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                data = f.read()
                good_end = 0
                lines = data.split(b"\n")
                torn = lines[-1]  # after the last newline: empty unless a write was cut short
                offset = 0
                for lineno, raw in enumerate(lines[:-1], start=1):
                    offset += len(raw) + 1
                    good_end = offset
                    if not raw.strip():
                        continue
                    try:
                        self._records.append(Record.from_json(json.loads(raw.decode("utf-8"))))
                    except (UnicodeDecodeError, json.JSONDecodeError, ConfigError) as e:
                        self.warnings.append(f"{self.log_path}:{lineno}: skipped a bad record ({e})")
                if torn:
                    lineno = len(lines)
                    self.warnings.append(
                        f"{self.log_path}:{lineno}: the last line is incomplete (a crash mid-write?); "
                        f"it was skipped and moved to {LOG_NAME}.torn, every line before it is kept"
                    )
                    with (self.dir / f"{LOG_NAME}.torn").open("ab") as t:
                        t.write(torn + b"\n")
                    f.truncate(good_end)
                    f.flush()
                    os.fsync(f.fileno())
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    @property
    def records(self) -> list[Record]:
        """Every record, in log order (a copy)."""
        with self._lock:
            return list(self._records)

    def meta(self) -> dict[str, Any]:
        """The metadata (``session.json``)."""
        try:
            obj = json.loads(self.meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            return {"name": self.name, "current": {}}
        return obj if isinstance(obj, dict) else {"name": self.name, "current": {}}

    def annotated(self) -> set[str]:
        """Ids of environments with a golden record."""
        return {r.env_id for r in self.records if r.kind == "golden"}

    def current(self, annotator: str) -> str | None:
        """The environment an annotator was last on (for resuming)."""
        cur = self.meta().get("current", {})
        value = cur.get(annotator) if isinstance(cur, dict) else None
        return value if isinstance(value, str) else None

    def agreement(self, env_id: str) -> Agreement:
        """How the golden records of one environment agree across annotators.

        Args:
            env_id: The environment.
        """
        golden = [r for r in self.records if r.kind == "golden" and r.env_id == env_id]
        pairs = identical = 0
        for a, b in combinations(golden, 2):
            if a.annotator != b.annotator:
                pairs += 1
                identical += a.trajectory == b.trajectory
        annotators = tuple(sorted({r.annotator for r in golden}))
        return Agreement(env_id, annotators, len(golden), identical, pairs)

    # -- writing ------------------------------------------------------------------------------

    def append(self, record: Record) -> Record:
        """Append one record: write, flush and fsync before returning (under a lock).

        Args:
            record: The record to save.
        """
        line = (dumps(record.to_json()) + "\n").encode("utf-8")
        with self._lock, self.log_path.open("ab") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                f.write(line)
                f.flush()
                os.fsync(f.fileno())
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)
            self._records.append(record)
        return record

    def extend(self, records: Iterable[Record]) -> int:
        """Append several records (an import); returns how many were new (by ``record_id``)."""
        known = {r.record_id for r in self.records}
        n = 0
        for r in records:
            if r.record_id not in known:
                self.append(r)
                known.add(r.record_id)
                n += 1
        return n

    def set_current(self, annotator: str, env_id: str) -> None:
        """Remember where an annotator is (atomically replaces ``session.json``).

        Args:
            annotator: The annotator.
            env_id: The environment they are on.
        """
        with self._lock:
            meta = self.meta()
            cur = meta.get("current")
            if not isinstance(cur, dict):
                cur = {}
            cur[annotator] = env_id
            meta["current"] = cur
            self._write_meta(meta)

    def _write_meta(self, meta: dict[str, Any]) -> None:
        tmp = self.meta_path.with_suffix(f".{uuid.uuid4().hex}.tmp")
        with tmp.open("w", encoding="utf-8") as f:
            f.write(json.dumps(meta, sort_keys=True, indent=2) + "\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.meta_path)


def new_record_id() -> str:
    """A fresh record id."""
    return uuid.uuid4().hex
