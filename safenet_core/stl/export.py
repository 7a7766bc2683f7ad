"""Formulas in the syntax of other STL tools, for users who cross-check or migrate.

Only the syntax is translated; see :mod:`safenet_core.stl.semantics` for the conventions under
which RTAMT's discrete-time offline monitor gives the same robustness as ours.
"""

from __future__ import annotations

from safenet_core.errors import FormulaError
from safenet_core.stl.formula import (
    Abs,
    Add,
    Always,
    And,
    BoolConst,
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
from safenet_core.stl.printer import format_number

__all__ = ["RTAMT_RESERVED", "rtamt_name", "to_rtamt"]

# Names RTAMT's parser takes as keywords or units (found by declaring each as a signal); a
# block named F or U is common in our tasks. They are written with a prefix instead.
RTAMT_RESERVED = frozenset(
    [
        "F",
        "G",
        "H",
        "O",
        "S",
        "U",
        "W",
        "X",
        "Y",
        "s",
        "ms",
        "us",
        "ns",
        "ps",
        "xor",
        "abs",
        "rise",
        "fall",
        "once",
        "since",
        "historically",
        "prev",
        "int",
        "float",
        "input",
        "output",
        "const",
        "pow",
        "sqrt",
        "exp",
        "until",
        "always",
        "eventually",
        "next",
        "not",
        "and",
        "or",
        "implies",
        "iff",
        "true",
        "false",
        "unless",
        "topic",
        "import",
        "from",
        "specification",
        "assertion",
        "internal",
        "bool",
        "real",
        "long",
        "complex",
    ]
)


def rtamt_name(signal: str) -> str:
    """The variable name :func:`to_rtamt` uses for a signal (``sig_F`` for ``F``)."""
    return f"sig_{signal}" if signal in RTAMT_RESERVED or signal.startswith("sig_") else signal


_RTAMT_CMP = {"<": "<", "<=": "<=", ">": ">", ">=": ">=", "==": "==", "!=": "!=="}


def _rtamt_interval(iv: Interval) -> str:
    if iv.is_default:
        return ""
    if iv.hi is None:
        raise FormulaError(f"RTAMT has no half-open interval [{iv.lo},∞)")
    return f"[{iv.lo}:{iv.hi}]"


def _rtamt_term(t: Term) -> str:
    """A term, fully parenthesised: RTAMT's parser reports ``x - y - 1`` as ambiguous."""
    match t:
        case Var(name=name):
            return rtamt_name(name)
        case Const(value=v):
            return format_number(v)
        case Neg(arg=a):
            # RTAMT has unary minus on literals only; -1 * a gives the same float, -0.0 included.
            return f"(-1 * {_rtamt_term(a)})"
        case Abs(arg=a):
            return f"abs({_rtamt_term(a)})"
        case Add(left=a, right=b):
            return f"({_rtamt_term(a)} + {_rtamt_term(b)})"
        case Sub(left=a, right=b):
            return f"({_rtamt_term(a)} - {_rtamt_term(b)})"
        case Mul(left=a, right=b):
            return f"({_rtamt_term(a)} * {_rtamt_term(b)})"
    raise TypeError(f"not a term: {t!r}")


def to_rtamt(formula: Formula) -> str:
    """RTAMT specification text (``always[a:b]``, ``until``, ``!==`` …), fully parenthesised.

    Signals whose names RTAMT reserves are renamed by :func:`rtamt_name`; declare and feed the
    variables under those names.

    Raises:
        FormulaError: For ``true``/``false`` and ``[a,∞)`` intervals, which RTAMT cannot express.
    """
    match formula:
        case BoolConst():
            raise FormulaError("RTAMT has no Boolean constants")
        case Compare(op=op, left=a, right=b):
            return f"({_rtamt_term(a)} {_RTAMT_CMP[op.value]} {_rtamt_term(b)})"
        case Prop(name=name):
            # RTAMT reads a bare variable with this robustness too, but its bounded always and
            # eventually pad their operand's list in place, and a bare variable's list is the
            # input itself: `always[0:2](a) and (a > 0)` then reads a padded `a` (0.4.10).
            return f"({rtamt_name(name)} > 0)"
        case Not(arg=g):
            return f"(not {to_rtamt(g)})"
        case And(args=gs):
            return "(" + " and ".join(to_rtamt(g) for g in gs) + ")"
        case Or(args=gs):
            return "(" + " or ".join(to_rtamt(g) for g in gs) + ")"
        case Implies(left=a, right=b):
            return f"({to_rtamt(a)} -> {to_rtamt(b)})"
        case Iff(left=a, right=b):
            return f"({to_rtamt(a)} iff {to_rtamt(b)})"
        case Xor(left=a, right=b):
            return f"({to_rtamt(a)} xor {to_rtamt(b)})"
        case Always(arg=g, interval=iv):
            return f"(always{_rtamt_interval(iv)}{to_rtamt(g)})"
        case Eventually(arg=g, interval=iv):
            return f"(eventually{_rtamt_interval(iv)}{to_rtamt(g)})"
        case Next(arg=g):
            return f"(next{to_rtamt(g)})"
        case Until(left=a, right=b, interval=iv):
            return f"({to_rtamt(a)} until{_rtamt_interval(iv)} {to_rtamt(b)})"
    raise TypeError(f"not a formula: {formula!r}")
