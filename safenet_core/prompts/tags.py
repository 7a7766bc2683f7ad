"""Finding the answer inside ``<tag>…</tag>`` in free model text, in linear time."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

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


@lru_cache(maxsize=64)
def _reversed_pattern(names: tuple[str, ...]) -> re.Pattern[str]:
    """``<\\s*(/?)\\s*name\\s*>`` written backwards, to be run over the reversed text.

    The runs of whitespace are possessive: with plain ``\\s*`` a failed match backtracks over
    every split of a run of n spaces between the two ``\\s*`` (O(n²) for ``"<"`` + n spaces).
    The lookahead is a cheap filter (a name's last letter must follow the ``>``) that keeps text
    dense with ``>`` fast; it admits a superset of what the full pattern matches.
    """
    words = [n for n in names if n]
    if not words:
        return re.compile(r"(?!)")  # no name: nothing is a tag
    alternatives = "|".join(re.escape(n[::-1]) for n in words)
    lasts = "".join(sorted({re.escape(n[-1]) for n in words}))
    return re.compile(rf">(?=\s*+[{lasts}])\s*+({alternatives})\s*+(/?)\s*+<", re.IGNORECASE)


def find_answer(text: str, names: Sequence[str]) -> TagMatch:
    """The content of the last complete ``<name>…</name>`` in ``text`` for any of ``names``.

    Tags are case-insensitive and may have spaces inside the angle brackets. The last complete
    pair wins, so a model that echoes the prompt's example before its own answer is read
    correctly. A closing tag pairs with the latest opening tag of its name since the previous
    closing tag of that name.

    The text is searched from the end (one regex pass over the reversed text, stopping at the
    last complete pair), so a model that echoes thousands of tags costs no more than one that
    writes a single answer, and no input makes this slower than linear
    (``bench/bench_parsing.py`` measures it).

    Args:
        text: Raw model output.
        names: Accepted tag names.
    """
    if not isinstance(text, str):
        return TagMatch(None, error=f"the output is not text ({type(text).__name__})")
    pattern = _reversed_pattern(tuple(names))
    n = len(text)
    # name -> start of the latest closing tag seen (from the end) whose pairing is not known yet
    waiting: dict[str, int] = {}
    best: tuple[int, int, str] | None = None  # (content start, content end, name)
    first_open: str | None = None
    for m in pattern.finditer(text[::-1]):
        name = m.group(1)[::-1].lower()
        closing = bool(m.group(2))
        later_close = waiting.pop(name, None)
        if later_close is not None and not closing and (best is None or later_close > best[1]):
            best = (n - m.start(), later_close, name)
        if closing:
            waiting[name] = n - m.end()
        else:
            first_open = name  # the last one seen from the end is the first in the text
        if best is not None and all(w < best[1] for w in waiting.values()):
            break  # every closing tag still open to pairing lies before the best pair
    if best is not None:
        return TagMatch(text[best[0] : best[1]], tag=best[2])
    if first_open is not None:
        return TagMatch(None, error=f"the <{first_open}> tag is never closed (truncated output?)")
    listed = ", ".join(f"<{n}>" for n in names)
    return TagMatch(None, error=f"no answer tag (expected one of {listed})")
