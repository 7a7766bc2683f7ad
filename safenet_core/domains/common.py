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
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from safenet_core.errors import ConfigError, DataError
from safenet_core.inputs import display_name, iter_lines, loads
from safenet_core.reward.machine import RewardResult

__all__ = [
    "JsonInt",
    "Status",
    "Verdict",
    "content_id",
    "dumps",
    "file_sha256",
    "iter_jsonl",
    "verdict_of",
]

Status = Literal["safe", "unsafe", "invalid"]


def _integer_value(v: Any) -> Any:
    """Refuse what pydantic's lax mode would turn into an int: ``true``, ``"3"``, ``"3_0"``."""
    if isinstance(v, bool | str | bytes):
        raise ValueError(f"expected a JSON integer, got {type(v).__name__} {v!r}"[:80])
    return v


JsonInt = Annotated[int, BeforeValidator(_integer_value)]
"""An int field of a record read from a file: a JSON integer (or an integral number), never a
Boolean or a string of digits."""


def dumps(obj: Any) -> str:
    """Deterministic compact JSON: sorted keys, no spaces, UTF-8 kept as is.

    Args:
        obj: Any JSON-able value.
    """
    return _ENCODER.encode(obj)


# What json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False) builds on every
# call (an export dumps ~10 values per record; the encoder keeps no state between calls).
_ENCODER = json.JSONEncoder(sort_keys=True, separators=(",", ":"), ensure_ascii=False)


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


def verdict_of(result: RewardResult) -> Verdict:
    """The verdict of a legal plan from its reward-machine result: safe, or unsafe with what it violates.

    Args:
        result: :meth:`~safenet_core.reward.RewardMachine.score` of the plan's trace.
    """
    if result.satisfied:
        return Verdict(status="safe", reward=result.reward)
    return Verdict(status="unsafe", violated=tuple(c.formula for c in result.violated), reward=result.reward)


def iter_jsonl(path: str | Path) -> Iterator[tuple[int, dict[str, Any]]]:
    """Yield ``(line number, object)`` for each non-blank line of a JSON Lines file.

    Reads line by line within the limits of :mod:`safenet_core.inputs` (a line of at most
    16 MiB, JSON at most 64 levels deep, finite numbers), so no file exhausts memory.

    Args:
        path: The file to read (``-`` for standard input).

    Raises:
        ConfigError: The file is missing or a line is not a JSON object (names file and line).
    """
    name = display_name(path)
    for lineno, line in iter_lines(path, error=ConfigError):
        if not line.strip():
            continue
        obj = loads(line, where=f"{name}:{lineno}", error=ConfigError)
        if not isinstance(obj, dict):
            raise DataError(name, lineno, f"expected a JSON object, got {type(obj).__name__}")
        yield lineno, obj
