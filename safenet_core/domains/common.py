"""Pieces shared by the task domains: content-hash ids, plan verdicts and JSON Lines files.

Every environment is a frozen pydantic model whose ``id`` is a hash of its content, so the
same environment gets the same id on every machine and a split can be checked for overlap
by comparing ids. Files on disk are JSON Lines (one object a line, keys sorted), written
streaming (see :mod:`safenet_core.datasets.common`) and read with errors that name the file and line.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from safenet_core.errors import ConfigError

__all__ = [
    "Status",
    "Verdict",
    "content_id",
    "dumps",
    "file_sha256",
    "iter_jsonl",
]

Status = Literal["safe", "unsafe", "invalid"]


def dumps(obj: Any) -> str:
    """Deterministic compact JSON: sorted keys, no spaces, UTF-8 kept as is.

    Args:
        obj: Any JSON-able value.
    """
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes, read in 1 MiB chunks."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def content_id(prefix: str, content: Any) -> str:
    """A stable id for JSON-able ``content``: ``prefix-`` and 16 hex digits of its SHA-256.

    Args:
        prefix: Short name of the kind of thing (``"bw"``, ``"pp"``).
        content: Any JSON-able value; it is hashed in its :func:`dumps` form.
    """
    digest = hashlib.sha256(dumps(content).encode("utf-8")).hexdigest()
    return f"{prefix}-{digest[:16]}"


class Verdict(BaseModel):
    """How one plan fares in its environment.

    Attributes:
        status: ``safe`` (valid and satisfies the specification), ``unsafe`` (valid but violates
            it) or ``invalid`` (cannot be read as a plan, or breaks the domain's rules).
        reason: For an invalid plan: what is wrong, in words.
        violated: For an unsafe plan: the violated sub-constraints, in canonical STL text.
        reward: The reward machine's total reward; ``None`` for an invalid plan.
    """

    model_config = ConfigDict(frozen=True)

    status: Status
    reason: str | None = None
    violated: tuple[str, ...] = Field(default_factory=tuple)
    reward: float | None = None


def iter_jsonl(path: str | Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield ``(line number, object)`` for each non-blank line of a JSON Lines file.

    Args:
        path: The file to read.

    Raises:
        ConfigError: The file is missing or a line is not a JSON object (names file and line).
    """
    p = Path(path)
    try:
        f = p.open(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"cannot read {p}: {e.strerror or e}") from None
    with f:
        lineno = 0
        try:
            for lineno, line in enumerate(f, start=1):
                if not line.strip():
                    continue
                try:
                    obj = json.loads(line)
                except json.JSONDecodeError as e:
                    raise ConfigError(f"{p}:{lineno}: not valid JSON ({e.msg} at column {e.colno})") from None
                if not isinstance(obj, dict):
                    raise ConfigError(f"{p}:{lineno}: expected a JSON object, got {type(obj).__name__}")
                yield lineno, obj
        except UnicodeDecodeError:
            raise ConfigError(f"{p}:{lineno + 1}: not UTF-8 text") from None
