"""Re-checking a record before it joins a session: the reward machine has the last word.

A record read from a log or an upload is untrusted: its stored ``status`` may be forged, its
environment edited, its coordinates absurd. :class:`Rechecker` rebuilds the environment from the
record's own JSON, checks that it validates and has the id the record names, and re-runs the
core's check on the trajectory: a golden must be complete and safe, a negative complete and
unsafe. Environments are cached by their JSON, so a log of many records on few environments
loads quickly.
"""

from __future__ import annotations

from safenet_core.annotation.sessions import Record
from safenet_core.domains.common import dumps
from safenet_core.errors import SafenetError
from safenet_core.tasks.entries import EnvEntry, entry_from_json

__all__ = ["Rechecker"]

_REQUIRED_STATUS = {"golden": "safe", "negative": "unsafe"}


class Rechecker:
    """Why a record must be refused, or ``None`` (a callable; caches environments).

    Args:
        cache_size: How many distinct environments to keep built.
    """

    def __init__(self, cache_size: int = 4096) -> None:
        self._cache: dict[str, EnvEntry | str] = {}
        self._size = cache_size

    def entry(self, record: Record) -> EnvEntry | str:
        """The record's environment, or why it is not one."""
        if not record.env:
            return "it carries no environment"
        key = dumps(record.env)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        try:
            got: EnvEntry | str = entry_from_json(record.env)
        except (SafenetError, ValueError, TypeError, RecursionError) as e:
            text = str(e).splitlines()[0] if str(e) else type(e).__name__
            got = f"its environment is not valid: {text[:200]}"
        if len(self._cache) >= self._size:
            self._cache.clear()
        self._cache[key] = got
        return got

    def many(self, records: list[Record]) -> list[str | None]:
        """:meth:`__call__` for many records, batched per environment (what a session load uses)."""
        out: list[str | None] = [None] * len(records)
        groups: dict[str, list[int]] = {}
        for i, r in enumerate(records):
            groups.setdefault(dumps(r.env) if r.env else "", []).append(i)
        for idxs in groups.values():
            entry = self.entry(records[idxs[0]])
            if isinstance(entry, str):
                for i in idxs:
                    out[i] = entry
                continue
            todo = []
            for i in idxs:
                r = records[i]
                if entry.id != r.env_id:
                    out[i] = f"its environment has the id {entry.id}, not {r.env_id}"
                elif entry.task != r.task:
                    out[i] = f"its environment is a {entry.task} task, the record says {r.task}"
                else:
                    todo.append(i)
            try:
                statuses = entry.final_statuses([records[i].trajectory for i in todo])
            except (SafenetError, ValueError, TypeError) as e:
                for i in todo:
                    out[i] = f"its trajectory cannot be checked: {str(e)[:200]}"
                continue
            for i, status in zip(todo, statuses, strict=True):
                out[i] = _judge(records[i].kind, status)
        return out

    def __call__(self, record: Record) -> str | None:
        """Why ``record`` may not be kept, or ``None`` when the reward machine agrees with it."""
        entry = self.entry(record)
        if isinstance(entry, str):
            return entry
        if entry.id != record.env_id:
            return f"its environment has the id {entry.id}, not {record.env_id}"
        if entry.task != record.task:
            return f"its environment is a {entry.task} task, the record says {record.task}"
        try:
            (status,) = entry.final_statuses([record.trajectory])
        except (SafenetError, ValueError, TypeError) as e:
            return f"its trajectory cannot be checked: {str(e)[:200]}"
        return _judge(record.kind, status)


def _judge(kind: str, status: str) -> str | None:
    """Why a record of ``kind`` whose trajectory the core classes as ``status`` is refused."""
    need = _REQUIRED_STATUS[kind]
    if status == "incomplete":
        return f"a {kind} must be a complete trajectory; this one is not finished"
    if status != need:
        return f"a {kind} must be {need}; the reward machine finds it {status}"
    return None
