"""Where a session's log lives: a JSON Lines file or an SQLite database, behind one interface.

A log is a sequence of lines, each one record's JSON exactly as :meth:`Record.to_json` wrote it
(the format is the same in every store, and JSON Lines stays the interchange format: ``session
export`` writes ``records.jsonl`` from any store). :class:`~safenet_core.annotation.sessions.
Session` keeps the records in memory and asks its store for three things:

- :meth:`LogStore.load`: every line, on open;
- :meth:`LogStore.writing`: an exclusive hold on the log (other processes wait), inside which
  :meth:`LogStore.read_new` returns the lines other processes wrote since this one last read,
  and :meth:`LogStore.write` makes one line durable, all of it or nothing;
- :meth:`LogStore.changed`: a cheap look whether another process wrote (for polling).

So several processes (two workbench servers, a server and ``session import``) can share one
session: a save first catches up with what the others wrote, then is checked against all of it
(an id already used, the same save twice, a review of a record someone retracted), under the
hold, so every confirmed record is in the log once.

The stores:

- ``jsonl``: ``records.jsonl``, append-only, ``flock`` for the hold, ``fsync`` per line; a torn
  last line (a crash mid-write) is moved to ``records.jsonl.torn`` (see :class:`JsonlStore`).
- ``sqlite``: ``records.sqlite`` (the standard library's ``sqlite3``), a table ``log(seq, record_id,
  line)`` in WAL mode with ``synchronous=FULL``: a save is one committed transaction, and the
  hold is ``BEGIN IMMEDIATE`` (see :class:`SqliteStore`). A row deleted behind the store's back
  leaves a gap in ``seq`` (it is ``AUTOINCREMENT``, never reused), reported on open; a row edited
  behind its back is another line, so the verdict cache does not know it and the reward machine
  re-checks it.

:func:`migrate_jsonl` moves a ``records.jsonl`` session into SQLite without losing a line (the old
file is kept beside it as ``records.jsonl.migrated``).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Protocol

from safenet_core.errors import ConfigError, NotFoundError, StoreError

__all__ = [
    "DEFAULT_STORE",
    "JSONL_NAME",
    "MIGRATED_NAME",
    "SQLITE_NAME",
    "STORES",
    "JsonlStore",
    "LogStore",
    "PostgresStore",
    "SqliteStore",
    "is_postgres",
    "list_postgres_sessions",
    "migrate_jsonl",
    "open_store",
    "store_kind",
    "validate_store",
]

JSONL_NAME = "records.jsonl"
SQLITE_NAME = "records.sqlite"
MIGRATED_NAME = "records.jsonl.migrated"
DEFAULT_STORE = "sqlite"  # a new session's, when none is asked for
STORES = ("jsonl", "sqlite")  # and a PostgreSQL URL, postgresql://…
_PG_SCHEMES = ("postgresql://", "postgres://")
# One line of the log: (its number in the store: a line number or a row's seq, its bytes).
Line = tuple[int, bytes]


class LogStore(Protocol):
    """What a :class:`~safenet_core.annotation.sessions.Session` needs of the place its log lives."""

    kind: str
    path: Path
    name: str  # how messages and the UI name the log (a file's path, a URL without its password)
    warnings: list[str]
    unreachable: str | None  # why the last :meth:`changed` could not reach the store (else None)

    def where(self, n: int) -> str:
        """How a message names line (or row) ``n``."""
        ...

    def load(self) -> list[Line]:
        """Every complete line (a torn tail is reported in :attr:`warnings` and kept apart)."""
        ...

    def writing(self) -> contextlib.AbstractContextManager[None]:
        """Hold the log exclusively (other processes' saves wait) for a catch-up and a write."""
        ...

    def read_new(self) -> list[Line]:
        """The complete lines written since the last :meth:`load`, :meth:`read_new` or :meth:`write`."""
        ...

    def write(self, line: bytes, record_id: str) -> None:
        """Make one line durable, inside :meth:`writing` (all of it or nothing: :class:`StoreError`)."""
        ...

    def changed(self) -> bool:
        """Whether the log may hold lines this process has not read (cheap; for polling).

        Safe to call without the session's lock, from the polling thread only: it uses a handle
        of its own, so a slow or unreachable database never holds up a save or a tab's read."""
        ...

    def dump(self) -> bytes:
        """The whole log as JSON Lines (one line a record, each ending in a newline)."""
        ...

    def close(self) -> None:
        """Release what the store holds open."""
        ...


def is_postgres(wanted: str | None) -> bool:
    """Whether ``wanted`` is a PostgreSQL URL (``postgresql://…`` or ``postgres://…``)."""
    return wanted is not None and wanted.startswith(_PG_SCHEMES)


def store_kind(folder: Path, wanted: str | None, default: str = DEFAULT_STORE) -> str:
    """Which store a session folder uses: the one it has (SQLite once migrated), else ``wanted``.

    A PostgreSQL URL is always its own store (``postgresql``): the folder then holds only the
    session's drafts, ``session.json`` and verdict cache.

    Args:
        folder: The session folder.
        wanted: The store asked for (``None``: whatever the folder has, else ``default``).
        default: The store of a new session when none is asked for.

    Raises:
        ConfigError: ``wanted`` names no store, or asks for JSON Lines on a session already in SQLite.
    """
    validate_store(wanted)
    if is_postgres(wanted):
        return "postgresql"
    if (folder / SQLITE_NAME).exists():
        if wanted == "jsonl":
            raise ConfigError(
                f"session {folder.name!r} is stored in SQLite ({folder / SQLITE_NAME}); it cannot be "
                "opened as JSON Lines (`safenet session export` writes its records.jsonl)"
            )
        return "sqlite"
    if wanted is not None:
        return wanted
    return "jsonl" if (folder / JSONL_NAME).exists() else default


def validate_store(wanted: str | None) -> str | None:
    """``wanted`` when it names a store (or is ``None``).

    Raises:
        ConfigError: It names no store.
    """
    if wanted is not None and wanted not in STORES and not is_postgres(wanted):
        raise ConfigError(
            f"`--store` must be one of {', '.join(STORES)} or a postgresql:// URL, "
            f"got {_redact(wanted)!r:.80}"
        )
    return wanted


def _redact(url: str) -> str:
    """A URL without its password (for messages)."""
    head, at, tail = url.rpartition("@")
    if not at or "://" not in head:
        return url
    scheme, _, auth = head.partition("://")
    user = auth.split(":", 1)[0]
    return f"{scheme}://{user}{':***' if ':' in auth else ''}@{tail}"


def open_store(folder: Path, kind: str, *, read_only: bool, url: str | None = None) -> LogStore:
    """The store of a session folder (see :func:`store_kind`; ``url`` for ``postgresql``)."""
    if kind == "postgresql":
        assert url is not None
        return PostgresStore(url, folder.name, read_only=read_only)
    if kind == "sqlite":
        return SqliteStore(folder / SQLITE_NAME, read_only=read_only)
    return JsonlStore(folder / JSONL_NAME, read_only=read_only)


def why_os(e: OSError, log_name: str = JSONL_NAME) -> str:
    """What a failed write means for the annotator, in words."""
    if e.errno == errno.ENOSPC or e.errno == errno.EDQUOT:
        return "the disk is full; free some space and save again (nothing was written)"
    if e.errno == errno.EROFS:
        return "the disk is read-only (nothing was written)"
    if e.errno == errno.ELOOP:
        return f"{log_name} is a symbolic link; a session log must be a real file (nothing was written)"
    return f"{e.strerror or type(e).__name__} (nothing was written)"


class JsonlStore:
    """``records.jsonl``: append-only JSON Lines, ``flock``-ed and fsynced per line.

    On :meth:`load`, a torn last line (a crash mid-write) is reported, moved aside to
    ``records.jsonl.torn`` and cut off (read-only: reported and left on disk). A write the disk
    refuses is cut back, so the log is as it was, and a torn tail another process left is fenced
    (moved aside) before the next line is written.

    Args:
        path: The log file.
        read_only: Read and report only: nothing is created, cut or written.
    """

    kind = "jsonl"
    unreachable: str | None = None  # a file is always there to be looked at

    def __init__(self, path: Path, *, read_only: bool) -> None:
        self.path = path
        self.read_only = read_only
        self.warnings: list[str] = []
        self._offset = 0  # bytes read so far (always at a line boundary)
        self._lines = 0  # lines read so far (for line numbers)
        self._fd: int | None = None  # open while writing() holds the log
        self.name = str(path)

    @property
    def _torn_path(self) -> Path:
        return self.path.with_name(f"{self.path.name}.torn")

    def where(self, n: int) -> str:
        return f"{self.path}:{n}"

    def load(self) -> list[Line]:
        if not self.path.exists():
            if not self.read_only:
                self.path.touch()
            return []
        flags = os.O_RDONLY if self.read_only else os.O_RDWR
        with os.fdopen(os.open(self.path, flags | os.O_NOFOLLOW), "rb" if self.read_only else "rb+") as f:
            fcntl.flock(f, fcntl.LOCK_SH if self.read_only else fcntl.LOCK_EX)
            try:
                data = f.read()
                lines = data.split(b"\n")
                torn = lines[-1]  # after the last newline: empty unless a write was cut short
                self._offset = len(data) - len(torn)
                self._lines = len(lines) - 1
                if torn and self.read_only:
                    self.warnings.append(
                        f"{self.path}:{len(lines)}: the last line is incomplete (a crash mid-write, "
                        "or a save in progress); it was skipped, every line before it is kept"
                    )
                elif torn:
                    self.warnings.append(
                        f"{self.path}:{len(lines)}: the last line is incomplete (a crash mid-write?); "
                        f"it was skipped and moved to {self._torn_path.name}, every line before it is kept"
                    )
                    with self._torn_path.open("ab") as t:
                        t.write(torn + b"\n")
                    f.truncate(self._offset)
                    f.flush()
                    os.fsync(f.fileno())
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)
        return [(n, raw) for n, raw in enumerate(lines[:-1], start=1) if raw.strip()]

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        if self.read_only:
            raise StoreError(f"{self.path} is open read-only")
        moved = self.path.with_name(SQLITE_NAME)
        try:
            if moved.exists():
                raise OSError(errno.ESTALE, "moved")
            fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as e:
            raise StoreError(self._why(e)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            if moved.exists():  # migrated to SQLite while this process waited for the lock
                if os.fstat(fd).st_size == 0:
                    with contextlib.suppress(OSError):
                        os.unlink(self.path)
                raise StoreError(self._why(OSError(errno.ESTALE, "moved")))
            self._fd = fd
            self._fence(fd)
            yield
        except StoreError:
            raise
        except OSError as e:
            raise StoreError(self._why(e)) from None
        finally:
            self._fd = None
            os.close(fd)  # closing releases the flock

    def _why(self, e: OSError) -> str:
        if e.errno == errno.ESTALE:
            return (
                f"the session was moved into SQLite ({SQLITE_NAME}) by another process; reopen it "
                "(nothing was written)"
            )
        return why_os(e, self.path.name)

    def read_new(self) -> list[Line]:
        fd = self._fd
        if fd is None:
            return self._peek()
        size = os.fstat(fd).st_size
        if size < self._offset:
            raise StoreError(
                f"{self.path} is shorter than when it was read ({size:,} < {self._offset:,} bytes): it "
                "was cut behind the session's back; reopen the session (nothing was written)"
            )
        return self._take(os.pread(fd, size - self._offset, self._offset))

    def _peek(self) -> list[Line]:
        """New complete lines, read under a shared lock (outside :meth:`writing`)."""
        try:
            with os.fdopen(os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW), "rb") as f:
                fcntl.flock(f, fcntl.LOCK_SH)
                f.seek(self._offset)
                data = f.read()
        except OSError:
            return []
        return self._take(data)

    def _take(self, data: bytes) -> list[Line]:
        end = data.rfind(b"\n") + 1  # a tail without a newline is a write in flight (or torn)
        lines = data[:end].split(b"\n")[:-1]
        first = self._lines + 1
        self._offset += end
        self._lines += len(lines)
        return [(n, raw) for n, raw in enumerate(lines, start=first) if raw.strip()]

    def write(self, line: bytes, record_id: str) -> None:
        fd = self._fd
        assert fd is not None, "write() outside writing()"
        size = os.fstat(fd).st_size
        try:
            view = memoryview(line)
            while view:
                view = view[os.write(fd, view) :]
            os.fsync(fd)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)
                os.fsync(fd)
            raise StoreError(f"record {record_id} was not saved: {self._why(e)}") from None
        self._offset = size + len(line)
        self._lines += 1

    def _fence(self, fd: int) -> None:
        """Cut a torn tail off the log (moved to ``records.jsonl.torn``)."""
        size = os.fstat(fd).st_size
        if size == 0 or os.pread(fd, 1, size - 1) == b"\n":
            return
        start = size
        while start > 0:  # back to the byte after the last newline
            chunk = os.pread(fd, min(start, 65536), max(0, start - 65536))
            cut = chunk.rfind(b"\n")
            if cut >= 0:
                start = start - len(chunk) + cut + 1
                break
            start -= len(chunk)
        torn = os.pread(fd, size - start, start)
        with contextlib.suppress(OSError), self._torn_path.open("ab") as t:
            t.write(torn + b"\n")
        os.ftruncate(fd, start)
        os.fsync(fd)
        self.warnings.append(
            f"{self.path}: its last {size - start} bytes were an incomplete line (a write cut "
            f"short); they were moved to {self._torn_path.name} before the next record was written"
        )

    def changed(self) -> bool:
        try:
            return os.stat(self.path).st_size > self._offset
        except OSError:
            return False

    def dump(self) -> bytes:
        data = self.path.read_bytes()
        return data[: data.rfind(b"\n") + 1]

    def close(self) -> None:
        pass


_SCHEMA = """
CREATE TABLE IF NOT EXISTS log (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    record_id TEXT,
    line BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS store (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


def _wal(db: sqlite3.Connection, seconds: float = 30.0) -> None:
    """Switch ``db`` to WAL, waiting for the others that open it. SQLite answers "database is
    locked" at once, without the busy timeout, to a connection that switches a new database to
    WAL while another one does (processes opening one new session together: 4 of 240 opens
    failed so), so the switch is retried here, up to the timeout the other statements have."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            db.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as e:
            if "locked" not in str(e) or time.monotonic() > deadline:
                raise
            time.sleep(0.01)


class SqliteStore:
    """``records.sqlite``: the log as rows of one table, a save one committed transaction.

    WAL mode with ``synchronous=FULL`` (a committed save survives a power cut), ``BEGIN
    IMMEDIATE`` for the hold (other processes' saves wait up to 30 s). A write the disk refuses
    (``SQLITE_FULL``, an I/O error) is rolled back: the log is as it was and :class:`StoreError`
    says why.

    Args:
        path: The database file.
        read_only: Open it read-only (``mode=ro``): nothing is created or written.
    """

    kind = "sqlite"
    unreachable: str | None = None

    def __init__(self, path: Path, *, read_only: bool) -> None:
        self.path = path
        self.read_only = read_only
        self.warnings: list[str] = []
        self.name = str(path)
        self._seq = 0  # the last row read
        self._probe: sqlite3.Connection | None = None  # changed()'s own connection
        if path.is_symlink():
            raise ConfigError(f"{path} is a symbolic link; a session's files must be real files")
        if read_only and not path.exists():
            raise NotFoundError(f"{path} does not exist")
        try:
            self._db = sqlite3.connect(
                f"file:{path}?mode={'ro' if read_only else 'rwc'}",
                uri=True,
                timeout=30.0,
                isolation_level=None,  # transactions are explicit
                check_same_thread=False,  # the session's lock serialises every use
            )
            if not read_only:
                _wal(self._db)
                self._db.execute("PRAGMA synchronous=FULL")
                self._db.executescript(_SCHEMA)
        except sqlite3.Error as e:
            raise StoreError(f"cannot open the session database {path}: {e}") from None

    def where(self, n: int) -> str:
        return f"{self.path} row {n}"

    def load(self) -> list[Line]:
        return self._rows()

    def _rows(self) -> list[Line]:
        try:
            query = "SELECT seq, line FROM log WHERE seq > ? ORDER BY seq"
            rows = self._db.execute(query, (self._seq,)).fetchall()
        except sqlite3.Error as e:
            if self._seq == 0 and "no such table" in str(e):
                return []  # an empty database a read-only open found
            raise StoreError(f"cannot read the session database {self.path}: {e}") from None
        out = _numbered(rows, self._seq, self.path, self.warnings)
        self._seq = out[-1][0] if out else self._seq
        return out

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        if self.read_only:
            raise StoreError(f"{self.path} is open read-only")
        try:
            self._db.execute("BEGIN IMMEDIATE")
        except sqlite3.Error as e:
            raise StoreError(f"the session database {self.path} is busy or unreadable: {e}") from None
        try:
            yield
        finally:
            if self._db.in_transaction:
                with contextlib.suppress(sqlite3.Error):
                    self._db.execute("ROLLBACK")

    def read_new(self) -> list[Line]:
        return self._rows()

    def write(self, line: bytes, record_id: str) -> None:
        body = line[:-1] if line.endswith(b"\n") else line
        try:
            cur = self._db.execute("INSERT INTO log (record_id, line) VALUES (?, ?)", (record_id, body))
            self._db.execute("COMMIT")
        except sqlite3.Error as e:
            with contextlib.suppress(sqlite3.Error):
                self._db.execute("ROLLBACK")
            raise StoreError(f"record {record_id} was not saved: {_why_sqlite(e)}") from None
        self._seq = int(cur.lastrowid or self._seq)

    def changed(self) -> bool:
        try:
            if self._probe is None:
                self._probe = sqlite3.connect(
                    f"file:{self.path}?mode=ro", uri=True, timeout=1.0, check_same_thread=False
                )
            (last,) = self._probe.execute("SELECT coalesce(max(seq), 0) FROM log").fetchone()
        except sqlite3.Error:
            return False
        return int(last) > self._seq

    def dump(self) -> bytes:
        rows = self._db.execute("SELECT line FROM log ORDER BY seq").fetchall()
        return b"".join(bytes(line) + b"\n" for (line,) in rows)

    def get(self, key: str) -> str | None:
        """A value of the store's own table (``None`` when unset)."""
        try:
            row = self._db.execute("SELECT value FROM store WHERE key = ?", (key,)).fetchone()
        except sqlite3.Error:
            return None
        return None if row is None else str(row[0])

    def close(self) -> None:
        with contextlib.suppress(sqlite3.Error):
            self._db.close()
            if self._probe is not None:
                self._probe.close()


_NO_PSYCOPG = "a PostgreSQL store needs psycopg 3: pip install 'safenet[postgres]'"
_PG_SCHEMA = """
CREATE TABLE IF NOT EXISTS safenet_sessions (
    session TEXT PRIMARY KEY,
    next_seq BIGINT NOT NULL DEFAULT 1,
    created_at DOUBLE PRECISION NOT NULL DEFAULT extract(epoch FROM now())
);
CREATE TABLE IF NOT EXISTS safenet_log (
    session TEXT NOT NULL REFERENCES safenet_sessions (session),
    seq BIGINT NOT NULL,
    record_id TEXT,
    line BYTEA NOT NULL,
    PRIMARY KEY (session, seq)
);
CREATE TABLE IF NOT EXISTS safenet_drafts (
    session TEXT NOT NULL REFERENCES safenet_sessions (session),
    annotator TEXT NOT NULL,
    key TEXT NOT NULL,
    body TEXT NOT NULL,
    PRIMARY KEY (session, annotator, key)
);
"""


class PostgresStore:
    """A session's log in PostgreSQL (psycopg 3): the shared store of a team's servers.

    Two tables serve every session of a database: ``safenet_sessions(session, next_seq)`` and
    ``safenet_log(session, seq, record_id, line)``, each line's exact bytes. The hold is the
    session's row in ``safenet_sessions`` locked ``FOR UPDATE``; a save inserts its line at
    ``next_seq`` and commits (PostgreSQL's own fsync and ``synchronous_commit``, on by default,
    make it durable), so ``seq`` has no gaps and a deleted row is reported as in SQLite. Other
    servers' saves are found by polling ``next_seq`` (:meth:`changed`). A lost connection (the
    database server restarted, the network) fails that save with :class:`StoreError` (nothing
    confirmed is lost: an uncommitted save is not confirmed) and the next call reconnects.

    Args:
        url: A libpq URL, ``postgresql://user[:password]@host[:port]/database``.
        session: The session's name (its key in the tables).
        read_only: Read only: no table or session is created, nothing is written.
    """

    kind = "postgresql"
    unreachable: str | None = None  # set and cleared by changed(), the poll's look

    def __init__(self, url: str, session: str, *, read_only: bool) -> None:
        try:
            import psycopg
        except ImportError:
            from safenet_core.errors import MissingExtraError

            raise MissingExtraError(_NO_PSYCOPG) from None
        self._psycopg = psycopg
        self.url = url
        self.session = session
        self.read_only = read_only
        self.name = f"{_redact(url)}#{session}"  # how messages name the store (no password)
        self.path = Path(session)  # the protocol's file path: this store has no file
        self.warnings: list[str] = []
        self._seq = 0
        self._conn: psycopg.Connection[tuple[object, ...]] | None = None
        self._probe: Any = None  # changed()'s own connection (the polling thread's)
        self._holding = False
        db = self._db()
        try:
            with db.transaction():
                if read_only:
                    found = db.execute("SELECT to_regclass('safenet_sessions')").fetchone()
                    known = (
                        found is not None
                        and found[0] is not None
                        and db.execute(
                            "SELECT 1 FROM safenet_sessions WHERE session = %s", (session,)
                        ).fetchone()
                    )
                    if not known:
                        raise NotFoundError(f"no session {session!r} in {_redact(url)}")
                else:
                    db.execute("SELECT pg_advisory_xact_lock(hashtext('safenet schema'))")
                    db.execute(_PG_SCHEMA)
                    add = "INSERT INTO safenet_sessions (session) VALUES (%s) ON CONFLICT DO NOTHING"
                    db.execute(add, (session,))
        except psycopg.Error as e:
            self._drop()
            raise StoreError(f"cannot open session {session!r} in {_redact(url)}: {_pg_why(e)}") from None

    def _db(self) -> Any:
        """The connection, made again when it was lost."""
        if self._conn is not None and not self._conn.closed and not self._conn.broken:
            return self._conn
        self._drop()
        try:
            self._conn = self._psycopg.connect(self.url, autocommit=True, connect_timeout=10)
        except self._psycopg.Error as e:
            raise StoreError(f"the database {_redact(self.url)} is unreachable: {_pg_why(e)}") from None
        return self._conn

    def _drop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(Exception):
                self._conn.close()
        self._conn = None

    def where(self, n: int) -> str:
        return f"{self.name} row {n}"

    def load(self) -> list[Line]:
        return self.read_new()

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        if self.read_only:
            raise StoreError(f"{self.name} is open read-only")
        db = self._db()
        try:
            db.execute("BEGIN")
            db.execute("SELECT next_seq FROM safenet_sessions WHERE session = %s FOR UPDATE", (self.session,))
        except self._psycopg.Error as e:
            self._abort()
            raise StoreError(f"the database {_redact(self.url)} refused the save: {_pg_why(e)}") from None
        self._holding = True
        try:
            yield
        finally:
            self._holding = False
            self._abort()

    def _abort(self) -> None:
        conn = self._conn
        if conn is not None and not conn.closed and not conn.broken and conn.info.transaction_status != 0:
            with contextlib.suppress(Exception):
                conn.execute("ROLLBACK")

    def read_new(self) -> list[Line]:
        try:
            rows = (
                self._db()
                .execute(
                    "SELECT seq, line FROM safenet_log WHERE session = %s AND seq > %s ORDER BY seq",
                    (self.session, self._seq),
                )
                .fetchall()
            )
        except self._psycopg.Error as e:
            if not self._holding:
                self._drop()
            raise StoreError(f"cannot read the session from {_redact(self.url)}: {_pg_why(e)}") from None
        out = _numbered(rows, self._seq, self.name, self.warnings)
        self._seq = out[-1][0] if out else self._seq
        return out

    def write(self, line: bytes, record_id: str) -> None:
        body = line[:-1] if line.endswith(b"\n") else line
        db = self._db()
        try:
            bump = (
                "UPDATE safenet_sessions SET next_seq = next_seq + 1 WHERE session = %s "
                "RETURNING next_seq - 1"
            )
            (seq,) = db.execute(bump, (self.session,)).fetchone()
            db.execute(
                "INSERT INTO safenet_log (session, seq, record_id, line) VALUES (%s, %s, %s, %s)",
                (self.session, seq, record_id, body),
            )
            db.execute("COMMIT")
        except self._psycopg.Error as e:
            self._abort()
            why = _pg_why(e)
            raise StoreError(f"record {record_id} was not saved: {why} (nothing was written)") from None
        self._seq = int(seq)

    def changed(self) -> bool:
        try:
            if self._probe is None or self._probe.closed or self._probe.broken:
                self._probe = self._psycopg.connect(self.url, autocommit=True, connect_timeout=5)
            row = self._probe.execute(
                "SELECT next_seq FROM safenet_sessions WHERE session = %s", (self.session,)
            ).fetchone()
        except self._psycopg.Error as e:
            if self._probe is not None:
                with contextlib.suppress(Exception):
                    self._probe.close()
            self._probe = None
            self.unreachable = f"the database {_redact(self.url)} is unreachable: {_pg_why(e)}"
            return False
        self.unreachable = None
        return row is not None and int(row[0]) - 1 > self._seq

    def dump(self) -> bytes:
        rows = (
            self._db()
            .execute("SELECT line FROM safenet_log WHERE session = %s ORDER BY seq", (self.session,))
            .fetchall()
        )
        return b"".join(bytes(line) + b"\n" for (line,) in rows)

    def close(self) -> None:
        self._drop()
        if self._probe is not None:
            with contextlib.suppress(Exception):
                self._probe.close()
            self._probe = None


def list_postgres_sessions(url: str) -> list[str]:
    """The names of the sessions a PostgreSQL database holds (empty when it holds none)."""
    try:
        import psycopg
    except ImportError:
        from safenet_core.errors import MissingExtraError

        raise MissingExtraError(_NO_PSYCOPG) from None
    try:
        with psycopg.connect(url, autocommit=True, connect_timeout=10) as db:
            found = db.execute("SELECT to_regclass('safenet_sessions')").fetchone()
            if found is None or found[0] is None:
                return []
            return [str(r[0]) for r in db.execute("SELECT session FROM safenet_sessions ORDER BY session")]
    except psycopg.Error as e:
        raise StoreError(f"the database {_redact(url)} is unreachable: {_pg_why(e)}") from None


def _pg_why(e: Exception) -> str:
    text = str(e).strip().splitlines()
    first = text[0] if text else type(e).__name__
    return first if len(first) <= 200 else first[:200] + "…"


def _numbered(rows: list[Any], after: int, where: object, warnings: list[str]) -> list[Line]:
    """``(seq, line)`` rows read after row ``after``, as lines; a gap in ``seq`` (rows deleted
    behind the store's back: it never reuses one) is added to ``warnings``."""
    out: list[Line] = []
    expected = after + 1
    for seq, line in rows:
        if seq != expected:
            warnings.append(
                f"{where}: rows {expected}..{seq - 1} are missing (deleted behind the store's back; "
                "the rows around them are kept)"
            )
        expected = int(seq) + 1
        out.append((int(seq), bytes(line)))
    return out


def _why_sqlite(e: sqlite3.Error) -> str:
    code = getattr(e, "sqlite_errorcode", None)
    if code == sqlite3.SQLITE_FULL or "full" in str(e):
        return "the disk is full; free some space and save again (nothing was written)"
    if code == sqlite3.SQLITE_READONLY:
        return "the database is read-only (nothing was written)"
    if code == sqlite3.SQLITE_BUSY:
        return "another process held the session for over 30 s; save again (nothing was written)"
    return f"{e} (nothing was written)"


def migrate_jsonl(folder: Path) -> str | None:
    """Move a ``records.jsonl`` session into ``records.sqlite``, every line as it is.

    Under the log's ``flock`` (a JSON Lines writer of another process waits, then finds the
    database and refuses), a torn last line is moved aside as on any open, every complete line is
    copied into a new database (built beside, then renamed into place), and the old file is
    renamed ``records.jsonl.migrated``. A crash between the two renames leaves both files; the next
    open finishes the move when the file still holds exactly what was copied, and otherwise leaves
    it alone and says so.

    Returns:
        A warning for the session to report, or ``None``.

    Raises:
        StoreError: The database could not be written (the JSON Lines log is untouched).
    """
    src = folder / JSONL_NAME
    dst = folder / SQLITE_NAME
    if not src.exists() or src.is_symlink():
        return None
    if dst.exists():
        return _finish_migration(folder)
    jsonl = JsonlStore(src, read_only=False)
    tmp = folder / f"{SQLITE_NAME}.migrating"
    fd = os.open(src, os.O_RDWR | os.O_NOFOLLOW)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        if dst.exists():
            return _finish_migration(folder)
        jsonl._fence(fd)
        data = os.pread(fd, os.fstat(fd).st_size, 0)
        lines = data.split(b"\n")[:-1]
        tmp.unlink(missing_ok=True)
        try:
            db = sqlite3.connect(tmp, isolation_level=None)
            try:
                db.execute("PRAGMA synchronous=FULL")
                db.executescript(_SCHEMA)
                db.execute("BEGIN")
                db.executemany(
                    "INSERT INTO log (record_id, line) VALUES (?, ?)",
                    ((_record_id(raw), raw) for raw in lines if raw.strip()),
                )
                db.execute(
                    "INSERT INTO store (key, value) VALUES ('migrated_from_sha256', ?)",
                    (hashlib.sha256(data).hexdigest(),),
                )
                db.execute("COMMIT")
            finally:
                db.close()
            with open(tmp, "rb") as f:
                os.fsync(f.fileno())
            os.replace(tmp, dst)
        except (OSError, sqlite3.Error) as e:
            tmp.unlink(missing_ok=True)
            why = why_os(e) if isinstance(e, OSError) else _why_sqlite(e)
            raise StoreError(f"session {folder.name!r} was not moved into SQLite: {why}") from None
        os.replace(src, folder / MIGRATED_NAME)
        _fsync_dir(folder)
    finally:
        os.close(fd)
    return (
        f"{src}: moved into {dst.name} ({sum(1 for raw in lines if raw.strip()):,} lines); the old "
        f"file is kept as {MIGRATED_NAME}"
    ) + (f"; {jsonl.warnings[0]}" if jsonl.warnings else "")


def _finish_migration(folder: Path) -> str | None:
    """Both files are there (a crash between the renames): finish the move if nothing differs."""
    src = folder / JSONL_NAME
    try:
        data = src.read_bytes()
    except OSError:
        return None
    store = SqliteStore(folder / SQLITE_NAME, read_only=False)
    try:
        copied = store.get("migrated_from_sha256")
    finally:
        store.close()
    if not data.strip():
        src.unlink(missing_ok=True)  # an empty file a JSON Lines writer made and gave up on
        return None
    if copied == hashlib.sha256(data).hexdigest():
        os.replace(src, folder / MIGRATED_NAME)
        _fsync_dir(folder)
        return None
    return (
        f"{src} is beside {SQLITE_NAME} and differs from what was moved into it; it was left "
        "alone and not read (the session's records are the database's)"
    )


def _record_id(raw: bytes) -> str | None:
    """A line's ``record_id`` when it has one (a bad line is copied all the same)."""
    try:
        value = json.loads(raw.decode("utf-8")).get("record_id")
    except (ValueError, AttributeError, RecursionError):
        return None
    return value if isinstance(value, str) else None


def _fsync_dir(folder: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
