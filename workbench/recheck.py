"""Re-checking a record before it joins a session: the reward machine has the last word.

A record read from a log or an upload is untrusted: its stored ``status`` may be forged, its
environment edited, its coordinates absurd. :class:`Rechecker` rebuilds the environment from the
record's own JSON, checks that it validates and has the id the record names, and re-runs the
core's check on the trajectory: a golden must be complete and safe, a negative complete and
unsafe. Environments are cached by their JSON, so a log of many records on few environments
loads quickly.
"""

from __future__ import annotations

from safenet_core.domains.common import dumps
from safenet_core.errors import SafenetError
from workbench.sessions import Record
from workbench.tasks import EnvEntry, entry_from_json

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
            view = entry.check(record.trajectory)
        except (SafenetError, ValueError, TypeError) as e:
            return f"its trajectory cannot be checked: {str(e)[:200]}"
        need = _REQUIRED_STATUS[record.kind]
        if not view.complete:
            return f"a {record.kind} must be a complete trajectory; this one is not finished"
        if view.status != need:
            return f"a {record.kind} must be {need}; the reward machine finds it {view.status}"
        return None
