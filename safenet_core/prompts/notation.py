"""How a prompt writes its STL rules and its numbers: the paper's representation augmentations.

The paper (IV-C2) augments its prompts with "variation of STL formula representations" and
"diversification of state descriptions (e.g., integers to floating-point)". Every task's prompt
variant carries three fields for them, drawn with the others:

- ``notation``: the rules in Unicode (``G F U X ∧ ∨ ¬ ⇒ ≤ ≥ = ≠``, the paper's), ASCII
  (``& | ! -> <= >= == !=``) or words (``always eventually until next and or not implies``); the
  prompt's ``<notation>`` legend lists the symbols that notation uses;
- ``parens``: the paper's parentheses, or every operand parenthesised;
- ``numbers``: whole numbers as integers (``G[1,2](E = 0)``, cell ``(3, 1)``) or as decimals
  (``G[1.0,2.0](E = 0.0)``, ``(3.0, 1.0)``) in the rules and the state description.

These change how the question is written, never the answer format: the answer a prompt asks for
(tag, separator, brackets) and the plan's integer coordinates stay as they are, so the answer of
each row is the same whichever representation its prompt uses. Every representation parses back
to the same formula (:func:`~safenet_core.stl.printer.to_text`).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

from safenet_core.errors import ParseError
from safenet_core.stl import Formula, parse
from safenet_core.stl.printer import to_text

__all__ = [
    "NOTATIONS",
    "NUMBERS",
    "PARENS",
    "Notation",
    "Numbers",
    "Parens",
    "Symbols",
    "number",
    "read_representation",
    "rules_text",
    "symbols",
]

Notation = Literal["unicode", "ascii", "words"]
Parens = Literal["paper", "full"]
Numbers = Literal["int", "float"]

NOTATIONS: tuple[Notation, ...] = ("unicode", "ascii", "words")
PARENS: tuple[Parens, ...] = ("paper", "full")
NUMBERS: tuple[Numbers, ...] = ("int", "float")


@dataclass(frozen=True, slots=True)
class Symbols:
    """The spellings a notation uses, for the prompt's ``<notation>`` legend.

    Attributes:
        always, eventually, until, next: The temporal operators.
        and_, or_, not_, implies: The Boolean connectives.
        comparisons: The comparison operators, comma-separated.
    """

    always: str
    eventually: str
    until: str
    next: str
    and_: str
    or_: str
    not_: str
    implies: str
    comparisons: str


_SYMBOLS: dict[str, Symbols] = {
    "unicode": Symbols("G", "F", "U", "X", "∧", "∨", "¬", "⇒", "≤, ≥, <, >, =, ≠"),
    "ascii": Symbols("G", "F", "U", "X", "&", "|", "!", "->", "<=, >=, <, >, ==, !="),
    "words": Symbols(
        "always", "eventually", "until", "next", "and", "or", "not", "implies", "<=, >=, <, >, ==, !="
    ),
}


def symbols(notation: Notation) -> Symbols:
    """The spellings of a notation.

    Args:
        notation: ``unicode``, ``ascii`` or ``words``.
    """
    return _SYMBOLS[notation]


def rules_text(formula: Formula, notation: Notation, parens: Parens, numbers: Numbers) -> str:
    """A formula as a prompt writes it in one representation.

    Args:
        formula: The rules.
        notation: ``unicode``, ``ascii`` or ``words``.
        parens: ``paper`` or ``full``.
        numbers: ``int`` or ``float``.
    """
    return to_text(formula, notation, parens=parens, floats=numbers == "float")


def number(v: int, numbers: Numbers) -> str:
    """A whole number of the state description: ``3``, or ``3.0`` when numbers are decimals.

    Args:
        v: The number.
        numbers: ``int`` or ``float``.
    """
    return f"{v}.0" if numbers == "float" else str(v)


def read_representation(rules: str) -> tuple[Notation, Parens, Numbers] | None:
    """Which representation a prompt's rules are written in, read back from the text.

    The text is parsed and printed in each representation; the first that gives the text back
    exactly is the one (representations that print a formula alike cannot be told apart, and
    then the earlier is named). ``None`` when the text is not one of :func:`rules_text`'s.

    Args:
        rules: The rules as a prompt shows them (between its rules tags).
    """
    try:
        f = parse(rules)
    except ParseError:
        return None
    for notation, parens, numbers in itertools.product(NOTATIONS, PARENS, NUMBERS):
        if rules_text(f, notation, parens, numbers) == rules:
            return notation, parens, numbers
    return None
