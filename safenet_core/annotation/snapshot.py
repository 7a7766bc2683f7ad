"""What an open made of a session's log, kept so the next open reads only what is new.

Opening a session reads every line of its log, parses its JSON, validates it as a record and
looks its verdict up (:mod:`.verdicts`): 53 s for 1,000,000 records here, most of it per-line
work whose result the last open already had. The log is append-only, so what an open accepted
from its first N lines (and what it skipped, with why) is what any later open will make of
those lines again, as long as the lines and the code that reads them are the same.
``sessions/NAME/index.snapshot`` keeps that result:

    MAGIC ‖ HMAC-SHA256(machine key, fingerprint ‖ rest) ‖ rest
    rest = N ‖ digest of the first N lines (their numbers, lengths and exact bytes) ‖ payload
    payload = the accepted records' fields in log order, and the skipped lines' reasons

- **the lines' digest**: an open still reads every line from the store and hashes the first N;
  any line edited, inserted or deleted behind the store's back changes the digest, and the
  whole log is read as if there were no snapshot;
- **the fingerprint**: the verdict cache's checker fingerprint, the source of the modules that
  read and index a line (this one, the session, the input limits), the package and Python
  versions (pydantic's parser reads the lines): a change to any of them reads the whole log once;
- **the machine key**: the verdict cache's (``$SAFENET_CACHE_DIR/verdict.key``). A snapshot
  written by hand, copied from another machine or cut short matches no HMAC and is ignored; only
  a verified payload is unpickled, and its unpickler refuses every class (fields are plain
  tuples, lists, dicts, strings and numbers).

What is trusted is what the verdict cache trusts: output this machine's code wrote. The records
are indexed again on every open (the counts, agreement and review state are always rebuilt by
the session's own code); only parsing, validation and the re-check of the covered lines are
skipped. Like the verdict cache, a missing, stale, corrupt or unwritable snapshot only means a
slower open, never an error. Only writable opens write it, and only when at least
:data:`MIN_NEW_LINES` lines (and a tenth of the log) are not covered yet: writing it costs about
a quarter of a full read (1,000,000 records: 68 s for an open that wrote it, 53-57 s to read);
and never when the disk would keep less than :data:`KEEP_FREE_BYTES` free besides twice its
size (the log's saves need that room more).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import io
import os
import pickle
import shutil
import sys
from array import array
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pydantic_core

from safenet_core import __version__
from safenet_core.annotation import verdicts

__all__ = ["KEEP_FREE_BYTES", "MIN_NEW_LINES", "SNAPSHOT_NAME", "Snapshot", "fingerprint", "read", "write"]

SNAPSHOT_NAME = "index.snapshot"
# A log with fewer uncovered lines opens in well under a second without one.
MIN_NEW_LINES = 2000
# No snapshot is written unless the disk keeps this much free besides twice its size.
KEEP_FREE_BYTES = 256 * 1024 * 1024
_MAGIC = b"SNSNAP01"
_PACKAGE = Path(__file__).resolve().parents[1]
# The code that turns a line into an accepted record or a skip, besides the checker's.
_READER_SOURCES = ("annotation/sessions.py", "annotation/snapshot.py", "inputs.py")

Line = tuple[int, bytes]


def fingerprint() -> bytes:
    """A hash of everything that decides what an open makes of a line."""
    h = hashlib.sha256(verdicts.checker_fingerprint())
    for name in _READER_SOURCES:
        h.update(name.encode())
        h.update((_PACKAGE / name).read_bytes())
    h.update(f"{__version__} {sys.version} pydantic_core {pydantic_core.__version__}".encode())
    return h.digest()


def _digest(lines: list[Line]) -> bytes:
    """The lines' numbers, lengths and bytes, hashed (unambiguous: lengths are hashed apart)."""
    h = hashlib.blake2b(digest_size=32)
    h.update(array("q", [n for n, _ in lines]).tobytes())
    h.update(array("q", [len(raw) for _, raw in lines]).tobytes())
    for start in range(0, len(lines), 8192):  # joined in chunks: no second copy of a whole log
        h.update(b"".join([raw for _, raw in lines[start : start + 8192]]))
    return h.digest()


@dataclass(frozen=True)
class Snapshot:
    """What an open made of a log's first :attr:`covered` lines.

    Attributes:
        covered: How many lines (from the first) it covers.
        rows: Each accepted record's fields, in :class:`~.sessions.Record`'s field order and log order.
        skipped: ``(line number, reason)`` of each line the open skipped, in line order.
    """

    covered: int
    rows: list[tuple[Any, ...]]
    skipped: list[tuple[int, str]]


class _PlainUnpickler(pickle.Unpickler):
    """Reads plain data only: any class or function in the stream is refused."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"a snapshot holds no {module}.{name}")


def read(folder: Path, lines: list[Line]) -> Snapshot | None:
    """The folder's snapshot if it is this machine's, for this code, and covers a prefix of ``lines``."""
    secret = verdicts.machine_key()
    path = folder / SNAPSHOT_NAME
    if secret is None or path.is_symlink():
        return None
    try:
        data = path.read_bytes()
    except OSError:
        return None
    head = len(_MAGIC) + 32
    if len(data) < head + 8 + 32 or not data.startswith(_MAGIC):
        return None
    mac, rest = data[len(_MAGIC) : head], memoryview(data)[head:]
    check = hmac.new(secret, fingerprint(), "sha256")
    check.update(rest)
    if not hmac.compare_digest(mac, check.digest()):
        return None
    covered = int.from_bytes(rest[:8], "big")
    if covered > len(lines) or bytes(rest[8:40]) != _digest(lines[:covered]):
        return None
    try:
        rows, skipped = _PlainUnpickler(io.BytesIO(rest[40:])).load()
    except (pickle.UnpicklingError, ValueError, EOFError, TypeError):
        return None
    return Snapshot(covered, rows, skipped)


def _free(folder: Path) -> int:
    """Bytes free on the folder's disk (0 when that cannot be told)."""
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return 0


def write(
    folder: Path, lines: list[Line], rows: list[tuple[Any, ...]], skipped: list[tuple[int, str]]
) -> None:
    """Keep what an open made of ``lines`` (atomically replaced; ignored when it cannot be written)."""
    secret = verdicts.machine_key()
    if secret is None or _free(folder) < KEEP_FREE_BYTES:  # full already: no payload made in vain
        return
    head = len(lines).to_bytes(8, "big") + _digest(lines)
    payload = pickle.dumps((rows, skipped), protocol=5)
    mac = hmac.new(secret, fingerprint(), "sha256")
    mac.update(head)
    mac.update(payload)
    path = folder / SNAPSHOT_NAME
    if _free(folder) < 2 * len(payload) + KEEP_FREE_BYTES:  # the log's next saves need the room more
        return
    tmp = folder / f"{SNAPSHOT_NAME}.{os.getpid()}.tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(_MAGIC + mac.digest() + head)
            f.write(payload)
        os.replace(tmp, path)  # no fsync: a snapshot cut by a crash fails its HMAC and is ignored
    except OSError:
        with contextlib.suppress(OSError):
            tmp.unlink()
