"""Boolean and quantitative (robustness) semantics of STL over discrete-time traces, batched.

A trace maps signal names to values at steps ``0..T-1``. A *batch* holds N traces of one length
as arrays of shape (N, T) (a 1-D array is one trace). Formulas are evaluated at step 0 unless
``t`` says otherwise.

Robustness follows Section III-A of the SafeNet paper, with these discrete-time conventions
(they agree exactly with RTAMT's discrete-time offline monitor):

- ``x < c`` and ``x <= c`` give ``c - x``; ``x > c`` and ``x >= c`` give ``x - c``;
  ``x == c`` gives ``-|x - c|`` and ``x != c`` gives ``|x - c|``.
- ``¬`` negates, ``∧``/``∨`` take min/max, ``a ⇒ b`` is ``¬a ∨ b``.
- ``G[a,b]``/``F[a,b]`` take min/max over steps ``t+a .. t+b`` cut at the trace end; an empty
  window makes ``G`` true (``+∞``) and ``F`` false (``-∞``). Unbounded means to the end.
- ``φ U[a,b] ψ`` at t: max over t' in ``[t+a, t+b]`` of ``min(ψ(t'), φ at every step of
  [t, t'))`` — φ need not hold at t' itself; an empty window gives ``-∞``.
- ``X φ`` at t is φ at t+1, and vacuously true (``+∞``) at the last step, as in RTAMT; write
  ``F[1,1] φ`` for a next that fails at the end.

**Verdict and robustness.** The verdict (satisfied or not) always comes from the Boolean
semantics. Robustness ranks trajectories: where it is non-zero its sign agrees with the verdict
(> 0 satisfied, < 0 violated), but 0 can go either way — ``x == c`` has robustness 0 exactly when
it holds and ``x != c`` exactly when it is violated, as do strict comparisons on the boundary.
Never derive the verdict from ``robustness >= 0`` on integer-valued signals.

Every operator is O(N·T) in numpy (see :mod:`safenet_core.stl.windows`); a formula is compiled
once into a flat program with shared subformulas evaluated once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np

from safenet_core.errors import TraceError
from safenet_core.stl.formula import (
    Always,
    And,
    BoolConst,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Implies,
    Next,
    Not,
    Or,
    Until,
    Var,
    signals,
)
from safenet_core.stl.windows import Array, shift, until_unbounded, window_reduce

__all__ = [
    "Batch",
    "Monitor",
    "Semantics",
    "Verdict",
    "as_batch",
    "evaluate",
    "robustness",
    "robustness_signal",
    "satisfaction_signal",
    "satisfied",
]

Semantics = Literal["robustness", "boolean"]


@dataclass(frozen=True, slots=True)
class Verdict:
    """The result of checking one trace: the Boolean verdict and the robustness."""

    satisfied: bool
    robustness: float


# --------------------------------------------------------------------------- traces


@dataclass(frozen=True, slots=True)
class Batch:
    """N traces of equal length T, one float64 array of shape (N, T) per signal."""

    signals: Mapping[str, Array]
    n: int
    length: int


def as_batch(trace: Mapping[str, Any], needed: frozenset[str] | set[str] | None = None) -> Batch:
    """Validate a trace or batch of traces and convert it to float64 arrays of shape (N, T).

    Args:
        trace: Signal name to values: a sequence (one trace) or a 2-D array (N traces).
        needed: Signals that must be present; others may be present and are ignored.

    Raises:
        TraceError: Naming the signal that is missing, not numeric, NaN, or of another shape.
    """
    if not isinstance(trace, Mapping):
        raise TraceError(f"a trace maps signal names to values, got {type(trace).__name__}")
    names = sorted(needed) if needed is not None else sorted(trace)
    missing = [s for s in names if s not in trace]
    if missing:
        have = ", ".join(sorted(map(str, trace))) or "none"
        raise TraceError(f"the trace has no signal {', '.join(map(repr, missing))} (it has: {have})")
    out: dict[str, Array] = {}
    shape: tuple[int, ...] | None = None
    first = ""
    for name in names:
        raw = trace[name]
        try:
            a = np.asarray(raw, dtype=np.float64)
        except (TypeError, ValueError):
            raise TraceError(f"signal {name!r} has non-numeric or ragged values") from None
        if a.ndim == 1:
            a = a[None, :]
        if a.ndim != 2:
            raise TraceError(f"signal {name!r} must be 1-D (one trace) or 2-D (N traces), got {a.ndim}-D")
        if np.isnan(a).any():
            idx = tuple(int(i) for i in np.argwhere(np.isnan(a))[0])
            raise TraceError(f"signal {name!r} is NaN at {'step ' + str(idx[1]) if a.shape[0] == 1 else idx}")
        if shape is None:
            shape, first = a.shape, name
        elif a.shape != shape:
            raise TraceError(
                f"signal {name!r} has shape {_shape(a.shape)} but {first!r} has {_shape(shape)}; "
                "all signals need the same number of traces and steps"
            )
        out[name] = a
    if shape is None:
        # A formula without signals: a single trace of one step.
        shape = (1, 1)
    if shape[1] == 0:
        raise TraceError("traces must have at least one step")
    return Batch(out, shape[0], shape[1])


def _shape(s: tuple[int, ...]) -> str:
    return f"{s[1]} steps" if s[0] == 1 else f"{s[0]} traces × {s[1]} steps"


# --------------------------------------------------------------------------- compilation


@dataclass(frozen=True, slots=True)
class _Instr:
    op: str
    args: tuple[int, ...]
    node: Any  # the formula node (or term) this instruction computes


@dataclass(frozen=True, slots=True)
class _Program:
    instrs: tuple[_Instr, ...]
    signals: frozenset[str]
    slots: Mapping[Any, int]


@lru_cache(maxsize=4096)
def _compile(formula: Formula) -> _Program:
    """Flatten a formula into instructions in dependency order; equal subtrees share a slot."""
    slots: dict[Any, int] = {}
    instrs: list[_Instr] = []

    def emit(node: Any) -> int:
        if node in slots:
            return slots[node]
        match node:
            case Compare(left=a, right=b):
                args: tuple[int, ...] = ()
                op = "compare"
            case BoolConst():
                args, op = (), "const"
            case Not(arg=g) | Always(arg=g) | Eventually(arg=g) | Next(arg=g):
                args, op = (emit(g),), type(node).__name__.lower()
            case And(args=gs) | Or(args=gs):
                args, op = tuple(emit(g) for g in gs), type(node).__name__.lower()
            case Implies(left=a, right=b) | Until(left=a, right=b):
                args, op = (emit(a), emit(b)), type(node).__name__.lower()
            case _:
                raise TypeError(f"not a formula: {node!r}")
        slots[node] = len(instrs)
        instrs.append(_Instr(op, args, node))
        return slots[node]

    emit(formula)
    return _Program(tuple(instrs), signals(formula), slots)


# --------------------------------------------------------------------------- evaluation


def _term(t: Var | Const, batch: Batch) -> Array | float:
    return batch.signals[t.name] if isinstance(t, Var) else t.value


def _atom(node: Compare, batch: Batch, boolean: bool) -> Array:
    left, right = _term(node.left, batch), _term(node.right, batch)
    shape = (batch.n, batch.length)
    op = node.op
    if boolean:
        match op:
            case CmpOp.LT:
                r = np.less(left, right)
            case CmpOp.LE:
                r = np.less_equal(left, right)
            case CmpOp.GT:
                r = np.greater(left, right)
            case CmpOp.GE:
                r = np.greater_equal(left, right)
            case CmpOp.EQ:
                r = np.equal(left, right)
            case CmpOp.NE:
                r = np.not_equal(left, right)
        return r if r.shape == shape else np.broadcast_to(r, shape)
    match op:
        case CmpOp.LT | CmpOp.LE:
            r = np.subtract(right, left)
        case CmpOp.GT | CmpOp.GE:
            r = np.subtract(left, right)
        case CmpOp.EQ:
            r = np.subtract(left, right)
            r = np.negative(np.abs(r, out=r) if isinstance(r, np.ndarray) else abs(r))
        case CmpOp.NE:
            r = np.abs(np.subtract(left, right))
    r = np.asarray(r, dtype=np.float64)
    return r if r.shape == shape else np.broadcast_to(r, shape)


def _run(program: _Program, batch: Batch, boolean: bool) -> Array:
    """Evaluate every instruction over all steps; returns the root's (N, T) array."""
    return _run_all(program, batch, boolean)[-1]


def _run_all(program: _Program, batch: Batch, boolean: bool) -> list[Array]:
    """Evaluate every instruction over all steps; returns every slot's (N, T) array."""
    top: Any = True if boolean else math.inf
    bottom: Any = False if boolean else -math.inf
    dtype = np.bool_ if boolean else np.float64
    shape = (batch.n, batch.length)
    regs: list[Array] = []
    for ins in program.instrs:
        a = ins.args
        match ins.op:
            case "compare":
                r = _atom(ins.node, batch, boolean)
            case "const":
                r = np.broadcast_to(np.array(top if ins.node.value else bottom, dtype=dtype), shape)
            case "not":
                r = np.logical_not(regs[a[0]]) if boolean else np.negative(regs[a[0]])
            case "and" | "or":
                ufunc = np.minimum if ins.op == "and" else np.maximum
                r = ufunc(regs[a[0]], regs[a[1]])
                for k in a[2:]:
                    ufunc(r, regs[k], out=r)
            case "implies":
                neg = np.logical_not(regs[a[0]]) if boolean else np.negative(regs[a[0]])
                r = np.maximum(neg, regs[a[1]])
            case "always" | "eventually":
                iv = ins.node.interval
                use_max = ins.op == "eventually"
                r = window_reduce(
                    np.ascontiguousarray(regs[a[0]]),
                    iv.lo,
                    iv.hi,
                    use_max=use_max,
                    identity=bottom if use_max else top,
                )
            case "next":
                r = shift(np.ascontiguousarray(regs[a[0]]), 1, top)
            case "until":
                r = _until(regs[a[0]], regs[a[1]], ins.node, top, bottom)
            case _:  # pragma: no cover - _compile emits only the ops above
                raise AssertionError(ins.op)
        regs.append(r)
    return regs


def _until(phi: Array, psi: Array, node: Until, top: Any, bottom: Any) -> Array:
    """``φ U[a,b] ψ`` from three O(N·T) pieces (exact in both semantics, checked by tests):

    ``φ U[0,c] ψ = F[0,c] ψ ∧ φ U ψ`` and ``φ U[a,b] ψ (t) = G[0,a-1] φ (t) ∧ (φ U[0,b-a] ψ)(t+a)``.
    """
    phi = np.ascontiguousarray(phi)
    psi = np.ascontiguousarray(psi)
    lo, hi = node.interval.lo, node.interval.hi
    r = until_unbounded(phi, psi)
    if hi is not None:
        np.minimum(r, window_reduce(psi, 0, hi - lo, use_max=True, identity=bottom), out=r)
    if lo > 0:
        r = np.minimum(
            window_reduce(phi, 0, lo - 1, use_max=False, identity=top),
            shift(r, lo, bottom),
        )
    return r


class Monitor:
    """A formula compiled once, for evaluating many traces or batches.

    The module-level functions compile (and cache) on every call; a monitor skips even the
    cache lookup, and exposes every subformula's signal for explanations.

    Args:
        formula: The formula to monitor.
    """

    def __init__(self, formula: Formula) -> None:
        self.formula = formula
        self._program = _compile(formula)
        self.signals: frozenset[str] = self._program.signals

    def batch(self, trace: Mapping[str, Any] | Batch) -> Batch:
        """Validate and convert a trace for this formula (see :func:`as_batch`)."""
        return trace if isinstance(trace, Batch) else as_batch(trace, self.signals)

    def slot(self, node: Formula) -> int:
        """Index of a subformula in the lists :meth:`run` returns."""
        try:
            return self._program.slots[node]
        except KeyError:
            raise KeyError(f"{node!r} is not a subformula of the monitored formula") from None

    def run(self, trace: Mapping[str, Any] | Batch, *, boolean: bool) -> list[Array]:
        """Every subformula's (N, T) signal, in :meth:`slot` order; the last is the formula's."""
        return _run_all(self._program, self.batch(trace), boolean)

    def robustness(self, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
        """Robustness of each trace at step ``t``, shape (N,)."""
        b = self.batch(trace)
        return np.array(_at(_run(self._program, b, False), t, b.length), dtype=np.float64)

    def satisfied(self, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
        """Boolean verdict of each trace at step ``t``, shape (N,)."""
        b = self.batch(trace)
        return np.array(_at(_run(self._program, b, True), t, b.length), dtype=np.bool_)


def _prepare(formula: Formula, trace: Mapping[str, Any] | Batch) -> tuple[_Program, Batch]:
    program = _compile(formula)
    batch = trace if isinstance(trace, Batch) else as_batch(trace, program.signals)
    return program, batch


def robustness_signal(formula: Formula, trace: Mapping[str, Any] | Batch) -> Array:
    """Robustness at every step: float64 array of shape (N, T)."""
    program, batch = _prepare(formula, trace)
    return np.asarray(_run(program, batch, boolean=False), dtype=np.float64)


def satisfaction_signal(formula: Formula, trace: Mapping[str, Any] | Batch) -> Array:
    """Boolean satisfaction at every step: bool array of shape (N, T)."""
    program, batch = _prepare(formula, trace)
    return np.asarray(_run(program, batch, boolean=True), dtype=np.bool_)


def _at(x: Array, t: int, length: int) -> Array:
    if not 0 <= t < length:
        raise TraceError(f"step t={t} is outside the trace (steps 0..{length - 1})")
    return x[:, t]


def robustness(formula: Formula, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
    """Robustness of each trace at step ``t``: float64 array of shape (N,).

    Args:
        formula: The formula.
        trace: Signal name to values, each (T,) for one trace or (N, T) for a batch.
        t: The step to evaluate at.
    """
    program, batch = _prepare(formula, trace)
    return np.array(_at(_run(program, batch, boolean=False), t, batch.length), dtype=np.float64)


def satisfied(formula: Formula, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
    """Boolean verdict of each trace at step ``t``: bool array of shape (N,)."""
    program, batch = _prepare(formula, trace)
    return np.array(_at(_run(program, batch, boolean=True), t, batch.length), dtype=np.bool_)


def evaluate(formula: Formula, trace: Mapping[str, Any], *, t: int = 0) -> Verdict:
    """Check one trace: its verdict and robustness at step ``t``.

    Raises:
        TraceError: If the trace is a batch of several traces, or invalid (see :func:`as_batch`).
    """
    program, batch = _prepare(formula, trace)
    if batch.n != 1:
        raise TraceError(f"evaluate() checks one trace, got {batch.n}; use robustness()/satisfied()")
    sat = bool(_at(_run(program, batch, boolean=True), t, batch.length)[0])
    rob = float(_at(_run(program, batch, boolean=False), t, batch.length)[0]) + 0.0  # no -0.0
    return Verdict(sat, rob)
