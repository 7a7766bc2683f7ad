"""Canonical text for formulas, in a Unicode style (as the paper writes) and an ASCII style.

The output always parses back to the same tree: ``parse(to_text(f, style)) == f`` for both
styles. Parentheses are added only where precedence needs them, plus around comparisons that are
operands of a temporal operator or of ``¬`` (``G[1,1](D = 0)``, ``(A = 0) U (C ≠ 0)``), which is
how the paper writes them.

Precedence, loosest first: ``⇔``/``⊕`` (not associative: nested ones keep their parentheses),
``⇒`` (right-associative), ``∨``, ``∧``, ``U`` (right-associative), then the prefix operators
``¬ G F X``, then comparisons and bare signals. Inside terms: ``+``/``-`` (left-
associative), then ``*``, then unary ``-``, then signals, numbers and ``abs(…)``.
"""

from __future__ import annotations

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

__all__ = ["Style", "format_number", "to_text"]

Style = Literal["unicode", "ascii"]

_UNICODE: dict[object, str] = {
    "iff": " ⇔ ",
    "xor": " ⊕ ",
    "and": " ∧ ",
    "or": " ∨ ",
    "implies": " ⇒ ",
    "not": "¬",
    "inf": "∞",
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
    **{op: op.value for op in CmpOp},
}

# Binding strength: higher binds tighter.
_EQUIV, _IMPLIES, _OR, _AND, _UNTIL, _PREFIX, _ATOM = range(7)


def to_text(formula: Formula, style: Style = "unicode") -> str:
    """Print a formula canonically.

    Args:
        formula: The formula tree.
        style: ``"unicode"`` (``∧ ∨ ¬ ⇒ ≤ ≥ ≠ =``) or ``"ascii"`` (``& | ! -> <= >= != ==``).
    """
    table = _UNICODE if style == "unicode" else _ASCII
    return _fmt(formula, table)


def format_number(v: float) -> str:
    """Shortest text for a constant: ``3`` rather than ``3.0``, ``0.25``, ``1e+20``."""
    if v.is_integer() and abs(v) < 1e16:
        return str(int(v))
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


def _term(t: Term) -> str:
    match t:
        case Var(name=name):
            return name
        case Const(value=v):
            return format_number(v)
        case Abs(arg=a):
            return f"abs({_term(a)})"
        case Neg(arg=Const(value=v)):
            # -2 is the constant; -(2) is the negation of 2, and - -2 that of -2.
            return f"- {format_number(v)}" if v < 0 else f"-({format_number(v)})"
        case Neg(arg=a):
            inner = _term(a)
            if _term_level(a) < _NEGATION:
                return f"-({inner})"
            return f"- {inner}" if inner.startswith("-") else f"-{inner}"
        case Add(left=a, right=b) | Sub(left=a, right=b):
            sign = "+" if isinstance(t, Add) else "-"
            return f"{_term(a)} {sign} {_term_operand(b, above=_SUM)}"
        case Mul(left=a, right=b):
            left = _term(a) if _term_level(a) >= _PRODUCT else f"({_term(a)})"
            return f"{left} * {_term_operand(b, above=_PRODUCT)}"
    raise TypeError(f"not a term: {t!r}")


def _term_operand(t: Term, *, above: int) -> str:
    """A right operand: parenthesised unless it binds strictly tighter than ``above``."""
    text = _term(t)
    return text if _term_level(t) > above else f"({text})"


def _comparison_side(t: Term) -> str:
    text = _term(t)
    lead = t
    while isinstance(lead, Add | Sub | Mul):
        lead = lead.left
    if isinstance(lead, Var) and lead.name in _OPERATOR_LETTERS and text.startswith(f"{lead.name} - "):
        return f"({lead.name}){text[len(lead.name) :]}"
    return text


def _interval(iv: Interval, table: dict[object, str]) -> str:
    if iv.is_default:
        return ""
    hi = table["inf"] if iv.hi is None else str(iv.hi)
    return f"[{iv.lo},{hi}]"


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


def _wrap(f: Formula, table: dict[object, str], *, above: int) -> str:
    """Print ``f`` as an operand; parenthesise unless it binds strictly tighter than ``above``."""
    text = _fmt(f, table)
    return text if _level(f) > above else f"({text})"


def _operand(f: Formula, table: dict[object, str], *, sep: str = "") -> str:
    """Operand of a prefix operator or of ``U``: all but prefix forms get parentheses.

    ``sep`` goes before a prefix-form operand, so that ``G`` then ``F`` prints as ``G F(…)``
    rather than the identifier ``GF``.
    """
    if _level(f) == _PREFIX:
        return sep + _fmt(f, table)
    return f"({_fmt(f, table)})"


def _fmt(f: Formula, table: dict[object, str]) -> str:
    match f:
        case BoolConst(value=v):
            return "true" if v else "false"
        case Compare(op=op, left=a, right=b):
            return f"{_comparison_side(a)} {table[op]} {_term(b)}"
        case Prop(name=name):
            return name
        case Not(arg=g):
            return table["not"] + _operand(g, table)
        case And(args=gs):
            # Nested conjunctions keep their parentheses so the tree shape round-trips.
            return table["and"].join(_wrap(g, table, above=_AND) for g in gs)
        case Or(args=gs):
            return table["or"].join(_wrap(g, table, above=_OR) for g in gs)
        case Implies(left=a, right=b):
            # Right-associative: a ⇒ (b ⇒ c) prints as a ⇒ b ⇒ c.
            return f"{_wrap(a, table, above=_IMPLIES)}{table['implies']}{_wrap(b, table, above=_EQUIV)}"
        case Iff(left=a, right=b) | Xor(left=a, right=b):
            sep = table["iff" if isinstance(f, Iff) else "xor"]
            return f"{_wrap(a, table, above=_EQUIV)}{sep}{_wrap(b, table, above=_EQUIV)}"
        case Always(arg=g, interval=iv):
            return f"G{_interval(iv, table)}{_operand(g, table, sep=' ')}"
        case Eventually(arg=g, interval=iv):
            return f"F{_interval(iv, table)}{_operand(g, table, sep=' ')}"
        case Next(arg=g):
            return f"X{_operand(g, table, sep=' ')}"
        case Until(left=a, right=b, interval=iv):
            right = _fmt(b, table) if isinstance(b, Until) else _operand(b, table)
            return f"{_operand(a, table)} U{_interval(iv, table)} {right}"
    raise TypeError(f"not a formula: {f!r}")
