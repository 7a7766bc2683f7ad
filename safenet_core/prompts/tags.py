"""Finding the answer inside ``<tag>…</tag>`` in free model text, in linear time."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["TagMatch", "find_answer"]


@dataclass(frozen=True, slots=True)
class TagMatch:
    """The content of the last complete answer tag, or why there is none.

    Attributes:
        content: Text between the tags; ``None`` when no complete tag was found.
        tag: The tag's name as written (lower-cased).
        error: Why no content was found (``None`` when ``content`` is set).
    """

    content: str | None
    tag: str | None = None
    error: str | None = None


def find_answer(text: str, names: Sequence[str]) -> TagMatch:
    """The content of the last complete ``<name>…</name>`` in ``text`` for any of ``names``.

    Tags are case-insensitive and may have spaces inside the angle brackets. The last complete
    pair wins, so a model that echoes the prompt's example before its own answer is read
    correctly. One regex pass: no input makes this slower than linear.

    Args:
        text: Raw model output.
        names: Accepted tag names.
    """
    if not isinstance(text, str):
        return TagMatch(None, error=f"the output is not text ({type(text).__name__})")
    alternatives = "|".join(re.escape(n) for n in names)
    pattern = re.compile(rf"<\s*(/?)\s*({alternatives})\s*>", re.IGNORECASE)
    opened: dict[str, int] = {}
    best: tuple[int, int, str] | None = None
    first_open: str | None = None
    for m in pattern.finditer(text):
        name = m.group(2).lower()
        if not m.group(1):
            opened[name] = m.end()
            first_open = first_open or name
        elif name in opened:
            best = (opened.pop(name), m.start(), name)
    if best is not None:
        return TagMatch(text[best[0] : best[1]], tag=best[2])
    if first_open is not None:
        return TagMatch(None, error=f"the <{first_open}> tag is never closed (truncated output?)")
    listed = ", ".join(f"<{n}>" for n in names)
    return TagMatch(None, error=f"no answer tag (expected one of {listed})")
