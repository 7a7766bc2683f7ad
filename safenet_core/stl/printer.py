"""Canonical text for formulas, in a Unicode style (as the paper writes), an ASCII style and words.

The output always parses back to the same tree: ``parse(to_text(f, style, ...)) == f`` for every
style, parenthesisation and number spelling. By default (``parens="paper"``) parentheses are added
only where precedence needs them, plus around comparisons that are operands of a temporal
operator or of ``¬`` (``G[1,1](D = 0)``, ``(A = 0) U (C ≠ 0)``), which is how the paper writes
them; ``parens="full"`` puts every operand of every operator in parentheses
(``(G[1,1](D = 0)) ∧ (F[2,2](D ≠ 0))``). ``floats=True`` writes whole numbers as decimals
(``G[1.0,2.0](E = 0.0)``), the paper's "integers to floating-point" augmentation (IV-C2).

=======  ==========================  ==========================  ===============================
style    temporal                    Boolean                     comparisons
=======  ==========================  ==========================  ===============================
unicode  ``G F X U``                 ``∧ ∨ ¬ ⇒ ⇔ ⊕``             ``< ≤ > ≥ = ≠``
ascii    ``G F X U``                 ``& | ! -> <-> xor``        ``< <= > >= == !=``
words    ``always eventually next    ``and or not implies iff    ``< <= > >= == !=``
         until``                     xor``
=======  ==========================  ==========================  ===============================

Precedence, loosest first: ``⇔``/``⊕`` (not associative: nested ones keep their parentheses),
``⇒`` (right-associative), ``∨``, ``∧``, ``U`` (right-associative), then the prefix operators
``¬ G F X``, then comparisons and bare signals. Inside terms: ``+``/``-`` (left-
associative), then ``*``, then unary ``-``, then signals, numbers and ``abs(…)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from safenet_core.stl.formula import (
    Abs,
    Add,
    Always,
    And,
    BoolConst,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Iff,
    Implies,
    Interval,
    Mul,
    Neg,
    Next,
    Not,
    Or,
    Prop,
    Sub,
    Term,
    Until,
    Var,
    Xor,
)

__all__ = ["PARENTHESISATIONS", "STYLES", "Parens", "Style", "format_number", "to_text"]

Style = Literal["unicode", "ascii", "words"]
Parens = Literal["paper", "full"]
STYLES: tuple[Style, ...] = ("unicode", "ascii", "words")
PARENTHESISATIONS: tuple[Parens, ...] = ("paper", "full")

_UNICODE: dict[object, str] = {
    "iff": " ⇔ ",
    "xor": " ⊕ ",
    "and": " ∧ ",
    "or": " ∨ ",
    "implies": " ⇒ ",
    "not": "¬",
    "inf": "∞",
    "G": "G",
    "F": "F",
    "X": "X",
    "U": "U",
    CmpOp.LT: "<",
    CmpOp.LE: "≤",
    CmpOp.GT: ">",
    CmpOp.GE: "≥",
    CmpOp.EQ: "=",
    CmpOp.NE: "≠",
}
_ASCII: dict[object, str] = {
    "iff": " <-> ",
    "xor": " xor ",
    "and": " & ",
    "or": " | ",
    "implies": " -> ",
    "not": "!",
    "inf": "inf",
    "G": "G",
    "F": "F",
    "X": "X",
    "U": "U",
    **{op: op.value for op in CmpOp},
}
# Words need a space after `not` (``not G x`` rather than the name ``notG``).
_WORD_TABLE: dict[object, str] = {
    **_ASCII,
    "iff": " iff ",
    "and": " and ",
    "or": " or ",
    "implies": " implies ",
    "not": "not ",
    "G": "always",
    "F": "eventually",
    "X": "next",
    "U": "until",
}
_TABLES: dict[str, dict[object, str]] = {"unicode": _UNICODE, "ascii": _ASCII, "words": _WORD_TABLE}


@dataclass(frozen=True, slots=True)
class _Spelling:
    """How to write one formula: the symbols, and the two switches of :func:`to_text`."""

    table: dict[object, str]
    full: bool
    floats: bool


# Binding strength: higher binds tighter.
_EQUIV, _IMPLIES, _OR, _AND, _UNTIL, _PREFIX, _ATOM = range(7)


def to_text(
    formula: Formula, style: Style = "unicode", *, parens: Parens = "paper", floats: bool = False
) -> str:
    """Print a formula canonically.

    Args:
        formula: The formula tree.
        style: ``"unicode"`` (``∧ ∨ ¬ ⇒ ≤ ≥ ≠ =``), ``"ascii"`` (``& | ! -> <= >= != ==``) or
            ``"words"`` (``and or not implies``, ``always eventually next until``).
        parens: ``"paper"`` (only where needed, and around comparisons under temporal operators
            and ``¬``) or ``"full"`` (around every operand). Full parenthesisation nests about twice
            as deep, so a formula nested more than half of the parser's ``MAX_DEPTH`` may not read
            back.
        floats: Write whole numbers, interval bounds included, as decimals (``5.0``).
    """
    if style not in _TABLES:
        raise ValueError(f"`style` must be one of {', '.join(STYLES)}, got {style!r}")
    if parens not in PARENTHESISATIONS:
        raise ValueError(f"`parens` must be one of {', '.join(PARENTHESISATIONS)}, got {parens!r}")
    return _fmt(formula, _Spelling(_TABLES[style], parens == "full", floats))


def format_number(v: float, *, floats: bool = False) -> str:
    """Shortest text for a constant: ``3`` rather than ``3.0``, ``0.25``, ``1e+20``.

    Args:
        v: The number.
        floats: Write a whole number as a decimal, ``3.0``.
    """
    if v.is_integer() and abs(v) < 1e16:
        return f"{int(v)}.0" if floats else str(int(v))
    return repr(v)


# Term binding strength: higher binds tighter.
_SUM, _PRODUCT, _NEGATION, _TERM_ATOM = range(4)

# Letters the parser reads as G/F/X before a '-' (``G - 1 > 0`` is ``G(-1 > 0)``); a signal so
# named that starts a comparison and is followed by a binary minus is printed in parentheses.
_OPERATOR_LETTERS = frozenset({"G", "G_", "F", "F_", "X"})


def _term_level(t: Term) -> int:
    match t:
        case Add() | Sub():
            return _SUM
        case Mul():
            return _PRODUCT
        case Neg():
            return _NEGATION
        case _:
            return _TERM_ATOM


def _term(t: Term, floats: bool) -> str:
    match t:
        case Var(name=name):
            return name
        case Const(value=v):
            return format_number(v, floats=floats)
        case Abs(arg=a):
            return f"abs({_term(a, floats)})"
        case Neg(arg=Const(value=v)):
            # -2 is the constant; -(2) is the negation of 2, and - -2 that of -2.
            shown = format_number(v, floats=floats)
            return f"- {shown}" if v < 0 else f"-({shown})"
        case Neg(arg=a):
            inner = _term(a, floats)
            if _term_level(a) < _NEGATION:
                return f"-({inner})"
            return f"- {inner}" if inner.startswith("-") else f"-{inner}"
        case Add(left=a, right=b) | Sub(left=a, right=b):
            sign = "+" if isinstance(t, Add) else "-"
            return f"{_term(a, floats)} {sign} {_term_operand(b, floats, above=_SUM)}"
        case Mul(left=a, right=b):
            left = _term(a, floats) if _term_level(a) >= _PRODUCT else f"({_term(a, floats)})"
            return f"{left} * {_term_operand(b, floats, above=_PRODUCT)}"
    raise TypeError(f"not a term: {t!r}")


def _term_operand(t: Term, floats: bool, *, above: int) -> str:
    """A right operand: parenthesised unless it binds strictly tighter than ``above``."""
    text = _term(t, floats)
    return text if _term_level(t) > above else f"({text})"


def _comparison_side(t: Term, floats: bool) -> str:
    text = _term(t, floats)
    lead = t
    while isinstance(lead, Add | Sub | Mul):
        lead = lead.left
    if isinstance(lead, Var) and lead.name in _OPERATOR_LETTERS and text.startswith(f"{lead.name} - "):
        return f"({lead.name}){text[len(lead.name) :]}"
    return text


def _interval(iv: Interval, sp: _Spelling) -> str:
    if iv.is_default:
        return ""
    lo = format_number(float(iv.lo), floats=sp.floats)
    hi = sp.table["inf"] if iv.hi is None else format_number(float(iv.hi), floats=sp.floats)
    return f"[{lo},{hi}]"


def _level(f: Formula) -> int:
    match f:
        case Iff() | Xor():
            return _EQUIV
        case Implies():
            return _IMPLIES
        case Or():
            return _OR
        case And():
            return _AND
        case Until():
            return _UNTIL
        case Not() | Always() | Eventually() | Next():
            return _PREFIX
        case _:
            return _ATOM


def _wrap(f: Formula, sp: _Spelling, *, above: int) -> str:
    """Print ``f`` as an operand; parenthesise unless it binds strictly tighter than ``above``
    (or always, under full parenthesisation)."""
    text = _fmt(f, sp)
    return text if _level(f) > above and not sp.full else f"({text})"


def _operand(f: Formula, sp: _Spelling, *, sep: str = "") -> str:
    """Operand of a prefix operator or of ``U``: all but prefix forms get parentheses (under full
    parenthesisation, prefix forms too).

    ``sep`` goes before a prefix-form operand, so that ``G`` then ``F`` prints as ``G F(…)``
    rather than the identifier ``GF``.
    """
    if _level(f) == _PREFIX and not sp.full:
        return sep + _fmt(f, sp)
    return f"({_fmt(f, sp)})"


def _fmt(f: Formula, sp: _Spelling) -> str:
    table = sp.table
    match f:
        case BoolConst(value=v):
            return "true" if v else "false"
        case Compare(op=op, left=a, right=b):
            return f"{_comparison_side(a, sp.floats)} {table[op]} {_term(b, sp.floats)}"
        case Prop(name=name):
            return name
        case Not(arg=g):
            return table["not"] + _operand(g, sp)
        case And(args=gs):
            # Nested conjunctions keep their parentheses so the tree shape round-trips.
            return table["and"].join(_wrap(g, sp, above=_AND) for g in gs)
        case Or(args=gs):
            return table["or"].join(_wrap(g, sp, above=_OR) for g in gs)
        case Implies(left=a, right=b):
            # Right-associative: a ⇒ (b ⇒ c) prints as a ⇒ b ⇒ c.
            return f"{_wrap(a, sp, above=_IMPLIES)}{table['implies']}{_wrap(b, sp, above=_EQUIV)}"
        case Iff(left=a, right=b) | Xor(left=a, right=b):
            sep = table["iff" if isinstance(f, Iff) else "xor"]
            return f"{_wrap(a, sp, above=_EQUIV)}{sep}{_wrap(b, sp, above=_EQUIV)}"
        case Always(arg=g, interval=iv):
            return f"{table['G']}{_interval(iv, sp)}{_operand(g, sp, sep=' ')}"
        case Eventually(arg=g, interval=iv):
            return f"{table['F']}{_interval(iv, sp)}{_operand(g, sp, sep=' ')}"
        case Next(arg=g):
            return f"{table['X']}{_operand(g, sp, sep=' ')}"
        case Until(left=a, right=b, interval=iv):
            right = _fmt(b, sp) if isinstance(b, Until) and not sp.full else _operand(b, sp)
            return f"{_operand(a, sp)} {table['U']}{_interval(iv, sp)} {right}"
    raise TypeError(f"not a formula: {f!r}")
