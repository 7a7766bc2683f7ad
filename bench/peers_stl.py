"""Translators from our STL formula tree to the peers that ``bench/bench_stl.py`` compares against.

Each peer gets a :class:`Peer`: a formula compiled once (``prepare``) and a per-trace call
(``evaluate``) that builds the peer's own trace object from one row of the batch and returns the
robustness at step 0 — trace construction is part of what a user pays per trace, so it is inside
the timed call.

- **RTAMT** (``rtamt.StlDiscreteTimeOfflineSpecification``): spec text from
  :func:`safenet_core.stl.export.to_rtamt`; the reference semantics, expected to agree exactly.
- **Argus** (``argus-temporal-logic``): expression objects built node by node. ``x == c`` maps to
  ``Cmp.equal`` (robustness ``-|x-c|``, as ours); ``x != c`` maps to ``Not(Cmp.equal)`` because
  Argus 0.1.4's ``Cmp.not_equal`` returns ``-|x-c|`` as well (a sign bug), which would make
  every ``≠`` atom mean ``=``. Signals use constant (zero-order hold) interpolation. Argus rejects
  singleton windows (and its ``Next`` panics), so ``G[a,a]``/``F[a,a]`` get the window
  ``[a, a+0.5]``, which under zero-order hold reads the one sample at ``a``. Argus is a speed peer
  only: in 0.1.4 its bounded ``G``/``F`` ignore the upper bound on monotone stretches (``G[0,2]``
  of a decreasing signal returns the minimum of the whole suffix) and its until differs too.
- **banquo** (``pybanquo``): atoms are linear predicates ``a·x <= b`` with robustness
  ``b - a·x``. ``x <= c``/``x < c`` → ``x <= c``; ``x >= c``/``x > c`` → ``-x <= -c`` (strictness
  does not change robustness). ``x == c`` → ``(x <= c) ∧ (-x <= -c)``, robustness
  ``min(c-x, x-c) = -|x-c|``, and ``x != c`` → the disjunction, ``|x-c|`` — both exactly ours.
  banquo's object API has no Until, and its parser's ``U`` is unbounded and *inclusive* (ψ's
  step must satisfy φ too), so ``φ U ψ`` is written as banquo text ``(φ ∨ ψ) U ψ``, which equals
  our non-inclusive until exactly; a bounded until is expanded with the identities of
  :func:`safenet_core.stl.semantics._until` (``F[0,b-a]ψ ∧ …`` and ``G[0,a-1]φ ∧ F[a,a](…)``).
  The parsed formula is used because banquo's Python operator objects (``Predicate``, ``And``,
  ``Always.with_bounds``) wrap every node in Python and ran about 25× slower here.
  Implications, Boolean constants and unbounded ``G``/``F`` windows with ``lo > 0`` are handled
  where banquo has them; anything else raises :class:`Unsupported` and the bench skips banquo
  for that spec with a note.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from safenet_core.stl import (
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
    signals,
)
from safenet_core.stl.export import rtamt_name, to_rtamt
from safenet_core.stl.printer import format_number

__all__ = [
    "PEERS",
    "Peer",
    "Unsupported",
    "argus_expr",
    "banquo_formula",
    "banquo_text",
    "needed_signals",
    "rtamt_spec",
]

Row = dict[str, np.ndarray[Any, Any]]


class Unsupported(Exception):
    """The peer cannot express this formula faithfully."""


@dataclass(frozen=True)
class Peer:
    """A peer monitor: ``prepare(formula, names)`` once, then ``evaluate(prepared, row)`` per trace."""

    name: str
    version: str
    prepare: Callable[[Formula, list[str]], Any]
    evaluate: Callable[[Any, Row], float]
    note: str


# --------------------------------------------------------------------------- RTAMT


def rtamt_spec(formula: Formula, names: list[str]) -> Any:
    """An RTAMT discrete-time offline specification of ``formula``, parsed and ready."""
    import rtamt

    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in names:
        spec.declare_var(rtamt_name(name), "float")
    spec.spec = to_rtamt(formula)
    spec.parse()
    return spec


def _rtamt_eval(spec: Any, row: Row) -> float:
    length = len(next(iter(row.values())))
    if length < 2:
        raise Unsupported("RTAMT's offline monitor crashes on one-step traces")
    data: dict[str, list[float]] = {"time": list(range(length))}
    for name, values in row.items():
        data[rtamt_name(name)] = values.tolist()
    return float(spec.evaluate(data)[0][1])


# --------------------------------------------------------------------------- Argus


def _argus_interval(lo: int, hi: int | None) -> tuple[float | None, float | None]:
    if lo == 0 and hi is None:
        return (None, None)
    if hi == lo:
        # Argus rejects singleton windows (and its Next panics); under zero-order hold the signal
        # is constant on [a, a+1), so [a, a+0.5] reads the same single sample.
        return (float(lo), lo + 0.5)
    return (float(lo), None if hi is None else float(hi))


def argus_expr(formula: Formula) -> Any:
    """An Argus ``BoolExpr`` for ``formula`` (signals as ``VarFloat``)."""
    import argus

    def term(t: Term) -> Any:
        match t:
            case Var(name=name):
                return argus.VarFloat(name)
            case Const(value=v):
                return argus.ConstFloat(v)
            case Neg(arg=a):
                return -term(a)
            case Abs(arg=a):
                return abs(term(a))
            case Add(left=a, right=b):
                return term(a) + term(b)
            case Sub(left=a, right=b):
                return term(a) - term(b)
            case Mul(left=a, right=b):
                return term(a) * term(b)
        raise TypeError(f"not a term: {t!r}")

    def go(f: Formula) -> Any:
        match f:
            case BoolConst(value=v):
                return argus.ConstBool(v)
            case Prop(name=name):
                return argus.Cmp.greater_than(argus.VarFloat(name), argus.ConstFloat(0.0))
            case Iff() | Xor():
                raise Unsupported("Argus has no ⇔/⊕ with RTAMT's robustness")
            case Compare(op=op, left=a, right=b):
                lhs, rhs = term(a), term(b)
                match op:
                    case CmpOp.LT:
                        return argus.Cmp.less_than(lhs, rhs)
                    case CmpOp.LE:
                        return argus.Cmp.less_than_eq(lhs, rhs)
                    case CmpOp.GT:
                        return argus.Cmp.greater_than(lhs, rhs)
                    case CmpOp.GE:
                        return argus.Cmp.greater_than_eq(lhs, rhs)
                    case CmpOp.EQ:
                        return argus.Cmp.equal(lhs, rhs)
                    case CmpOp.NE:
                        # Cmp.not_equal has the robustness of equal in 0.1.4; negate equal instead.
                        return argus.Not(argus.Cmp.equal(lhs, rhs))
            case Not(arg=g):
                return argus.Not(go(g))
            case And(args=gs):
                return argus.And([go(g) for g in gs])
            case Or(args=gs):
                return argus.Or([go(g) for g in gs])
            case Implies(left=a, right=b):
                return argus.Or([argus.Not(go(a)), go(b)])
            case Always(arg=g, interval=iv):
                return argus.Always(go(g), interval=_argus_interval(iv.lo, iv.hi))
            case Eventually(arg=g, interval=iv):
                return argus.Eventually(go(g), interval=_argus_interval(iv.lo, iv.hi))
            case Next(arg=g):
                return argus.Next(go(g))
            case Until(left=a, right=b, interval=iv):
                return argus.Until(go(a), go(b), interval=_argus_interval(iv.lo, iv.hi))
        raise TypeError(f"not a formula: {f!r}")

    return go(formula)


def _argus_prepare(formula: Formula, names: list[str]) -> Any:
    # Unsupported is raised here, in prepare, so that the bench skips Argus with a note.
    return argus_expr(formula)


def _argus_eval(expr: Any, row: Row) -> float:
    import argus

    trace = argus.Trace(
        {
            name: argus.FloatSignal.from_samples(
                list(enumerate(values.tolist())), interpolation_method="constant"
            )
            for name, values in row.items()
        }
    )
    out = argus.eval_robust_semantics(expr, trace, interpolation_method="constant")
    value = out.at(0.0)
    return math.nan if value is None else float(value)


# --------------------------------------------------------------------------- banquo


def _banquo_pred(var: str, sign: float, bound: float) -> str:
    """``sign * var <= bound`` as banquo text."""
    return f"({format_number(sign)} * {var} <= {format_number(bound)})"


def _banquo_atom(f: Compare) -> str:
    """``f`` as banquo linear predicates (robustness ``b - a·x`` of ``a·x <= b``)."""
    a: Term = f.left
    b: Term = f.right
    op = f.op
    if isinstance(a, Const) and isinstance(b, Var):
        flipped = {CmpOp.LT: CmpOp.GT, CmpOp.LE: CmpOp.GE, CmpOp.GT: CmpOp.LT, CmpOp.GE: CmpOp.LE}
        a, b, op = b, a, flipped.get(op, op)
    if not (isinstance(a, Var) and isinstance(b, Const)):
        # var-vs-var and const-vs-const atoms are expressible but do not occur in the benchmark.
        raise Unsupported(f"banquo translation handles `var op const` atoms only, got {f}")
    le, ge = _banquo_pred(a.name, 1.0, b.value), _banquo_pred(a.name, -1.0, -b.value)
    match op:
        case CmpOp.LT | CmpOp.LE:
            return le
        case CmpOp.GT | CmpOp.GE:
            return ge
        case CmpOp.EQ:
            return f"({le} /\\ {ge})"  # min(c-x, x-c) = -|x-c|
        case CmpOp.NE:
            return f"({le} \\/ {ge})"  # max(c-x, x-c) = |x-c|
    raise AssertionError(op)


def _banquo_window(op: str, arg: str, lo: int, hi: int | None) -> str:
    if hi is None:
        if lo == 0:
            return f"({op} {arg})"
        raise Unsupported(f"banquo has no half-open window [{lo},∞)")
    return f"({op}{{{lo},{hi}}} {arg})"


def banquo_text(formula: Formula) -> str:
    """``formula`` in banquo's STL syntax (see the module docstring for the rewrites)."""
    match formula:
        case BoolConst():
            raise Unsupported("banquo's parser has no Boolean constants")
        case Compare():
            return _banquo_atom(formula)
        case Prop(name=name):
            return _banquo_pred(name, -1.0, 0.0)  # -a <= 0: robustness a, as ours
        case Iff() | Xor():
            raise Unsupported("banquo has no ⇔/⊕")
        case Not(arg=g):
            return f"(! {banquo_text(g)})"
        case And(args=gs):
            return "(" + " /\\ ".join(banquo_text(g) for g in gs) + ")"
        case Or(args=gs):
            return "(" + " \\/ ".join(banquo_text(g) for g in gs) + ")"
        case Implies(left=a, right=b):
            return f"({banquo_text(a)} -> {banquo_text(b)})"
        case Always(arg=g, interval=iv):
            return _banquo_window("G", banquo_text(g), iv.lo, iv.hi)
        case Eventually(arg=g, interval=iv):
            return _banquo_window("F", banquo_text(g), iv.lo, iv.hi)
        case Next():
            # banquo's X is -inf at the last step, ours +inf (as RTAMT's).
            raise Unsupported("banquo's next differs from ours at the trace end")
        case Until(left=a, right=b, interval=iv):
            phi, psi = banquo_text(a), banquo_text(b)
            # banquo's U is inclusive: max_t' min(ψ(t'), φ on [t, t']); (φ ∨ ψ) U ψ is ours.
            out = f"(({phi} \\/ {psi}) U {psi})"
            lo, hi = iv.lo, iv.hi
            if hi is not None:
                out = f"({_banquo_window('F', psi, 0, hi - lo)} /\\ {out})"
            if lo > 0:
                out = f"({_banquo_window('G', phi, 0, lo - 1)} /\\ {_banquo_window('F', out, lo, lo)})"
            return out
    raise TypeError(f"not a formula: {formula!r}")


def banquo_formula(formula: Formula) -> Any:
    """A banquo formula for ``formula``, parsed from :func:`banquo_text`."""
    from banquo import stl

    return stl.parse(banquo_text(formula))


def _banquo_prepare(formula: Formula, names: list[str]) -> Any:
    return banquo_formula(formula)


def _banquo_eval(formula: Any, row: Row) -> float:
    import banquo

    names = list(row)
    states = zip(*(values.tolist() for values in row.values()), strict=True)
    trace = banquo.Trace({float(t): dict(zip(names, state, strict=True)) for t, state in enumerate(states)})
    value = banquo.evaluate(formula, trace)
    if isinstance(value, float | int):
        return float(value)
    # banquo returns its own Top/Bottom objects for empty windows.
    return math.inf if value > 0.0 else -math.inf


# --------------------------------------------------------------------------- registry


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "?"


def _peers() -> list[Peer]:
    return [
        Peer("RTAMT", _version("rtamt"), rtamt_spec, _rtamt_eval, "discrete-time offline, pure Python"),
        Peer("Argus", _version("argus-temporal-logic"), _argus_prepare, _argus_eval, "Rust, zero-order hold"),
        Peer("banquo", _version("pybanquo"), _banquo_prepare, _banquo_eval, "Rust; parsed STL text"),
    ]


PEERS: list[Peer] = _peers()


def needed_signals(formula: Formula) -> list[str]:
    """The formula's signals in a fixed order."""
    return sorted(signals(formula))
