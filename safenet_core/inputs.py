"""Reading untrusted files: bounded reads and strict JSON, with errors that name the file and line.

Every file the command line reads (environments, plan files, traces, standard input) and every
file uploaded to the workbench (:func:`iter_bytes_lines`) goes through here, so one set of limits
holds for every way in and no input can exhaust memory, recurse too deep or come back as a
traceback:

=======================  ============================================================
limit                    value
=======================  ============================================================
one line                 :data:`MAX_LINE_BYTES` (16 MiB); a longer line is refused
a whole document         :data:`MAX_DOCUMENT_BYTES` (16 MiB), for a JSON object written
                         over several lines (a pretty-printed trace file)
a file or stream         :data:`MAX_INPUT_BYTES` (2 GiB), read line by line in constant
                         memory; an endless stream (``/dev/zero``, ``yes |``) ends in an error
an upload                :data:`MAX_UPLOAD_BYTES` (20 MiB), refused on its first message
JSON nesting             :data:`MAX_JSON_DEPTH` (64 levels of arrays and objects)
numbers                  finite: ``NaN``, ``Infinity`` and overflowing literals such as
                         ``1e400`` are refused; integers of more than 4,300 digits too
ids in a session record  :data:`MAX_ID_CHARS` (``record_id``, ``env_id``, ``retracts``)
times in a record        ``saved_at`` / ``started_at`` in [0, :data:`MAX_TIMESTAMP`] (the year
                         3000); ``seconds`` in [0, :data:`MAX_SECONDS`] (a year)
plan rows                each ``env_id`` among the environments loaded (``plans score``, an
                         upload): :func:`safenet_core.scoring.known_rows` counts the others
=======================  ============================================================

Files are read as bytes and decoded as UTF-8 line by line (a UTF-8 byte-order mark on the first
line is skipped), so a bad byte is reported with its line.
"""

from __future__ import annotations

import io
import json
import math
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

from safenet_core.errors import ConfigError, SafenetError

__all__ = [
    "MAX_DOCUMENT_BYTES",
    "MAX_ID_CHARS",
    "MAX_INPUT_BYTES",
    "MAX_JSON_DEPTH",
    "MAX_LINE_BYTES",
    "MAX_SECONDS",
    "MAX_TIMESTAMP",
    "MAX_UPLOAD_BYTES",
    "display_name",
    "iter_bytes_lines",
    "iter_lines",
    "loads",
    "read_rest",
]

MAX_LINE_BYTES = 16 << 20
MAX_DOCUMENT_BYTES = 16 << 20
MAX_INPUT_BYTES = 2 << 30
MAX_UPLOAD_BYTES = 20 << 20
MAX_JSON_DEPTH = 64
MAX_ID_CHARS = 256
MAX_TIMESTAMP = 32_503_680_000.0  # 3000-01-01 in seconds since 1970
MAX_SECONDS = 366 * 24 * 3600.0

ErrorType = Callable[[str], SafenetError]


def display_name(path: str | Path) -> str:
    """How messages name a file: ``<stdin>`` for ``-``, else the path as given."""
    return "<stdin>" if str(path) == "-" else str(path)


def _open(path: str | Path, error: ErrorType) -> tuple[Callable[[int], bytes], BinaryIO | None]:
    """``(readline, file to close)`` for a path, or for standard input (``-``)."""
    if str(path) == "-":
        if sys.stdin is None:  # started with standard input closed
            raise error("cannot read <stdin>: standard input is closed")
        buffer = getattr(sys.stdin, "buffer", None)
        if buffer is not None:
            return buffer.readline, None
        text = sys.stdin  # a text-only stream (tests, embedding): lines of at most `limit` characters
        return (lambda limit: text.readline(limit).encode("utf-8", "surrogatepass")), None
    p = Path(path)
    if p.is_dir():
        raise error(f"{p} is a folder, not a file")
    try:
        f = p.open("rb")
    except FileNotFoundError:
        raise error(f"cannot read {p}: it does not exist") from None
    except OSError as e:
        raise error(f"cannot read {p}: {e.strerror or e}") from None
    return f.readline, f


def iter_lines(
    path: str | Path, *, error: ErrorType = ConfigError, where: Callable[[int], str] | None = None
) -> Iterator[tuple[int, str]]:
    """Yield ``(line number, text)`` for each line of a file or of standard input (``-``).

    Memory stays bounded by one line whatever the file holds: a line longer than
    :data:`MAX_LINE_BYTES` and a stream longer than :data:`MAX_INPUT_BYTES` are refused, as are
    bytes that are not UTF-8. Line ends are removed.

    Args:
        path: The file, or ``-`` for standard input.
        error: The exception class to raise (:class:`ConfigError`, :class:`TraceError`, …).
        where: How to name line ``n`` in messages; ``"FILE:n"`` by default.

    Raises:
        SafenetError: Of type ``error``, naming the file and line.
    """
    name = display_name(path)
    readline, owned = _open(path, error)
    try:
        yield from _lines(readline, name, error, where or (lambda n: f"{name}:{n}"))
    finally:
        if owned is not None:
            owned.close()


def iter_bytes_lines(
    content: bytes, *, name: str, error: ErrorType = ConfigError
) -> Iterator[tuple[int, str]]:
    """:func:`iter_lines` over bytes already in memory (an upload), with the same limits and messages.

    Args:
        content: The bytes.
        name: How messages name them (``"plans.jsonl"``; lines are ``"plans.jsonl:12"``).
        error: The exception class to raise.
    """
    yield from _lines(io.BytesIO(content).readline, name, error, lambda n: f"{name}:{n}")


def _lines(
    readline: Callable[[int], bytes], name: str, error: ErrorType, at: Callable[[int], str]
) -> Iterator[tuple[int, str]]:
    total = 0
    lineno = 0
    try:
        while True:
            raw = readline(MAX_LINE_BYTES + 1)
            if not raw:
                return
            lineno += 1
            total += len(raw)
            if len(raw) > MAX_LINE_BYTES:
                raise error(f"{at(lineno)}: the line is longer than {MAX_LINE_BYTES >> 20} MiB")
            if total > MAX_INPUT_BYTES:
                raise error(f"{at(lineno)}: the input is larger than {MAX_INPUT_BYTES >> 30} GiB")
            if lineno == 1 and raw.startswith(b"\xef\xbb\xbf"):
                raw = raw[3:]
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                raise error(f"{at(lineno)}: not UTF-8 text (byte {e.start + 1} of the line)") from None
            yield lineno, text.rstrip("\r\n")
    except OSError as e:
        raise error(f"cannot read {name}: {e.strerror or e}") from None


class _Refused(ValueError):
    """A value JSON allows but SafeNet does not (raised inside ``json.loads``)."""


def _finite_float(token: str) -> float:
    value = float(token)
    if math.isinf(value):
        shown = token if len(token) <= 24 else token[:24] + "…"
        raise _Refused(f"the number {shown} is out of range (numbers must be finite)")
    return value


def _no_constant(token: str) -> float:
    raise _Refused(f"{token} is not a number SafeNet accepts (numbers must be finite)")


def _depth(obj: Any) -> int:
    """Nesting depth of arrays and objects, without recursion."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(obj, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, dict):
            children: Any = node.values()
        elif isinstance(node, list):
            children = node
        else:
            continue
        deepest = max(deepest, d)
        if d > MAX_JSON_DEPTH:
            return d
        kinds = set(map(type, children))  # one C-speed pass: long lists of numbers cost little
        if dict in kinds or list in kinds:
            stack.extend((c, d + 1) for c in children if isinstance(c, dict | list))
    return deepest


def loads(text: str, *, where: str, error: ErrorType = ConfigError) -> Any:
    """Decode JSON strictly: finite numbers only, at most :data:`MAX_JSON_DEPTH` levels deep.

    Args:
        text: The JSON text (one line, or a whole document).
        where: How messages name the text (``"data.jsonl:12"``).
        error: The exception class to raise.

    Raises:
        SafenetError: Of type ``error``, starting with ``where``.
    """
    try:
        obj = json.loads(text, parse_float=_finite_float, parse_constant=_no_constant)
    except json.JSONDecodeError as e:
        place = f"line {e.lineno}, column {e.colno}" if "\n" in text.strip() else f"column {e.colno}"
        raise error(f"{where}: not valid JSON ({e.msg} at {place})") from None
    except RecursionError:
        raise error(f"{where}: JSON nested deeper than {MAX_JSON_DEPTH} levels") from None
    except _Refused as e:
        raise error(f"{where}: {e}") from None
    except ValueError:  # Python's limit on the digits of an integer (4,300 by default)
        limit = sys.get_int_max_str_digits()
        raise error(f"{where}: an integer has more than {limit} digits") from None
    if _depth(obj) > MAX_JSON_DEPTH:
        raise error(f"{where}: JSON nested deeper than {MAX_JSON_DEPTH} levels")
    return obj


def read_rest(first: str, lines: Iterator[tuple[int, str]], *, where: str, error: ErrorType) -> str:
    """``first`` and every remaining line, joined; refuses more than :data:`MAX_DOCUMENT_BYTES`.

    For a JSON document written over several lines (the only input read whole).
    """
    parts = [first]
    size = len(first.encode("utf-8"))
    for _, line in lines:
        size += len(line.encode("utf-8")) + 1
        if size > MAX_DOCUMENT_BYTES:
            raise error(
                f"{where}: a JSON document over several lines may be at most {MAX_DOCUMENT_BYTES >> 20} MiB "
                "(write JSON Lines, one object a line, for more)"
            )
        parts.append(line)
    return "\n".join(parts)
