"""The STL formula tree: closed, immutable and two-sorted.

Numeric *terms* (:class:`Var`, :class:`Const` and the arithmetic over them: :class:`Neg`,
:class:`Add`, :class:`Sub`, :class:`Mul` by a constant, :class:`Abs`) only appear inside a
:class:`Compare`; everything else is a Boolean *formula*. Nodes are frozen dataclasses, so they
are hashable, compare by value and can be shared between formulas (the evaluators cache results
per node).

Temporal operators carry an :class:`Interval` of integer steps ``[lo, hi]``; ``hi=None`` means
unbounded (to the end of the trace). ``And``/``Or`` are n-ary with at least two operands; the
parser keeps a parenthesised conjunction inside a conjunction as its own node, so that
``parse(print(f)) == f`` holds for every tree.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TypeAlias

from safenet_core.errors import FormulaError

__all__ = [
    "FALSE",
    "TRUE",
    "Abs",
    "Add",
    "Always",
    "And",
    "BoolConst",
    "CmpOp",
    "Compare",
    "Const",
    "Eventually",
    "Formula",
    "Iff",
    "Implies",
    "Interval",
    "Mul",
    "Neg",
    "Next",
    "Not",
    "Or",
    "Prop",
    "Sub",
    "Term",
    "Until",
    "Var",
    "Xor",
    "conjuncts",
    "signals",
    "term_signals",
]


# --------------------------------------------------------------------------- terms


class _TermOps:
    """Arithmetic sugar shared by all term nodes: ``x - y``, ``2 * x``, ``-x``, ``abs(x - y)``.

    Numbers on either side become :class:`Const`; the result is a plain term node. ``self`` goes
    through :func:`_as_term` too: it is always a term node, and that check tells mypy so.
    """

    __slots__ = ()

    def __add__(self, other: Term | float) -> Add:
        return Add(_as_term(self), _as_term(other))

    def __radd__(self, other: float) -> Add:
        return Add(_as_term(other), _as_term(self))

    def __sub__(self, other: Term | float) -> Sub:
        return Sub(_as_term(self), _as_term(other))

    def __rsub__(self, other: float) -> Sub:
        return Sub(_as_term(other), _as_term(self))

    def __mul__(self, other: Term | float) -> Mul:
        return Mul(_as_term(self), _as_term(other))

    def __rmul__(self, other: float) -> Mul:
        return Mul(_as_term(other), _as_term(self))

    def __neg__(self) -> Neg:
        return Neg(_as_term(self))

    def __abs__(self) -> Abs:
        return Abs(_as_term(self))


@dataclass(frozen=True, slots=True)
class Var(_TermOps):
    """A signal, looked up by name in the trace."""

    name: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise FormulaError(f"signal name {self.name!r} is not an identifier")


@dataclass(frozen=True, slots=True)
class Const(_TermOps):
    """A finite numeric constant."""

    value: float

    def __post_init__(self) -> None:
        if isinstance(self.value, bool) or not isinstance(self.value, int | float):
            raise FormulaError(f"constant must be a number, got {self.value!r}")
        if not math.isfinite(self.value):
            raise FormulaError(f"constant must be finite, got {self.value!r}")
        # Store one representation so that Const(1) == Const(1.0) and hashes agree.
        object.__setattr__(self, "value", float(self.value))


@dataclass(frozen=True, slots=True)
class Neg(_TermOps):
    """``-arg``."""

    arg: Term

    def __post_init__(self) -> None:
        _check_terms("-", self.arg)


@dataclass(frozen=True, slots=True)
class Add(_TermOps):
    """``left + right``."""

    left: Term
    right: Term

    def __post_init__(self) -> None:
        _check_terms("+", self.left, self.right)


@dataclass(frozen=True, slots=True)
class Sub(_TermOps):
    """``left - right``."""

    left: Term
    right: Term

    def __post_init__(self) -> None:
        _check_terms("-", self.left, self.right)


@dataclass(frozen=True, slots=True)
class Mul(_TermOps):
    """``left * right`` where at least one side reads no signal (constant scaling: ``2 * x``).

    Products of signals are refused: terms stay linear up to ``abs``, which keeps robustness a
    distance in the signals' own units.
    """

    left: Term
    right: Term

    def __post_init__(self) -> None:
        _check_terms("*", self.left, self.right)
        if term_signals(self.left) and term_signals(self.right):
            raise FormulaError(
                "`*` needs a constant on one side (e.g. 2 * x); products of signals are not supported"
            )


@dataclass(frozen=True, slots=True)
class Abs(_TermOps):
    """``abs(arg)``."""

    arg: Term

    def __post_init__(self) -> None:
        _check_terms("abs", self.arg)


Term: TypeAlias = Var | Const | Neg | Add | Sub | Mul | Abs

_TERM_TYPES = (Var, Const, Neg, Add, Sub, Mul, Abs)


def _check_terms(op: str, *sides: object) -> None:
    for side in sides:
        if not isinstance(side, _TERM_TYPES):
            raise FormulaError(f"operands of `{op}` must be terms (Var, Const, …), got {side!r}")


def _as_term(v: object) -> Term:
    if isinstance(v, _TERM_TYPES):
        return v
    if isinstance(v, int | float) and not isinstance(v, bool):
        return Const(v)
    raise FormulaError(f"expected a term or a number, got {v!r}")


class CmpOp(enum.Enum):
    """Comparison operators, valued by their canonical ASCII spelling."""

    LT = "<"
    LE = "<="
    GT = ">"
    GE = ">="
    EQ = "=="
    NE = "!="


# --------------------------------------------------------------------------- intervals


@dataclass(frozen=True, slots=True)
class Interval:
    """A validated window of integer steps ``[lo, hi]`` relative to the current step.

    Args:
        lo: First step, ``>= 0``.
        hi: Last step, ``>= lo``; ``None`` for unbounded (to the end of the trace).
    """

    lo: int = 0
    hi: int | None = None

    def __post_init__(self) -> None:
        for name, v in (("lo", self.lo), ("hi", self.hi)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
                raise FormulaError(f"interval bound `{name}` must be an integer, got {v!r}")
        if self.lo < 0:
            raise FormulaError(f"interval [{self.lo},{self.hi}] starts below 0")
        if self.hi is not None and self.hi < self.lo:
            raise FormulaError(f"interval [{self.lo},{self.hi}] ends before it starts")

    @property
    def unbounded(self) -> bool:
        """True for ``[lo, ∞)``."""
        return self.hi is None

    @property
    def is_default(self) -> bool:
        """True for ``[0, ∞)``, which the printer omits."""
        return self.lo == 0 and self.hi is None


UNBOUNDED = Interval()

# --------------------------------------------------------------------------- formulas


class _FormulaOps:
    """Operator sugar shared by all formula nodes: ``a & b``, ``a | b``, ``~a``, ``a >> b``, ``a ^ b``.

    ``self`` goes through :func:`_as_formula`: it is always a formula node, and that check tells
    mypy so.
    """

    __slots__ = ()

    def __and__(self, other: Formula) -> And:
        return And((_as_formula(self), other))

    def __or__(self, other: Formula) -> Or:
        return Or((_as_formula(self), other))

    def __invert__(self) -> Not:
        return Not(_as_formula(self))

    def __rshift__(self, other: Formula) -> Implies:
        return Implies(_as_formula(self), other)

    def __xor__(self, other: Formula) -> Xor:
        return Xor(_as_formula(self), other)

    def __str__(self) -> str:
        from safenet_core.stl.printer import to_text

        return to_text(_as_formula(self))


@dataclass(frozen=True, slots=True)
class BoolConst(_FormulaOps):
    """``true`` or ``false``."""

    value: bool


TRUE = BoolConst(True)
FALSE = BoolConst(False)


@dataclass(frozen=True, slots=True)
class Compare(_FormulaOps):
    """An atomic predicate ``left op right`` between two terms."""

    op: CmpOp
    left: Term
    right: Term

    def __post_init__(self) -> None:
        if not isinstance(self.op, CmpOp):
            raise FormulaError(f"comparison operator must be a CmpOp, got {self.op!r}")
        for side in (self.left, self.right):
            if not isinstance(side, _TERM_TYPES):
                raise FormulaError(f"comparison operands must be terms (Var, Const, …), got {side!r}")

    @staticmethod
    def of(left: Term | str | float, op: str, right: Term | str | float) -> Compare:
        """Build ``left op right`` from names, numbers and terms.

        ``Compare.of("x", "<=", 3)``, or
        ``Compare.of(abs(Var("x1") - Var("x2")) + abs(Var("y1") - Var("y2")), ">=", 1)``.
        """
        return Compare(CmpOp(op), _term(left), _term(right))


def _term(v: Term | str | float) -> Term:
    return Var(v) if isinstance(v, str) else _as_term(v)


@dataclass(frozen=True, slots=True)
class Prop(_FormulaOps):
    """A bare signal used as a formula (``G a``, ``a U b``), as RTAMT reads one.

    True where the signal is ``> 0``; its robustness is the signal's value. For a Boolean signal
    (0/1) that is "a holds"; semantically ``Prop("a")`` is ``Compare.of("a", ">", 0)``, kept as
    its own node so that the text prints back as written.
    """

    name: str

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise FormulaError(f"signal name {self.name!r} is not an identifier")


@dataclass(frozen=True, slots=True)
class Not(_FormulaOps):
    """Negation."""

    arg: Formula


@dataclass(frozen=True, slots=True)
class And(_FormulaOps):
    """n-ary conjunction (two or more operands)."""

    args: tuple[Formula, ...]

    def __post_init__(self) -> None:
        _check_nary("And", self.args)


@dataclass(frozen=True, slots=True)
class Or(_FormulaOps):
    """n-ary disjunction (two or more operands)."""

    args: tuple[Formula, ...]

    def __post_init__(self) -> None:
        _check_nary("Or", self.args)


@dataclass(frozen=True, slots=True)
class Implies(_FormulaOps):
    """``left ⇒ right``."""

    left: Formula
    right: Formula


@dataclass(frozen=True, slots=True)
class Iff(_FormulaOps):
    """``left ⇔ right``: both hold or neither. Robustness ``-|ρ(left) - ρ(right)|``, as RTAMT."""

    left: Formula
    right: Formula


@dataclass(frozen=True, slots=True)
class Xor(_FormulaOps):
    """``left ⊕ right``: exactly one holds. Robustness ``|ρ(left) - ρ(right)|``, as RTAMT."""

    left: Formula
    right: Formula


@dataclass(frozen=True, slots=True)
class Always(_FormulaOps):
    """``G[lo,hi] arg``: arg holds at every step of the window (cut at the trace end)."""

    arg: Formula
    interval: Interval = UNBOUNDED


@dataclass(frozen=True, slots=True)
class Eventually(_FormulaOps):
    """``F[lo,hi] arg``: arg holds at some step of the window (cut at the trace end)."""

    arg: Formula
    interval: Interval = UNBOUNDED


@dataclass(frozen=True, slots=True)
class Next(_FormulaOps):
    """``X arg``: arg holds at the next step; vacuously true at the last step (as in RTAMT)."""

    arg: Formula


@dataclass(frozen=True, slots=True)
class Until(_FormulaOps):
    """``left U[lo,hi] right``: right holds at some t' in the window, left at every step before t'."""

    left: Formula
    right: Formula
    interval: Interval = UNBOUNDED


Formula: TypeAlias = (
    BoolConst | Compare | Prop | Not | And | Or | Implies | Iff | Xor | Always | Eventually | Next | Until
)

_FORMULA_TYPES = (BoolConst, Compare, Prop, Not, And, Or, Implies, Iff, Xor, Always, Eventually, Next, Until)


def _as_formula(v: object) -> Formula:
    if isinstance(v, _FORMULA_TYPES):
        return v
    raise FormulaError(f"expected a formula, got {v!r}")


def _check_nary(kind: str, args: tuple[Formula, ...]) -> None:
    if not isinstance(args, tuple):
        raise FormulaError(f"{kind} takes a tuple of formulas, got {type(args).__name__}")
    if len(args) < 2:
        raise FormulaError(f"{kind} needs at least two operands, got {len(args)}")
    for a in args:
        if not isinstance(a, _FORMULA_TYPES):
            raise FormulaError(f"{kind} operand is not a formula: {a!r}")


# --------------------------------------------------------------------------- queries


def signals(formula: Formula) -> frozenset[str]:
    """The names of all signals a formula reads."""
    out: set[str] = set()
    stack: list[Formula] = [formula]
    while stack:
        f = stack.pop()
        match f:
            case Compare(left=a, right=b):
                out.update(term_signals(a), term_signals(b))
            case Prop(name=name):
                out.add(name)
            case Not(arg=g) | Always(arg=g) | Eventually(arg=g) | Next(arg=g):
                stack.append(g)
            case And(args=gs) | Or(args=gs):
                stack.extend(gs)
            case (
                Implies(left=a, right=b)
                | Iff(left=a, right=b)
                | Xor(left=a, right=b)
                | Until(left=a, right=b)
            ):
                stack.extend((a, b))
            case BoolConst():
                pass
    return frozenset(out)


def term_signals(term: Term) -> frozenset[str]:
    """The names of all signals a term reads."""
    out: set[str] = set()
    stack: list[Term] = [term]
    while stack:
        t = stack.pop()
        match t:
            case Var(name=name):
                out.add(name)
            case Neg(arg=a) | Abs(arg=a):
                stack.append(a)
            case Add(left=a, right=b) | Sub(left=a, right=b) | Mul(left=a, right=b):
                stack.extend((a, b))
            case Const():
                pass
    return frozenset(out)


def conjuncts(formula: Formula) -> tuple[Formula, ...]:
    """Split a top-level conjunction into its parts, flattening nested conjunctions.

    ``a ∧ (b ∧ c) ∧ G(d)`` gives ``(a, b, c, G(d))``; a formula that is not a conjunction is
    its own single part. Conjunctions under other operators are left alone.
    """
    if not isinstance(formula, And):
        return (formula,)
    out: list[Formula] = []
    for a in formula.args:
        out.extend(conjuncts(a))
    return tuple(out)
