"""Boolean and quantitative (robustness) semantics of STL over discrete-time traces, batched.

A trace maps signal names to values at steps ``0..T-1``. A *batch* holds N traces of one length
as arrays of shape (N, T) (a 1-D array is one trace). Formulas are evaluated at step 0 unless
``t`` says otherwise.

Robustness follows Section III-A of the SafeNet paper, with these discrete-time conventions
(they agree exactly with RTAMT's discrete-time offline monitor):

- ``a < b`` and ``a <= b`` give ``b - a``; ``a > b`` and ``a >= b`` give ``a - b``;
  ``a == b`` gives ``-|a - b|`` and ``a != b`` gives ``|a - b|``, for any terms ``a``, ``b``
  (signals, constants, ``+ - *`` by a constant, ``abs``), computed in the written order of
  operations, as RTAMT does, so that the floating-point results agree bit for bit.
- A bare signal ``a`` used as a formula (a proposition) holds where ``a > 0``; its robustness is
  ``a``'s value, as RTAMT reads a variable in formula position.
- ``¬`` negates, ``∧``/``∨`` take min/max, ``a ⇒ b`` is ``¬a ∨ b``.
- ``a ⇔ b`` holds where both or neither hold, ``a ⊕ b`` where exactly one does; their robustness
  is RTAMT's: ``-|ρa - ρb|`` and ``|ρa - ρb|`` (0 where both are the same infinity, where RTAMT's
  ``∞ - ∞`` gives NaN).
- ``G[a,b]``/``F[a,b]`` take min/max over steps ``t+a .. t+b`` cut at the trace end; an empty
  window makes ``G`` true (``+∞``) and ``F`` false (``-∞``). Unbounded means to the end.
- ``φ U[a,b] ψ`` at t: max over t' in ``[t+a, t+b]`` of ``min(ψ(t'), φ at every step of
  [t, t'))`` — φ need not hold at t' itself; an empty window gives ``-∞``.
- ``X φ`` at t is φ at t+1, and vacuously true (``+∞``) at the last step, as in RTAMT; write
  ``F[1,1] φ`` for a next that fails at the end.

**Verdict and robustness.** The verdict (satisfied or not) always comes from the Boolean
semantics. Robustness ranks trajectories: for formulas without ``⇔``/``⊕``, where it is non-zero
its sign agrees with the verdict (> 0 satisfied, < 0 violated). RTAMT's ``⇔``/``⊕`` robustness
measures how far apart the two sides are, not on which side of the boundary they lie, so it does
not have that property (``(x > 0) ⇔ (y > 0)`` with x = 1, y = 3 holds, at robustness -2). And 0
can go either way — ``x == c`` has robustness 0 exactly when
it holds and ``x != c`` exactly when it is violated, as do strict comparisons on the boundary.
Never derive the verdict from ``robustness >= 0`` on integer-valued signals.

Every operator is O(N·T) in numpy (see :mod:`safenet_core.stl.windows`). A formula is compiled
once into a flat program with shared subformulas evaluated once; evaluation at one step computes
each subformula only at the steps its parents read (a top-level ``G[0,39]`` becomes one reduction),
reuses the buffers of dead intermediates, and walks large batches in cache-sized slices of traces.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np

from safenet_core.errors import TraceError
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
from safenet_core.stl.windows import Array, shift, until_at, until_unbounded, window_reduce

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
    """N traces of equal length T, validated: one C-contiguous float64 array of shape (N, T)
    per signal."""

    signals: Mapping[str, Array]
    n: int
    length: int


@dataclass(frozen=True, slots=True)
class _Frame:
    """Traces as the kernels want them: time-major (T, n) arrays, so that every numpy call
    works on whole rows of n values."""

    signals: Mapping[str, Array]
    n: int
    length: int


def as_batch(trace: Mapping[str, Any], needed: frozenset[str] | set[str] | None = None) -> Batch:
    """Validate a trace or batch of traces and convert it to a :class:`Batch`.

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
        # The sum is NaN whenever an element is (one pass, no temporary); then find which.
        if np.isnan(a.sum()) and np.isnan(a).any():
            idx = tuple(int(i) for i in np.argwhere(np.isnan(a))[0])
            raise TraceError(f"signal {name!r} is NaN at {'step ' + str(idx[1]) if a.shape[0] == 1 else idx}")
        if shape is None:
            shape, first = a.shape, name
        elif a.shape != shape:
            raise TraceError(
                f"signal {name!r} has shape {_shape(a.shape)} but {first!r} has {_shape(shape)}; "
                "all signals need the same number of traces and steps"
            )
        out[name] = np.ascontiguousarray(a)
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
    # Per instruction: the slots whose last reader it is (their buffers can be reused after it).
    frees: tuple[tuple[int, ...], ...]


@lru_cache(maxsize=4096)
def _compile(formula: Formula) -> _Program:
    """Flatten a formula into instructions in dependency order; equal subtrees share a slot."""
    slots: dict[Any, int] = {}
    instrs: list[_Instr] = []

    def emit(node: Any) -> int:
        if node in slots:
            return slots[node]
        match node:
            case Compare():
                args: tuple[int, ...] = ()
                op = "compare"
            case Prop():
                args, op = (), "prop"
            case BoolConst():
                args, op = (), "const"
            case Not(arg=g) | Always(arg=g) | Eventually(arg=g) | Next(arg=g):
                args, op = (emit(g),), type(node).__name__.lower()
            case And(args=gs) | Or(args=gs):
                args, op = tuple(emit(g) for g in gs), type(node).__name__.lower()
            case (
                Implies(left=a, right=b)
                | Iff(left=a, right=b)
                | Xor(left=a, right=b)
                | Until(left=a, right=b)
            ):
                args, op = (emit(a), emit(b)), type(node).__name__.lower()
            case _:
                raise TypeError(f"not a formula: {node!r}")
        slots[node] = len(instrs)
        instrs.append(_Instr(op, args, node))
        return slots[node]

    emit(formula)
    last_use = {slot: i for i, ins in enumerate(instrs) for slot in ins.args}
    frees = tuple(tuple(sorted({s for s in ins.args if last_use[s] == i})) for i, ins in enumerate(instrs))
    return _Program(tuple(instrs), signals(formula), slots, frees)


# --------------------------------------------------------------------------- evaluation

# A slot's value: rows for steps lo..lo+len-1 of a time-major (steps, N) array.
_Reg = tuple[Array, int]


def _needed(program: _Program, length: int, at: int | None, every: bool) -> list[tuple[int, int]]:
    """The steps at which each slot's value is needed, as ``(lo, hi)``; ``lo > hi`` if none.

    Evaluating at one step only needs the root there; a ``G[a,b]`` needs its body on
    ``[lo+a, hi+b]`` and so on down. Operators whose whole range is one step then reduce over
    their window instead of sliding it, and the other subformulas skip steps nobody reads.
    """
    last = length - 1
    if every:
        return [(0, last)] * len(program.instrs)
    need = [(length, -1)] * len(program.instrs)
    need[-1] = (0, last) if at is None else (at, at)

    def want(slot: int, lo: int, hi: int) -> None:
        lo, hi = max(lo, 0), min(hi, last)
        if lo <= hi:
            old = need[slot]
            need[slot] = (min(old[0], lo), max(old[1], hi))

    for i in range(len(program.instrs) - 1, -1, -1):
        lo, hi = need[i]
        if lo > hi:
            continue
        ins = program.instrs[i]
        match ins.op:
            case "not" | "and" | "or" | "implies" | "iff" | "xor":
                for a in ins.args:
                    want(a, lo, hi)
            case "always" | "eventually":
                iv = ins.node.interval
                want(ins.args[0], lo + iv.lo, last if iv.hi is None else hi + iv.hi)
            case "next":
                want(ins.args[0], lo + 1, hi + 1)
            case "until":
                iv = ins.node.interval
                if lo == hi and iv.hi is not None:
                    want(ins.args[0], lo, lo + iv.hi - 1)
                    want(ins.args[1], lo + iv.lo, lo + iv.hi)
                elif lo == hi:
                    want(ins.args[0], lo, last)
                    want(ins.args[1], lo + iv.lo, last)
                else:
                    want(ins.args[0], lo, last)
                    want(ins.args[1], lo, last)
    return need


def _rows(reg: _Reg | None, lo: int, hi: int) -> Array:
    """Rows for steps lo..hi of a slot's value (which must cover them)."""
    assert reg is not None
    arr, base = reg
    return arr[lo - base : hi - base + 1]


def _term(t: Term, batch: _Frame, lo: int, hi: int) -> Array | float:
    """A term's value over steps lo..hi: rows of a signal (a view, never written), a new array,
    or a float when the term reads no signal. One numpy operation per node: O(N·T) each."""
    match t:
        case Var(name=name):
            return batch.signals[name][lo : hi + 1]
        case Const(value=v):
            return v
        case Neg(arg=a):
            return -_term(a, batch, lo, hi)
        case Abs(arg=a):
            inner = _term(a, batch, lo, hi)
            return abs(inner) if isinstance(inner, float) else np.abs(inner)
        case Add(left=a, right=b):
            return _term(a, batch, lo, hi) + _term(b, batch, lo, hi)
        case Sub(left=a, right=b):
            return _term(a, batch, lo, hi) - _term(b, batch, lo, hi)
        case Mul(left=a, right=b):
            return _term(a, batch, lo, hi) * _term(b, batch, lo, hi)
    raise TypeError(f"not a term: {t!r}")


_BOOL_CMP = {
    CmpOp.LT: np.less,
    CmpOp.LE: np.less_equal,
    CmpOp.GT: np.greater,
    CmpOp.GE: np.greater_equal,
    CmpOp.EQ: np.equal,
    CmpOp.NE: np.not_equal,
}


def _atom(node: Compare, batch: _Frame, boolean: bool, lo: int, hi: int, out: Array) -> tuple[Array, bool]:
    """The atom over steps lo..hi, written into ``out`` when it reads a signal.

    Returns the value and whether it is ``out`` (constant-only atoms are a broadcast scalar).
    """
    left, right = _term(node.left, batch, lo, hi), _term(node.right, batch, lo, hi)
    if not isinstance(left, np.ndarray) and not isinstance(right, np.ndarray):
        value = _atom_scalar(node.op, float(left), float(right), boolean)
        return np.broadcast_to(np.array(value), out.shape), False
    op = node.op
    if boolean:
        _BOOL_CMP[op](left, right, out=out)
        return out, True
    match op:
        case CmpOp.LT | CmpOp.LE:
            np.subtract(right, left, out=out)
        case CmpOp.GT | CmpOp.GE:
            np.subtract(left, right, out=out)
        case CmpOp.EQ:
            np.subtract(left, right, out=out)
            np.abs(out, out=out)
            np.subtract(0.0, out, out=out)  # -|l - r|, and +0.0 (not -0.0) where equal
        case CmpOp.NE:
            np.subtract(left, right, out=out)
            np.abs(out, out=out)
    return out, True


def _atom_scalar(op: CmpOp, left: float, right: float, boolean: bool) -> bool | float:
    if boolean:
        return bool(_BOOL_CMP[op](left, right))
    match op:
        case CmpOp.LT | CmpOp.LE:
            return right - left
        case CmpOp.GT | CmpOp.GE:
            return left - right
        case CmpOp.EQ:
            return 0.0 - abs(left - right)
        case CmpOp.NE:
            return abs(left - right)


def _run(
    program: _Program,
    batch: _Frame,
    boolean: bool,
    at: int | None = None,
    *,
    every: bool = False,
    keep: Sequence[int] = (),
) -> list[_Reg | None]:
    """Evaluate every instruction over the steps where it is needed.

    Args:
        program: The compiled formula.
        batch: The traces.
        boolean: Boolean semantics instead of robustness.
        at: The one step the root is needed at; ``None`` for all steps.
        every: Compute every slot at every step (for explanations), needed or not.
        keep: Slots whose buffers must survive to the end (the caller reads them).
    """
    top: Any = True if boolean else math.inf
    bottom: Any = False if boolean else -math.inf
    dtype = np.bool_ if boolean else np.float64
    n, length = batch.n, batch.length
    need = _needed(program, length, at, every)
    regs: list[_Reg | None] = []
    # Buffers of slots nobody reads any more, by row count, reused to spare fresh allocations
    # (page faults on fresh (T, N) arrays cost more than the arithmetic). Kept off in `every` mode,
    # where all slots are returned.
    pool: dict[int, list[Array]] = {}
    owned = [False] * len(program.instrs)
    kept = frozenset(keep)

    def take(rows: int) -> Array:
        free = pool.get(rows)
        return free.pop() if free else np.empty((rows, n), dtype=dtype)

    for i, (ins, (lo, hi)) in enumerate(zip(program.instrs, need, strict=True)):
        if lo > hi:
            regs.append(None)
            continue
        a = ins.args
        rows = hi - lo + 1
        mine = True
        match ins.op:
            case "compare":
                r, mine = _atom(ins.node, batch, boolean, lo, hi, take(rows))
            case "prop":
                r = take(rows)
                values = batch.signals[ins.node.name][lo : hi + 1]
                if boolean:
                    np.greater(values, 0.0, out=r)
                else:
                    np.copyto(r, values)
            case "const":
                r = np.broadcast_to(np.array(top if ins.node.value else bottom, dtype=dtype), (rows, n))
                mine = False
            case "not":
                r = _negate(_rows(regs[a[0]], lo, hi), take(rows), boolean)
            case "and" | "or":
                ufunc = np.minimum if ins.op == "and" else np.maximum
                r = take(rows)
                ufunc(_rows(regs[a[0]], lo, hi), _rows(regs[a[1]], lo, hi), out=r)
                for k in a[2:]:
                    ufunc(r, _rows(regs[k], lo, hi), out=r)
            case "implies":
                r = _negate(_rows(regs[a[0]], lo, hi), take(rows), boolean)
                np.maximum(r, _rows(regs[a[1]], lo, hi), out=r)
            case "iff" | "xor":
                r = _distance(_rows(regs[a[0]], lo, hi), _rows(regs[a[1]], lo, hi), take(rows))
                if boolean:
                    # _distance of Booleans is "they differ"; iff is its negation.
                    if ins.op == "iff":
                        np.logical_not(r, out=r)
                elif ins.op == "iff":
                    np.negative(r, out=r)
            case "always" | "eventually":
                r = _window(ins.node, regs[a[0]], lo, hi, length, n, top, bottom, dtype)
            case "next":
                r = np.full((rows, n), top, dtype=dtype)
                if lo + 1 <= length - 1:
                    src = _rows(regs[a[0]], lo + 1, min(hi + 1, length - 1))
                    r[: src.shape[0]] = src
            case "until":
                r = _until(ins.node, regs[a[0]], regs[a[1]], lo, hi, length, n, top, bottom, dtype)
            case _:  # pragma: no cover - _compile emits only the ops above
                raise AssertionError(ins.op)
        regs.append((r, lo))
        owned[i] = mine
        if not every:
            for s in program.frees[i]:
                reg = regs[s]
                if owned[s] and s not in kept and reg is not None and reg[0].flags.c_contiguous:
                    pool.setdefault(reg[0].shape[0], []).append(reg[0])
                    owned[s] = False
    return regs


def _distance(a: Array, b: Array, out: Array) -> Array:
    """``|a - b|`` for robustness (0 where both are the same infinity), ``a != b`` for Booleans."""
    if out.dtype == np.bool_:
        return np.not_equal(a, b, out=out)
    with np.errstate(invalid="ignore"):  # inf - inf: NaN, replaced below
        np.subtract(a, b, out=out)
    np.abs(out, out=out)
    return np.nan_to_num(out, copy=False, nan=0.0, posinf=np.inf, neginf=-np.inf)


def _negate(x: Array, out: Array, boolean: bool) -> Array:
    return np.logical_not(x, out=out) if boolean else np.negative(x, out=out)


def _window(
    node: Always | Eventually,
    child: _Reg | None,
    lo: int,
    hi: int,
    length: int,
    n: int,
    top: Any,
    bottom: Any,
    dtype: Any,
) -> Array:
    iv = node.interval
    use_max = isinstance(node, Eventually)
    identity = bottom if use_max else top
    first = lo + iv.lo
    if first > length - 1:
        return np.full((hi - lo + 1, n), identity, dtype=dtype)
    if lo == hi:
        # One step: a plain reduction over the window.
        end = length - 1 if iv.hi is None else min(lo + iv.hi, length - 1)
        seg = _rows(child, first, end)
        if seg.shape[0] > 64 and seg.shape[1] < 32:
            # numpy reduces along axis 0 row by row: with narrow rows, transposing first is 4x faster.
            seg = np.ascontiguousarray(seg.T).T
        return (seg.max(axis=0) if use_max else seg.min(axis=0))[None]
    end = length - 1 if iv.hi is None else min(hi + iv.hi, length - 1)
    x = _rows(child, first, end)
    width = None if iv.hi is None else iv.hi - iv.lo
    return window_reduce(x, 0, width, use_max=use_max, identity=identity, length=hi - lo + 1)


def _until(
    node: Until,
    phi_reg: _Reg | None,
    psi_reg: _Reg | None,
    lo: int,
    hi: int,
    length: int,
    n: int,
    top: Any,
    bottom: Any,
    dtype: Any,
) -> Array:
    """``φ U[a,b] ψ`` over steps lo..hi.

    At one step: running minima of φ (:func:`until_at`). Over a range, from three O(N·T) pieces
    (exact in both semantics, checked by tests): ``φ U[0,c] ψ = F[0,c] ψ ∧ φ U ψ`` and
    ``φ U[a,b] ψ (t) = G[0,a-1] φ (t) ∧ (φ U[0,b-a] ψ)(t+a)``.
    """
    a, b = node.interval.lo, node.interval.hi
    last = length - 1
    if lo == hi:
        if lo + a > last:
            return np.full((1, n), bottom, dtype=dtype)
        end = last if b is None else min(lo + b, last)
        psi = _rows(psi_reg, lo + a, end)
        # φ is needed on [lo, end-1]; pad ψ's rows before lo+a so indices line up with φ's.
        phi = _rows(phi_reg, lo, end - 1) if end > lo else np.empty((0, n), dtype=dtype)
        full_psi = np.full((end - lo + 1, n), bottom, dtype=dtype)
        full_psi[a:] = psi
        return until_at(phi, full_psi, a, end - lo, top=top, bottom=bottom)[None]
    phi = np.ascontiguousarray(_rows(phi_reg, lo, last))
    psi = np.ascontiguousarray(_rows(psi_reg, lo, last))
    r = until_unbounded(phi, psi)
    if b is not None:
        np.minimum(r, window_reduce(psi, 0, b - a, use_max=True, identity=bottom), out=r)
    if a > 0:
        r = np.minimum(window_reduce(phi, 0, a - 1, use_max=False, identity=top), shift(r, a, bottom))
    return r[: hi - lo + 1]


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
        """Every subformula's signal at every step, shape (N, T), in :meth:`slot` order.

        The last entry is the formula's own signal.
        """
        b = self.batch(trace)
        out = []
        for reg in _run(self._program, _frame(b, 0, b.n), boolean, every=True):
            assert reg is not None and reg[1] == 0
            out.append(reg[0].T)
        return out

    def values_at(
        self, trace: Mapping[str, Any] | Batch, slots: Sequence[int], *, t: int = 0, boolean: bool
    ) -> Array:
        """Several subformulas at step ``t`` in one pass: shape (len(slots), N).

        Each slot must be needed at ``t`` when the whole formula is evaluated there (the root,
        and the operands of Boolean operators above any temporal one, qualify).
        """
        return _at(self._program, self.batch(trace), t, boolean=boolean, slots=slots)

    def robustness(self, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
        """Robustness of each trace at step ``t``, shape (N,)."""
        return _at(self._program, self.batch(trace), t, boolean=False)

    def satisfied(self, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
        """Boolean verdict of each trace at step ``t``, shape (N,)."""
        return _at(self._program, self.batch(trace), t, boolean=True)


def _prepare(formula: Formula, trace: Mapping[str, Any] | Batch) -> tuple[_Program, Batch]:
    program = _compile(formula)
    batch = trace if isinstance(trace, Batch) else as_batch(trace, program.signals)
    return program, batch


def _signal(program: _Program, batch: Batch, boolean: bool) -> Array:
    reg = _run(program, _frame(batch, 0, batch.n), boolean)[-1]
    assert reg is not None
    return np.ascontiguousarray(reg[0].T, dtype=np.bool_ if boolean else np.float64)


def robustness_signal(formula: Formula, trace: Mapping[str, Any] | Batch) -> Array:
    """Robustness at every step: float64 array of shape (N, T)."""
    return _signal(*_prepare(formula, trace), boolean=False)


def satisfaction_signal(formula: Formula, trace: Mapping[str, Any] | Batch) -> Array:
    """Boolean satisfaction at every step: bool array of shape (N, T)."""
    return _signal(*_prepare(formula, trace), boolean=True)


# Large batches are evaluated a slice of traces at a time so that each intermediate
# (steps × traces) array stays within the CPU cache (about this many values), with a floor on
# the slice width so that rows stay long enough for numpy to be efficient.
_CHUNK_VALUES = 1 << 15
_MIN_CHUNK_TRACES = 8


def _frame(batch: Batch, start: int, stop: int) -> _Frame:
    """Traces start..stop-1, transposed to time-major (a slice fits in cache, so this is cheap)."""
    signals = {k: np.ascontiguousarray(v[start:stop].T) for k, v in batch.signals.items()}
    return _Frame(signals, stop - start, batch.length)


def _frames(batch: Batch) -> list[tuple[int, _Frame]]:
    width = max(1, min(batch.n, max(_MIN_CHUNK_TRACES, _CHUNK_VALUES // batch.length)))
    return [(c, _frame(batch, c, min(c + width, batch.n))) for c in range(0, batch.n, width)]


def _at(
    program: _Program, batch: Batch, t: int, *, boolean: bool, slots: Sequence[int] | None = None
) -> Array:
    """The root (or the given slots, shape (len(slots), N)) at step t."""
    if not 0 <= t < batch.length:
        raise TraceError(f"step t={t} is outside the trace (steps 0..{batch.length - 1})")
    wanted = [len(program.instrs) - 1] if slots is None else list(slots)
    out: Array = np.empty((len(wanted), batch.n), dtype=np.bool_ if boolean else np.float64)
    for c, part in _frames(batch):
        regs = _run(program, part, boolean, at=t, keep=wanted)
        for j, s in enumerate(wanted):
            reg = regs[s]
            if reg is None or not reg[1] <= t < reg[1] + reg[0].shape[0]:
                raise ValueError(f"slot {s} is not evaluated at step {t}")
            out[j, c : c + part.n] = reg[0][t - reg[1]]
    return out[0] if slots is None else out


def robustness(formula: Formula, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
    """Robustness of each trace at step ``t``: float64 array of shape (N,).

    Args:
        formula: The formula.
        trace: Signal name to values, each (T,) for one trace or (N, T) for a batch.
        t: The step to evaluate at.
    """
    return _at(*_prepare(formula, trace), t, boolean=False)


def satisfied(formula: Formula, trace: Mapping[str, Any] | Batch, *, t: int = 0) -> Array:
    """Boolean verdict of each trace at step ``t``: bool array of shape (N,)."""
    return _at(*_prepare(formula, trace), t, boolean=True)


def evaluate(formula: Formula, trace: Mapping[str, Any], *, t: int = 0) -> Verdict:
    """Check one trace: its verdict and robustness at step ``t``.

    Raises:
        TraceError: If the trace is a batch of several traces, or invalid (see :func:`as_batch`).
    """
    program, batch = _prepare(formula, trace)
    if batch.n != 1:
        raise TraceError(f"evaluate() checks one trace, got {batch.n}; use robustness()/satisfied()")
    sat = bool(_at(program, batch, t, boolean=True)[0])
    rob = float(_at(program, batch, t, boolean=False)[0]) + 0.0  # no -0.0
    return Verdict(sat, rob)
