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
once into a flat program (:mod:`safenet_core.stl.program`, shared with the prefix monitor) with
shared subformulas evaluated once; each :class:`~safenet_core.stl.program.Op` has one kernel here
(``_impl``). Evaluation at one step computes each subformula only at the steps its parents read
(a top-level ``G[0,39]`` becomes one reduction), reuses the buffers of dead intermediates, and
walks large batches in cache-sized slices of traces.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal, assert_never

import numpy as np

from safenet_core.errors import TraceError
from safenet_core.stl.formula import (
    Abs,
    Add,
    CmpOp,
    Const,
    Formula,
    Mul,
    Neg,
    Sub,
    Term,
    Var,
)
from safenet_core.stl.program import Instr, Op, Program, compile_program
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
    "stack_traces",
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
    """N traces, validated: one C-contiguous float64 array of shape (N, T) per signal.

    ``lengths`` (``None``: every trace has T steps) gives each trace's own length when traces of
    different lengths share one batch (:func:`stack_traces`): a shorter trace's row is padded
    past its end, and the evaluators give each trace the numbers it gets alone."""

    signals: Mapping[str, Array]
    n: int
    length: int
    lengths: Array | None = None


@dataclass(frozen=True, slots=True)
class _Frame:
    """Traces as the kernels want them: time-major (T, n) arrays, so that every numpy call
    works on whole rows of n values."""

    signals: Mapping[str, Array]
    n: int
    length: int
    beyond: Array | None = None  # (T, n): True at the steps past each trace's own end


def as_batch(
    trace: Mapping[str, Any],
    needed: frozenset[str] | set[str] | None = None,
    *,
    lengths: Sequence[int] | Array | None = None,
) -> Batch:
    """Validate a trace or batch of traces and convert it to a :class:`Batch`.

    Args:
        trace: Signal name to values: a sequence (one trace) or a 2-D array (N traces).
        needed: Signals that must be present; others may be present and are ignored.
        lengths: Each trace's own number of steps (1..T), when traces of several lengths share
            the batch; the values past a trace's end are never read (any finite padding).

    Raises:
        TraceError: Naming the signal that is missing, not numeric, NaN, or of another shape;
            or lengths that do not fit the batch.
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
    return Batch(out, shape[0], shape[1], None if lengths is None else _lengths(lengths, shape))


def _lengths(lengths: Sequence[int] | Array, shape: tuple[int, ...]) -> Array | None:
    ends = np.asarray(lengths)
    if ends.shape != (shape[0],) or ends.dtype.kind not in "iu":
        raise TraceError(f"`lengths` must be {shape[0]} integers (one per trace), got shape {ends.shape}")
    if ends.size and (ends.min() < 1 or ends.max() > shape[1]):
        bad = int(np.flatnonzero((ends < 1) | (ends > shape[1]))[0])
        raise TraceError(
            f"trace {bad} has length {int(ends[bad])}, outside 1..{shape[1]} (the batch's steps)"
        )
    return None if (ends == shape[1]).all() else ends.astype(np.int64)


def stack_traces(
    traces: Sequence[Mapping[str, Any]], needed: frozenset[str] | set[str] | None = None
) -> Batch:
    """One batch of single traces of any lengths (each signal of a trace as long as the others).

    Every evaluator gives each trace exactly the numbers it gets alone: a temporal operator never
    reads past a trace's own end (its window is cut there, as at the end of a lone trace), so a
    reward machine scores plans of many lengths in one pass instead of one per length.

    Args:
        traces: Signal name to values (a sequence), one mapping per trace.
        needed: Signals that must be present; others are ignored (default: the first trace's).

    Raises:
        TraceError: No traces; or which trace has an empty, ragged, non-numeric or NaN signal,
            or lacks one.
    """
    if not traces:
        raise TraceError("no traces to stack")
    names = sorted(needed) if needed is not None else sorted(traces[0])
    rows: list[dict[str, Array]] = []
    lengths = np.empty(len(traces), dtype=np.int64)
    for i, trace in enumerate(traces):
        try:
            b = as_batch(trace, frozenset(names))
        except TraceError as e:
            raise TraceError(f"trace {i}: {e}") from None
        if b.n != 1:
            raise TraceError(f"trace {i}: stack_traces takes single traces (1-D signals), got {b.n}")
        rows.append(dict(b.signals))
        lengths[i] = b.length
    length = int(lengths.max())
    signals: dict[str, Array] = {}
    for name in names:
        a = np.empty((len(traces), length), dtype=np.float64)
        for i, row in enumerate(rows):
            v = row[name][0]
            a[i, : v.shape[0]] = v
            a[i, v.shape[0] :] = v[-1]  # any finite value: the evaluators never read past the end
        signals[name] = a
    return Batch(signals, len(traces), length, _lengths(lengths, (len(traces), length)))


def _shape(s: tuple[int, ...]) -> str:
    return f"{s[1]} steps" if s[0] == 1 else f"{s[0]} traces × {s[1]} steps"


# --------------------------------------------------------------------------- evaluation

# A slot's value: rows for steps lo..lo+len-1 of a time-major (steps, N) array.
_Reg = tuple[Array, int]


@dataclass(slots=True)
class _Run:
    """One evaluation in progress: what every kernel reads besides its own instruction.

    Attributes:
        frame: The traces (a slice of the batch, time-major).
        boolean: Boolean semantics instead of robustness.
        top: True / ``+∞``, the value of ``true`` and of an empty ``G`` window.
        bottom: False / ``-∞``.
        dtype: ``bool`` or ``float64``.
        regs: The values of the slots computed so far (``None``: needed at no step).
        pool: Buffers of dead slots by row count, reused to spare fresh allocations (page faults
            on fresh (T, N) arrays cost more than the arithmetic).
    """

    frame: _Frame
    boolean: bool
    top: Any
    bottom: Any
    dtype: Any
    regs: list[_Reg | None] = field(default_factory=list)
    pool: dict[int, list[Array]] = field(default_factory=dict)
    n: int = field(init=False)  # frame.n, read by every buffer allocation

    def __post_init__(self) -> None:
        self.n = self.frame.n

    def take(self, rows: int) -> Array:
        """A (rows, n) buffer to write into: a dead slot's, or a new one."""
        free = self.pool.get(rows)
        return free.pop() if free else np.empty((rows, self.n), dtype=self.dtype)

    def rows(self, slot: int, lo: int, hi: int) -> Array:
        """Rows for steps lo..hi of a slot's value (which must cover them)."""
        reg = self.regs[slot]
        assert reg is not None
        return reg[0][lo - reg[1] : hi - reg[1] + 1]

    def full(self, rows: int, value: Any) -> Array:
        """A new (rows, n) array of one value."""
        return np.full((rows, self.n), value, dtype=self.dtype)

    def read(self, slot: int, lo: int, hi: int, fill: Any) -> Array:
        """What a temporal operator reads of a slot for steps lo..hi: its rows, with ``fill``
        (the operator's identity) past each trace's own end in a batch of several lengths."""
        rows = self.rows(slot, lo, hi)
        beyond = self.frame.beyond
        if beyond is None:
            return rows
        return np.where(beyond[lo : hi + 1], fill, rows)


# A kernel computes its instruction over steps lo..hi: the rows, and whether the caller owns them
# (False for a broadcast constant, whose buffer must not be reused).
_Kernel = Callable[[Instr, int, int, _Run], tuple[Array, bool]]
# The steps of its operands an instruction reads to compute steps lo..hi: (slot, lo, hi) each,
# given the last step of the trace.
_Reads = Callable[[Instr, int, int, int], Sequence[tuple[int, int, int]]]


@dataclass(frozen=True, slots=True)
class _Impl:
    """The offline semantics of one :class:`Op`."""

    kernel: _Kernel
    reads: _Reads


@lru_cache(maxsize=1024)
def _needed(program: Program, length: int, at: int | None, every: bool) -> tuple[tuple[int, int], ...]:
    """The steps at which each slot's value is needed, as ``(lo, hi)``; ``lo > hi`` if none.

    Evaluating at one step only needs the root there; a ``G[a,b]`` needs its body on
    ``[lo+a, hi+b]`` and so on down. Operators whose whole range is one step then reduce over
    their window instead of sliding it, and the other subformulas skip steps nobody reads.
    Cached: a checker evaluates one program at one step of traces of one length again and again.
    """
    last = length - 1
    if every:
        return ((0, last),) * len(program.instrs)
    need = [(length, -1)] * len(program.instrs)
    need[program.roots[0]] = (0, last) if at is None else (at, at)
    for i in range(len(program.instrs) - 1, -1, -1):
        lo, hi = need[i]
        ins = program.instrs[i]
        if lo > hi or not ins.args:  # not needed, or a leaf
            continue
        for slot, a, b in _READS[ins.op](ins, lo, hi, last):
            a, b = max(a, 0), min(b, last)
            if a <= b:
                old = need[slot]
                need[slot] = (min(old[0], a), max(old[1], b))
    return tuple(need)


def _reads_nothing(ins: Instr, lo: int, hi: int, last: int) -> Sequence[tuple[int, int, int]]:
    return ()


def _reads_pointwise(ins: Instr, lo: int, hi: int, last: int) -> Sequence[tuple[int, int, int]]:
    return [(a, lo, hi) for a in ins.args]


def _reads_window(ins: Instr, lo: int, hi: int, last: int) -> Sequence[tuple[int, int, int]]:
    iv = ins.interval
    return ((ins.args[0], lo + iv.lo, last if iv.hi is None else hi + iv.hi),)


def _reads_next(ins: Instr, lo: int, hi: int, last: int) -> Sequence[tuple[int, int, int]]:
    return ((ins.args[0], lo + 1, hi + 1),)


def _reads_until(ins: Instr, lo: int, hi: int, last: int) -> Sequence[tuple[int, int, int]]:
    (phi, psi), iv = ins.args, ins.interval
    if lo == hi and iv.hi is not None:
        return ((phi, lo, lo + iv.hi - 1), (psi, lo + iv.lo, lo + iv.hi))
    if lo == hi:
        return ((phi, lo, last), (psi, lo + iv.lo, last))
    return ((phi, lo, last), (psi, lo, last))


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


def _atom(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    """The atom over steps lo..hi, in a buffer of its own when it reads a signal (constant-only
    atoms are a broadcast scalar)."""
    node, frame, boolean = ins.atom, run.frame, run.boolean
    assert node is not None
    out = run.take(hi - lo + 1)
    left, right = _term(node.left, frame, lo, hi), _term(node.right, frame, lo, hi)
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


def _const(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    value = np.array(run.top if ins.value else run.bottom, dtype=run.dtype)
    return np.broadcast_to(value, (hi - lo + 1, run.frame.n)), False


def _not(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    return _negate(run.rows(ins.args[0], lo, hi), run.take(hi - lo + 1), run.boolean), True


def _and(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    args, rows = ins.args, run.rows
    r = run.take(hi - lo + 1)
    np.minimum(rows(args[0], lo, hi), rows(args[1], lo, hi), out=r)
    for k in args[2:]:
        np.minimum(r, rows(k, lo, hi), out=r)
    return r, True


def _or(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    args, rows = ins.args, run.rows
    r = run.take(hi - lo + 1)
    np.maximum(rows(args[0], lo, hi), rows(args[1], lo, hi), out=r)
    for k in args[2:]:
        np.maximum(r, rows(k, lo, hi), out=r)
    return r, True


def _implies(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    a, b = ins.args
    r = _negate(run.rows(a, lo, hi), run.take(hi - lo + 1), run.boolean)
    np.maximum(r, run.rows(b, lo, hi), out=r)
    return r, True


def _xor(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    a, b = ins.args
    # For Booleans _distance is "they differ", which is xor.
    return _distance(run.rows(a, lo, hi), run.rows(b, lo, hi), run.take(hi - lo + 1)), True


def _iff(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    r, _ = _xor(ins, lo, hi, run)
    if run.boolean:
        np.logical_not(r, out=r)
    else:
        np.negative(r, out=r)
    return r, True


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


def _always(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    return _window(ins, lo, hi, run, use_max=False), True


def _eventually(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    return _window(ins, lo, hi, run, use_max=True), True


def _window(ins: Instr, lo: int, hi: int, run: _Run, *, use_max: bool) -> Array:
    """``G`` (min) or ``F`` (max) over the instruction's window, for steps lo..hi."""
    iv, length = ins.interval, run.frame.length
    identity = run.bottom if use_max else run.top
    first = lo + iv.lo
    if first > length - 1:
        return run.full(hi - lo + 1, identity)
    child = ins.args[0]
    if lo == hi:
        # One step: a plain reduction over the window.
        end = length - 1 if iv.hi is None else min(lo + iv.hi, length - 1)
        seg = run.read(child, first, end, identity)
        if seg.shape[0] > 64 and seg.shape[1] < 32:
            # numpy reduces along axis 0 row by row: with narrow rows, transposing first is 4x faster.
            seg = np.ascontiguousarray(seg.T).T
        return (seg.max(axis=0) if use_max else seg.min(axis=0))[None]
    end = length - 1 if iv.hi is None else min(hi + iv.hi, length - 1)
    x = run.read(child, first, end, identity)
    width = None if iv.hi is None else iv.hi - iv.lo
    return window_reduce(x, 0, width, use_max=use_max, identity=identity, length=hi - lo + 1)


def _next(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    last = run.frame.length - 1
    r = run.full(hi - lo + 1, run.top)
    if lo + 1 <= last:
        src = run.read(ins.args[0], lo + 1, min(hi + 1, last), run.top)
        r[: src.shape[0]] = src
    return r, True


def _until(ins: Instr, lo: int, hi: int, run: _Run) -> tuple[Array, bool]:
    """``φ U[a,b] ψ`` over steps lo..hi.

    At one step: running minima of φ (:func:`until_at`). Over a range, from three O(N·T) pieces
    (exact in both semantics, checked by tests): ``φ U[0,c] ψ = F[0,c] ψ ∧ φ U ψ`` and
    ``φ U[a,b] ψ (t) = G[0,a-1] φ (t) ∧ (φ U[0,b-a] ψ)(t+a)``.
    """
    a, b = ins.interval.lo, ins.interval.hi
    phi_slot, psi_slot = ins.args
    n, last, top, bottom = run.frame.n, run.frame.length - 1, run.top, run.bottom
    if lo == hi:
        if lo + a > last:
            return run.full(1, bottom), True
        end = last if b is None else min(lo + b, last)
        psi = run.read(psi_slot, lo + a, end, bottom)
        # φ is needed on [lo, end-1]; pad ψ's rows before lo+a so indices line up with φ's.
        phi = run.read(phi_slot, lo, end - 1, top) if end > lo else np.empty((0, n), dtype=run.dtype)
        full_psi = run.full(end - lo + 1, bottom)
        full_psi[a:] = psi
        return until_at(phi, full_psi, a, end - lo, top=top, bottom=bottom)[None], True
    # Past a trace's end: ψ never holds and φ's G-window is cut (top), as at a lone trace's end.
    phi = np.ascontiguousarray(run.read(phi_slot, lo, last, top))
    psi = np.ascontiguousarray(run.read(psi_slot, lo, last, bottom))
    r = until_unbounded(phi, psi)
    if b is not None:
        np.minimum(r, window_reduce(psi, 0, b - a, use_max=True, identity=bottom), out=r)
    if a > 0:
        r = np.minimum(window_reduce(phi, 0, a - 1, use_max=False, identity=top), shift(r, a, bottom))
    return r[: hi - lo + 1], True


def _impl(op: Op) -> _Impl:
    """The offline semantics of each operator (mypy checks that none is missing)."""
    match op:
        case Op.CONST:
            return _Impl(_const, _reads_nothing)
        case Op.ATOM:
            return _Impl(_atom, _reads_nothing)
        case Op.NOT:
            return _Impl(_not, _reads_pointwise)
        case Op.AND:
            return _Impl(_and, _reads_pointwise)
        case Op.OR:
            return _Impl(_or, _reads_pointwise)
        case Op.IMPLIES:
            return _Impl(_implies, _reads_pointwise)
        case Op.IFF:
            return _Impl(_iff, _reads_pointwise)
        case Op.XOR:
            return _Impl(_xor, _reads_pointwise)
        case Op.ALWAYS:
            return _Impl(_always, _reads_window)
        case Op.EVENTUALLY:
            return _Impl(_eventually, _reads_window)
        case Op.NEXT:
            return _Impl(_next, _reads_next)
        case Op.UNTIL:
            return _Impl(_until, _reads_until)
        case _:
            assert_never(op)


# Indexed by the op's value: the run loop never matches on an enum (a class attribute lookup per
# case costs more than a kernel on a small batch).
_KERNELS: tuple[_Kernel, ...] = tuple(_impl(op).kernel for op in Op)
_READS: tuple[_Reads, ...] = tuple(_impl(op).reads for op in Op)


def _run(
    program: Program,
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
    if boolean:
        run = _Run(batch, True, True, False, np.bool_)
    else:
        run = _Run(batch, False, math.inf, -math.inf, np.float64)
    need = _needed(program, batch.length, at, every)
    regs, pool = run.regs, run.pool
    # Buffers go back to the pool when their slot is dead; kept off in `every` mode, where all
    # slots are returned.
    owned = [False] * len(program.instrs)
    kept = frozenset(keep)
    for i, (ins, (lo, hi)) in enumerate(zip(program.instrs, need, strict=True)):
        if lo > hi:
            regs.append(None)
            continue
        r, mine = _KERNELS[ins.op](ins, lo, hi, run)
        regs.append((r, lo))
        owned[i] = mine
        if not every:
            for s in program.frees[i]:
                reg = regs[s]
                if owned[s] and s not in kept and reg is not None and reg[0].flags.c_contiguous:
                    pool.setdefault(reg[0].shape[0], []).append(reg[0])
                    owned[s] = False
    return regs


class Monitor:
    """A formula compiled once, for evaluating many traces or batches.

    The module-level functions compile (and cache) on every call; a monitor skips even the
    cache lookup, and exposes every subformula's signal for explanations.

    Args:
        formula: The formula to monitor.
    """

    def __init__(self, formula: Formula) -> None:
        self.formula = formula
        self._program = compile_program((formula,))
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
        b = _whole(self.batch(trace))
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


def _prepare(formula: Formula, trace: Mapping[str, Any] | Batch) -> tuple[Program, Batch]:
    program = compile_program((formula,))
    batch = trace if isinstance(trace, Batch) else as_batch(trace, program.signals)
    return program, batch


def _whole(batch: Batch) -> Batch:
    """The batch, if every step of every trace is one of its own (a signal at every step)."""
    if batch.lengths is not None:
        raise TraceError(
            "a signal at every step needs traces of one length; a batch of several lengths "
            "(stack_traces) is evaluated at one step (robustness, satisfied, values_at)"
        )
    return batch


def _signal(program: Program, batch: Batch, boolean: bool) -> Array:
    reg = _run(program, _frame(_whole(batch), 0, batch.n), boolean)[program.roots[0]]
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
    beyond = None
    if batch.lengths is not None:
        ends = batch.lengths[start:stop]
        if (ends != batch.length).any():
            beyond = np.arange(batch.length)[:, None] >= ends[None, :]
    return _Frame(signals, stop - start, batch.length, beyond)


def _frames(batch: Batch) -> list[tuple[int, _Frame]]:
    width = max(1, min(batch.n, max(_MIN_CHUNK_TRACES, _CHUNK_VALUES // batch.length)))
    return [(c, _frame(batch, c, min(c + width, batch.n))) for c in range(0, batch.n, width)]


def _at(
    program: Program, batch: Batch, t: int, *, boolean: bool, slots: Sequence[int] | None = None
) -> Array:
    """The root (or the given slots, shape (len(slots), N)) at step t."""
    if not 0 <= t < batch.length:
        raise TraceError(f"step t={t} is outside the trace (steps 0..{batch.length - 1})")
    if batch.lengths is not None and t >= int(batch.lengths.min()):
        i = int(np.argmin(batch.lengths))
        raise TraceError(f"step t={t} is outside trace {i} (steps 0..{int(batch.lengths[i]) - 1})")
    wanted = [program.roots[0]] if slots is None else list(slots)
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
