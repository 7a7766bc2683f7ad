"""Each annotator's work in progress, kept where the session's log is.

A draft is one environment's unsaved plan, ``{"steps", "undo", "redo", "origin", "edits",
"saved_at"}``; an annotator also keeps their environment ``filters``. Drafts survive a reload of
the tab and a restart of the server, and a draft is dropped when its plan is saved.

Where they live follows the session's store (:mod:`.stores`):

- ``jsonl``: ``drafts/<annotator>.json`` in the session folder, replaced atomically per edit
  (:class:`FolderDrafts`);
- ``sqlite``: a table ``drafts(annotator, key, body)`` in ``records.sqlite`` (:class:`SqliteDrafts`);
- PostgreSQL: a table ``safenet_drafts(session, annotator, key, body)`` beside the log
  (:class:`PostgresDrafts`), so an annotator who moves to another server of the team finds their
  drafts there.

The two tables also keep the environment each annotator was last on (the key ``current``; a JSON
Lines session keeps it in ``session.json``), so a second server resumes where the first left off.

In the tables each environment's draft is its own row: two servers (or two tabs) that edit
different environments of one annotator never overwrite each other's drafts. Drafts a session
folder still holds as files (a session made before drafts moved into its database) are moved
into the table the first time their annotator's drafts are read; the file is kept as
``<annotator>.json.moved``.

Drafts are written without waiting for the disk (no fsync, ``synchronous=NORMAL`` in SQLite,
``synchronous_commit = off`` in PostgreSQL): a power cut may lose the last edits, never a saved
record. They are a convenience and never stop a save: a write that fails (a full disk, a
``drafts`` path that is a file or a symbolic link, a database that is down) keeps the draft in
memory, :attr:`Drafts.error` says why, and the next write tries again.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import sqlite3
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

__all__ = ["DraftBackend", "Drafts", "FolderDrafts", "PostgresDrafts", "SqliteDrafts"]

FILTERS = "filters"  # the key of an annotator's filters; an environment's draft is "env:<id>"
CURRENT = "current"  # the environment they were last on (a database's; a folder has session.json)
_ENV = "env:"
_RETRY_SECONDS = 5.0  # a database that failed is not asked again for this long (edits stay fast)


class DraftError(Exception):
    """A draft could not be read or written; the message says why, in words."""


class DraftBackend(Protocol):
    """Where an annotator's drafts are kept."""

    where: str  # how messages name the place

    def read(self, annotator: str, key: str | None = None) -> dict[str, Any] | None:
        """``{key: value}`` of an annotator, or only ``key`` (``None``: nothing here yet).

        Raises:
            DraftError: The place cannot be read.
        """
        ...

    def write(self, annotator: str, key: str, value: Any | None) -> None:
        """Store (``None``: drop) one key: :data:`FILTERS` or ``env:<id>``.

        Raises:
            DraftError: The place refused the write (nothing of it is half-written).
        """
        ...

    def adopt(self, annotator: str, values: dict[str, Any]) -> None:
        """Take drafts moved from an older place (keys already present are kept as they are)."""
        ...

    def close(self) -> None:
        """Release what the backend holds open."""
        ...


def _as_keys(obj: Any) -> dict[str, Any]:
    """A drafts file's JSON (``{"envs": {id: draft}, "filters": …}``) as ``{key: value}``."""
    if not isinstance(obj, dict):
        return {}
    out: dict[str, Any] = {}
    envs = obj.get("envs")
    if isinstance(envs, dict):
        out.update({_ENV + str(k): v for k, v in envs.items() if isinstance(v, dict)})
    if FILTERS in obj:
        out[FILTERS] = obj[FILTERS]
    return out


def _as_file(values: dict[str, Any]) -> dict[str, Any]:
    obj: dict[str, Any] = {"envs": {k[len(_ENV) :]: v for k, v in values.items() if k.startswith(_ENV)}}
    if FILTERS in values:
        obj[FILTERS] = values[FILTERS]
    return obj


def _read_file(path: Path) -> Any:
    """A drafts file's JSON; ``None`` when it is missing or unreadable (a draft is a convenience)."""
    try:
        if path.is_symlink():
            return None
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return None


class FolderDrafts:
    """``<folder>/<annotator>.json``: the drafts of a JSON Lines session.

    Each write reads the file again and replaces it atomically, so a second process on the
    session loses at most an edit made in the same instant, never a whole set of drafts.
    """

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.where = str(folder)

    def _path(self, annotator: str) -> Path:
        return self.folder / f"{annotator}.json"

    def read(self, annotator: str, key: str | None = None) -> dict[str, Any] | None:
        if self.folder.is_symlink():
            return None
        obj = _read_file(self._path(annotator))
        values = None if obj is None else _as_keys(obj)
        return values if key is None or values is None else {k: v for k, v in values.items() if k == key}

    def write(self, annotator: str, key: str, value: Any | None) -> None:
        path = self._path(annotator)
        values = self.read(annotator) or {}
        if value is None:
            values.pop(key, None)
        else:
            values[key] = value
        try:
            if self.folder.is_symlink() or path.is_symlink():
                raise OSError(errno.ELOOP, "a symbolic link is never written through")
            self.folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.stem}.{uuid.uuid4().hex}.tmp")
            try:
                tmp.write_text(json.dumps(_as_file(values), sort_keys=True) + "\n", encoding="utf-8")
                os.replace(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)
        except OSError as e:
            raise DraftError(f"{self.folder}: {e.strerror or e}") from None

    def adopt(self, annotator: str, values: dict[str, Any]) -> None:  # the folder is the oldest place
        return None

    def close(self) -> None:
        return None


class SqliteDrafts:
    """The table ``drafts`` of a session's ``records.sqlite``, on a connection of its own.

    A save holds the database for a few milliseconds; a draft write waits at most 2 s for it
    and then fails (the draft is kept in memory), so an edit never waits long on a save.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.where = str(path)
        self._db: sqlite3.Connection | None = None

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            try:
                db = sqlite3.connect(
                    f"file:{self.path}?mode=rwc",
                    uri=True,
                    timeout=2.0,
                    isolation_level=None,
                    check_same_thread=False,  # Drafts' lock serialises every use
                )
                db.execute("PRAGMA synchronous=NORMAL")  # WAL: commits wait for no fsync
                db.execute(
                    "CREATE TABLE IF NOT EXISTS drafts (annotator TEXT NOT NULL, key TEXT NOT NULL, "
                    "body TEXT NOT NULL, PRIMARY KEY (annotator, key))"
                )
            except sqlite3.Error as e:
                raise DraftError(f"{self.path}: {e}") from None
            self._db = db
        return self._db

    def read(self, annotator: str, key: str | None = None) -> dict[str, Any] | None:
        query, params = "SELECT key, body FROM drafts WHERE annotator = ?", [annotator]
        if key is not None:
            query, params = query + " AND key = ?", [annotator, key]
        try:
            return _bodies(self._conn().execute(query, params).fetchall())
        except sqlite3.Error as e:
            raise DraftError(f"{self.path}: {e}") from None

    def write(self, annotator: str, key: str, value: Any | None) -> None:
        try:
            db = self._conn()
            if value is None:
                db.execute("DELETE FROM drafts WHERE annotator = ? AND key = ?", (annotator, key))
            else:
                db.execute(
                    "INSERT INTO drafts (annotator, key, body) VALUES (?, ?, ?) "
                    "ON CONFLICT (annotator, key) DO UPDATE SET body = excluded.body",
                    (annotator, key, json.dumps(value, sort_keys=True)),
                )
        except sqlite3.Error as e:
            raise DraftError(f"{self.path}: {e}") from None

    def adopt(self, annotator: str, values: dict[str, Any]) -> None:
        try:
            db = self._conn()
            db.execute("BEGIN IMMEDIATE")
            try:
                db.executemany(
                    "INSERT INTO drafts (annotator, key, body) VALUES (?, ?, ?) ON CONFLICT DO NOTHING",
                    [(annotator, k, json.dumps(v, sort_keys=True)) for k, v in values.items()],
                )
                db.execute("COMMIT")
            finally:
                if db.in_transaction:
                    db.execute("ROLLBACK")
        except sqlite3.Error as e:
            raise DraftError(f"{self.path}: {e}") from None

    def close(self) -> None:
        if self._db is not None:
            with contextlib.suppress(sqlite3.Error):
                self._db.close()
            self._db = None


class PostgresDrafts:
    """The table ``safenet_drafts`` beside a PostgreSQL session's log, on a connection of its own.

    A database that cannot be reached is not asked again for 5 s: edits stay fast while it is
    down (the drafts are kept in memory) and the first write after that stores them.
    """

    def __init__(self, url: str, session: str, name: str) -> None:
        import psycopg

        self._psycopg = psycopg
        self.url = url
        self.session = session
        self.where = name  # the URL without its password
        self._conn: Any = None
        self._down_until = 0.0

    def _db(self) -> Any:
        if self._conn is not None and not self._conn.closed and not self._conn.broken:
            return self._conn
        if time.monotonic() < self._down_until:
            raise DraftError(f"{self.where} is unreachable; trying again in a few seconds")
        try:
            conn = self._psycopg.connect(self.url, autocommit=True, connect_timeout=3)
            conn.execute("SET synchronous_commit TO off")
        except self._psycopg.Error as e:
            self._down_until = time.monotonic() + _RETRY_SECONDS
            raise DraftError(f"{self.where} is unreachable: {_first_line(e)}") from None
        self._conn = conn
        return conn

    def _run(self, query: str, params: Any, *, many: bool = False) -> list[Any]:
        db = self._db()
        try:
            if many:
                with db.transaction(), db.cursor() as cur:
                    cur.executemany(query, params)
                return []
            cur = db.execute(query, params)
            return list(cur.fetchall()) if cur.description is not None else []
        except self._psycopg.Error as e:
            if db.broken or db.closed:
                self._down_until = time.monotonic() + _RETRY_SECONDS
            raise DraftError(f"{self.where}: {_first_line(e)}") from None

    def read(self, annotator: str, key: str | None = None) -> dict[str, Any] | None:
        query = "SELECT key, body FROM safenet_drafts WHERE session = %s AND annotator = %s"
        if key is None:
            return _bodies(self._run(query, (self.session, annotator)))
        return _bodies(self._run(query + " AND key = %s", (self.session, annotator, key)))

    def write(self, annotator: str, key: str, value: Any | None) -> None:
        if value is None:
            query = "DELETE FROM safenet_drafts WHERE session = %s AND annotator = %s AND key = %s"
            self._run(query, (self.session, annotator, key))
            return
        self._run(
            "INSERT INTO safenet_drafts (session, annotator, key, body) VALUES (%s, %s, %s, %s) "
            "ON CONFLICT (session, annotator, key) DO UPDATE SET body = EXCLUDED.body",
            (self.session, annotator, key, json.dumps(value, sort_keys=True)),
        )

    def adopt(self, annotator: str, values: dict[str, Any]) -> None:
        query = (
            "INSERT INTO safenet_drafts (session, annotator, key, body) VALUES (%s, %s, %s, %s) "
            "ON CONFLICT DO NOTHING"
        )
        rows = [(self.session, annotator, k, json.dumps(v, sort_keys=True)) for k, v in values.items()]
        self._run(query, rows, many=True)

    def close(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
            self._conn = None


def _first_line(e: BaseException) -> str:
    lines = str(e).strip().splitlines()
    return lines[0][:200] if lines else type(e).__name__


def _bodies(rows: list[Any]) -> dict[str, Any] | None:
    """Rows of ``(key, body)`` as ``{key: value}`` (``None`` when there are none); a body that is
    not JSON is left out."""
    if not rows:
        return None
    out: dict[str, Any] = {}
    for key, body in rows:
        with contextlib.suppress(ValueError, RecursionError):
            out[str(key)] = json.loads(body)
    return out


class Drafts:
    """An annotator's drafts through a backend, kept in memory where the backend fails.

    Every read asks the backend (another server of the session may have written), and overlays
    the writes the backend refused in this process.

    Args:
        backend: Where the drafts live.
        legacy: A ``drafts`` folder whose files move into ``backend`` on first read (for a
            backend that is not that folder).
        check_name: Refuses (raises) an annotator name that is no valid name.

    Attributes:
        error: Why the last write failed (``None`` when it succeeded).
    """

    def __init__(
        self, backend: DraftBackend, legacy: Path | None = None, check_name: Callable[[str], object] = str
    ) -> None:
        self.backend = backend
        self.check_name = check_name
        self.legacy = legacy
        self.error: str | None = None
        self._lock = threading.RLock()
        self._unstored: dict[str, dict[str, Any]] = {}  # annotator -> key -> value (None: dropped)
        self._adopted: set[str] = set()  # annotators whose legacy file was looked at

    def _values(self, annotator: str, only: str | None = None) -> dict[str, Any]:
        self.check_name(annotator)
        if annotator not in self._adopted:
            self._adopt(annotator)
        try:
            values = self.backend.read(annotator, only) or {}
        except DraftError as e:
            self.error = f"drafts cannot be read ({e}); saving still works"
            values = {}
        for key, value in self._unstored.get(annotator, {}).items():
            if only is not None and key != only:
                continue
            if value is None:
                values.pop(key, None)
            else:
                values[key] = value
        return values

    def _adopt(self, annotator: str) -> None:
        """Move ``legacy/<annotator>.json`` into the backend (the file is kept as ``.moved``)."""
        self._adopted.add(annotator)
        if self.legacy is None:
            return
        path = self.legacy / f"{annotator}.json"
        obj = _read_file(path)
        if obj is None:
            return
        try:
            self.backend.adopt(annotator, _as_keys(obj))
            os.replace(path, path.with_name(path.name + ".moved"))
        except (DraftError, OSError) as e:
            self._adopted.discard(annotator)  # tried again on the next read
            where = self.backend.where
            self.error = f"drafts in {path} were not moved into {where} ({e}); saving still works"

    def load(self, annotator: str) -> dict[str, Any]:
        """An annotator's drafts as ``{"envs": {env_id: draft}, "filters": …}`` (empty: none)."""
        with self._lock:
            return _as_file(self._values(annotator))

    def get(self, annotator: str, env_id: str) -> dict[str, Any] | None:
        """The draft of one environment, or ``None``."""
        with self._lock:
            draft = self._values(annotator, _ENV + env_id).get(_ENV + env_id)
        return draft if isinstance(draft, dict) else None

    def put(self, annotator: str, env_id: str, draft: dict[str, Any] | None) -> None:
        """Store (or with ``None`` drop) the draft of one environment."""
        if draft is None and self.get(annotator, env_id) is None:
            return  # nothing to drop: no write (and no file for a name typed half-way)
        self._write(annotator, _ENV + env_id, draft)

    def set_filters(self, annotator: str, filters: dict[str, Any]) -> None:
        """Remember the annotator's environment filters."""
        self._write(annotator, FILTERS, filters)

    @property
    def shared(self) -> bool:
        """Whether the drafts live in the session's database (with the resume position)."""
        return not isinstance(self.backend, FolderDrafts)

    def position(self, annotator: str) -> str | None:
        """The environment an annotator was last on, as :meth:`set_position` stored it."""
        with self._lock:
            value = self._values(annotator, CURRENT).get(CURRENT)
        return value if isinstance(value, str) else None

    def set_position(self, annotator: str, env_id: str) -> bool:
        """Remember where an annotator is; returns whether it is stored (else :attr:`error`)."""
        if self.position(annotator) == env_id:
            return True
        self._write(annotator, CURRENT, env_id)
        return self.error is None

    def _write(self, annotator: str, key: str, value: Any | None) -> None:
        self.check_name(annotator)
        with self._lock:
            pending = self._unstored.setdefault(annotator, {})
            pending[key] = value
            try:
                for k, v in list(pending.items()):  # what failed before goes first, then this edit
                    self.backend.write(annotator, k, v)
                    del pending[k]
            except DraftError as e:
                self.error = f"drafts are not being stored ({e}); saving still works"
                return
            self.error = None

    def close(self) -> None:
        """Release the backend."""
        with self._lock:
            self.backend.close()
