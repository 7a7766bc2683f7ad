"""Argument types the commands share: integers in ASCII digits, finite numbers, and paths.

``argparse``'s ``type=int`` takes whatever :class:`int` takes — ``"٣"`` (Arabic-Indic three),
``"1_000"``, ``" 7 "`` — ``type=float`` takes ``nan`` and ``inf``, ``--out ""`` is the current
folder, and a path with a name longer than the file system allows fails deep inside a command
(``OSError: File name too long``, even from ``Path.exists()``). These types refuse all of them,
with argparse's usual ``error: argument --x: …`` and exit status 2. :func:`output_folder`
checks, before a command starts its work, that its output folder can be created and written.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from collections.abc import Callable
from pathlib import Path

__all__ = [
    "MAX_NAME_BYTES",
    "MAX_PATH_BYTES",
    "STORE_HELP",
    "ascii_int",
    "finite_float",
    "non_empty_path",
    "path_arg",
    "path_value",
    "store_value",
]

_INT = re.compile(r"[+-]?[0-9]{1,18}")

# NAME_MAX and PATH_MAX of Linux (and the common file systems of macOS and Windows, in bytes or less).
MAX_NAME_BYTES = 255
MAX_PATH_BYTES = 4095


def ascii_int(minimum: int | None = None) -> Callable[[str], int]:
    """An argparse type: a decimal integer in ASCII digits (at most 18), optionally ``>= minimum``.

    Args:
        minimum: The smallest value accepted; ``None`` for no bound.
    """

    def parse(text: str) -> int:
        if not _INT.fullmatch(text):
            shown = text if len(text) <= 24 else text[:24] + "…"
            raise argparse.ArgumentTypeError(f"expected an integer in ASCII digits, got {shown!r}")
        value = int(text)
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def finite_float(text: str) -> float:
    """An argparse type: a finite decimal number (``nan``, ``inf`` and ``1e400`` are refused)."""
    try:
        value = float(text)
    except ValueError:
        shown = text if len(text) <= 24 else text[:24] + "…"
        raise argparse.ArgumentTypeError(f"expected a number, got {shown!r}") from None
    if not math.isfinite(value):
        shown = text if len(text) <= 24 else text[:24] + "…"
        raise argparse.ArgumentTypeError(f"must be a finite number, got {shown!r}")
    return value


finite_float.__name__ = "number"


def path_arg(text: str) -> str:
    """An argparse type: a path the file system can name (each name at most 255 bytes, in all 4,095).

    An empty value passes (some options give it a meaning); :func:`non_empty_path` refuses it.
    """
    size = len(os.fsencode(text))
    if size > MAX_PATH_BYTES:
        raise argparse.ArgumentTypeError(
            f"the path is {size:,} bytes long; the file system allows {MAX_PATH_BYTES:,}"
        )
    longest = max(text.split(os.sep), key=lambda part: len(os.fsencode(part)))
    if len(os.fsencode(longest)) > MAX_NAME_BYTES:
        shown = longest[:24] + "…"
        raise argparse.ArgumentTypeError(
            f"the name {shown!r} in the path is {len(os.fsencode(longest)):,} bytes long; "
            f"the file system allows {MAX_NAME_BYTES} per name"
        )
    return text


path_arg.__name__ = "path"


def path_value(text: str) -> Path:
    """:func:`path_arg` as a :class:`~pathlib.Path`."""
    return Path(path_arg(text))


def non_empty_path(text: str) -> str:
    """An argparse type: a path that is not empty or blank (``--out ""`` would mean the current folder),
    and that the file system can name (:func:`path_arg`)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; name a file or folder")
    return path_arg(text)


non_empty_path.__name__ = "path"


def store_value(text: str) -> str:
    """An argparse type: a session store, ``jsonl``, ``sqlite`` or a ``postgresql://`` URL."""
    from safenet_core.annotation.stores import validate_store
    from safenet_core.errors import ConfigError

    try:
        validate_store(text)
    except ConfigError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("`--store` ")) from None
    return text


store_value.__name__ = "store"

STORE_HELP = (
    "where the session's records live: jsonl (sessions/NAME/records.jsonl), sqlite "
    "(sessions/NAME/records.sqlite: one transaction a save; servers on this machine may share it) "
    "or a PostgreSQL URL, postgresql://USER[:PASSWORD]@HOST[:PORT]/DB (needs the postgres extra; "
    "servers on several machines may share it; drafts and the resume position stay in "
    "sessions/NAME/). An existing session keeps its store; sqlite moves a JSON Lines one into "
    "SQLite, keeping records.jsonl.migrated (default: what the session folder has; a new session: sqlite)"
)
