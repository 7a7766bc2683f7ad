"""Answers in tags: how a plan's answer is cut into pieces (:class:`AnswerPieces`), and finding the
answer inside ``<tag>…</tag>`` in free model text, in linear time."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

__all__ = ["AnswerPieces", "TagMatch", "find_answer"]


@dataclass(frozen=True, slots=True)
class AnswerPieces:
    """A plan's answer cut where a decoder makes its choices: ``head + steps… + tail``.

    Constrained and shielded decoding write an answer piece by piece: the head, then one piece per
    plan step (the separator before it included), then the tail. So that a decoder can write the
    pieces in order, ``head`` is the same for every plan of a format, ``steps[i]`` depends only on
    the first ``i + 1`` steps, and only ``tail`` may depend on the whole plan (the compact block
    world repeats the order there).

    Attributes:
        head: The text before the first step (``<sequence>[``).
        steps: One piece per step (``A``, ``, B``, ``, C``).
        tail: The text after the last step (``]</sequence>``).
    """

    head: str
    steps: tuple[str, ...]
    tail: str

    @property
    def text(self) -> str:
        """The whole answer."""
        return self.head + "".join(self.steps) + self.tail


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


@lru_cache(maxsize=64)
def _name_patterns(name: str) -> tuple[re.Pattern[str], re.Pattern[str]]:
    """For one name: its opening tag written backwards, and its closing tag forwards."""
    e = re.escape(name)
    return (
        re.compile(rf">\s*+({re.escape(name[::-1])})\s*+<", re.IGNORECASE),
        re.compile(rf"<\s*+/\s*+{e}\s*+>", re.IGNORECASE),
    )


def _last_pairs(text: str, rev: str, names: Sequence[str]) -> tuple[bool, tuple[int, int, str] | None]:
    """The last complete pair from each name's *last* opening tag and the first closing after it.

    That pair is the name's last complete one (a later pair would need a later opening), and it
    takes two searches instead of a walk over every tag.

    Returns:
        ``(any opening tag, the best pair)``; the pair is ``None`` when there is no opening tag
        or some name's last opening is never closed (then only the full walk knows which
        earlier pair counts).
    """
    n = len(text)
    best: tuple[int, int, str] | None = None
    seen = False
    for name in dict.fromkeys(x for x in names if x):
        opening, closing = _name_patterns(name)
        o = opening.search(rev)
        if o is None:
            continue
        seen = True
        start = n - o.start()
        c = closing.search(text, start)
        if c is None:
            return True, None
        if best is None or c.start() > best[1]:
            best = (start, c.start(), o.group(1)[::-1].lower())
    return seen, best


def find_answer(text: str, names: Sequence[str]) -> TagMatch:
    """The content of the last complete ``<name>…</name>`` in ``text`` for any of ``names``.

    Tags are case-insensitive and may have spaces inside the angle brackets. The last complete
    pair wins, so a model that echoes the prompt's example before its own answer is read
    correctly. A closing tag pairs with the latest opening tag of its name since the previous
    closing tag of that name.

    Linear time, whatever the text (``bench/bench_parsing.py`` measures it): a substring search
    rules out text that never names a tag; otherwise, per name, one backward search finds its
    last opening tag and one forward search the first closing tag after it, which is that name's
    last pair. Only when a name's last opening is never closed (a truncated answer) does one
    regex pass walk the reversed text's tags, stopping at the last complete pair.

    Args:
        text: Raw model output.
        names: Accepted tag names.
    """
    if not isinstance(text, str):
        return TagMatch(None, error=f"the output is not text ({type(text).__name__})")
    listed = ", ".join(f"<{n}>" for n in names)
    lowered = text.lower()
    if not any(n.lower() in lowered for n in names if n):  # a substring search: never named
        return TagMatch(None, error=f"no answer tag (expected one of {listed})")
    rev = text[::-1]
    opened, fast = _last_pairs(text, rev, names)
    if not opened:  # no opening tag anywhere: no pair and nothing unclosed
        return TagMatch(None, error=f"no answer tag (expected one of {listed})")
    if fast is not None:
        return TagMatch(text[fast[0] : fast[1]], tag=fast[2])
    pattern = _reversed_pattern(tuple(names))
    n = len(text)
    # name -> start of the latest closing tag seen (from the end) whose pairing is not known yet
    waiting: dict[str, int] = {}
    best: tuple[int, int, str] | None = None  # (content start, content end, name)
    first_open: str | None = None
    for m in pattern.finditer(rev):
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
    return TagMatch(None, error=f"no answer tag (expected one of {listed})")
