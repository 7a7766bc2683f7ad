"""Verdicts kept with what produced them, so opening a session re-checks only what is new.

Opening a session re-runs the reward machine on every saved trajectory (8.8 s for 10,000
records). Most of those lines passed the same check the last time the session was opened. This
cache remembers, per session, the lines that passed: ``sessions/NAME/verdicts.sqlite`` (the
standard library's ``sqlite3``) holds one key per line,

    key = HMAC-SHA256(machine key, checker fingerprint ‖ the line's exact bytes)

- **the line's exact bytes**: any edit of a record (its trajectory, environment, kind, status,
  id) is another line, so it is re-checked;
- **the checker fingerprint**: a hash of the source of every module a verdict depends on (STL
  semantics, the reward machine, the tasks and domains, the re-check itself), so a change of the
  checking code re-checks every record once;
- **the machine key**: 32 random bytes in ``$SAFENET_CACHE_DIR/verdict.key`` (default
  ``~/.cache/safenet/``, mode 0600), outside the session folder. A key written into the cache by
  hand, or a session folder (cache included) copied from another machine or uploaded, matches
  nothing, so its records are re-checked.

What is trusted: a line whose key this machine wrote after the reward machine passed it. Who can
write this machine's key file can forge a verdict; who can only write the session folder cannot.
Imports never use the cache (they are always re-checked). The cache is a convenience: a missing,
corrupt, locked or unwritable cache means every record is re-checked, never an error.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import os
import sqlite3
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path

__all__ = ["CACHE_NAME", "VerdictCache", "checker_fingerprint", "machine_key"]

CACHE_NAME = "verdicts.sqlite"
_PACKAGE = Path(__file__).resolve().parents[1]
# The code a verdict depends on; a change to any of it re-checks every record once.
_CHECKER_SOURCES = ("stl", "reward", "tasks", "domains", "annotation/recheck.py")


@lru_cache(maxsize=1)
def checker_fingerprint() -> bytes:
    """A hash of the source of every module that decides a verdict."""
    h = hashlib.sha256()
    for name in _CHECKER_SOURCES:
        path = _PACKAGE / name
        files = sorted(path.rglob("*.py")) if path.is_dir() else [path]
        for f in files:
            h.update(str(f.relative_to(_PACKAGE)).encode())
            h.update(f.read_bytes())
    return h.digest()


def machine_key() -> bytes | None:
    """This machine's secret for the cache's keys (created on first use; ``None``: no place for it)."""
    folder = Path(os.environ.get("SAFENET_CACHE_DIR") or Path.home() / ".cache" / "safenet")
    path = folder / "verdict.key"
    try:
        key = path.read_bytes()
        if len(key) == 32:
            return key
    except OSError:
        pass
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:  # another process made it meanwhile
        with contextlib.suppress(OSError):
            key = path.read_bytes()
            return key if len(key) == 32 else None
        return None
    except OSError:
        return None
    key = os.urandom(32)
    try:
        os.write(fd, key)
    finally:
        os.close(fd)
    return key


class VerdictCache:
    """The keys of one session's log lines that passed the re-check.

    Args:
        folder: The session folder.
        writable: Whether passed lines may be added (a read-only open only reads).
    """

    def __init__(self, folder: Path, *, writable: bool) -> None:
        self.path = folder / CACHE_NAME
        self.writable = writable
        self._secret = machine_key()
        self._prefix = checker_fingerprint()

    def keys(self, lines: list[bytes]) -> list[bytes]:
        """The cache key of each log line (its exact bytes, without the newline); all empty
        when this machine has no key (then nothing is known and nothing is added)."""
        if self._secret is None:
            return [b""] * len(lines)
        secret, prefix = self._secret, self._prefix
        return [hmac.digest(secret, prefix + line, "sha256") for line in lines]  # = hmac.new(…).digest()

    def _connect(self) -> sqlite3.Connection | None:
        if self._secret is None or self.path.is_symlink():
            return None
        if not self.writable and not self.path.exists():
            return None
        uri = f"file:{self.path}?mode={'rwc' if self.writable else 'ro'}"
        try:
            db = sqlite3.connect(uri, uri=True, timeout=5.0)
            if self.writable:
                db.execute("CREATE TABLE IF NOT EXISTS passed (key BLOB PRIMARY KEY) WITHOUT ROWID")
            return db
        except sqlite3.Error:
            return None

    def known(self, keys: list[bytes]) -> set[bytes]:
        """Those of ``keys`` whose lines passed before (empty when there is no usable cache)."""
        db = self._connect() if keys else None
        if db is None:
            return set()
        try:
            found: set[bytes] = set()
            for start in range(0, len(keys), 900):  # SQLite's default limit of bound parameters
                chunk = keys[start : start + 900]
                marks = ",".join("?" * len(chunk))
                found.update(
                    k for (k,) in db.execute(f"SELECT key FROM passed WHERE key IN ({marks})", chunk)
                )
            return found
        except sqlite3.Error:
            return set()
        finally:
            db.close()

    def add(self, keys: Iterable[bytes]) -> None:
        """Remember that these lines passed (ignored when the cache cannot be written)."""
        if not self.writable or self._secret is None:
            return
        keys = list(keys)
        if not keys:
            return
        db = self._connect()
        if db is None:
            return
        try:
            with db:
                db.executemany("INSERT OR IGNORE INTO passed (key) VALUES (?)", ((k,) for k in keys))
        except sqlite3.Error:
            pass
        finally:
            db.close()
