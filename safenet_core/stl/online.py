"""Three-valued (prefix) monitoring: is a formula already satisfied or violated by a prefix of a trace?

A *prefix* gives some samples of each signal: signal ``s`` is known at steps ``0..k_s-1``. The
rest of the trace is unknown, within what the caller says is possible:

- ``bounds``: each unknown sample of ``s`` lies in a :class:`ValueRange` (default: any number) or
  a :class:`ValueSet`, the same for every unknown step or one domain per step (after the known
  ones; the last domain repeats for all later steps).
- ``length``: the whole trace has between ``lo`` and ``hi`` steps (``hi=None``: no limit); it has
  at least as many steps as the longest known signal.

A *completion* is any full trace that agrees with the prefix, lies within the bounds and has an
allowed length. :func:`prefix_status` answers

- ``"satisfied"`` when every completion satisfies the formula,
- ``"violated"`` when every completion violates it,
- ``"open"`` otherwise, or when this monitor cannot tell (see *Incomplete* below).

It is **sound**: a decided answer is what :func:`~safenet_core.stl.semantics.satisfied` gives on
every completion (a hypothesis property in ``tests/safenet_core/stl/test_online.py``). When
nothing is unknown (every sample known, one length) it is also **exact**: the answer is that
trace's verdict.

**How.** The formulas are compiled by :func:`~safenet_core.stl.program.compile_program`, the
compiler the offline semantics uses, and each :class:`~safenet_core.stl.program.Op` has one kernel
here (``_kernel``). Each subformula's value at each step is three-valued (true / false / unknown),
kept as two bit sets: the steps where it *must* hold and those where it *may* hold (Kleene logic:
``¬`` swaps them, every other operator is monotone and maps each set alone). An atom is decided at
a step when its terms' possible values decide it: interval arithmetic over the bounds (``+ - *``,
``abs``), and exact comparison over the values of a :class:`ValueSet` for a plain signal. An
unknown trace length is enumerated: each allowed length is one row of the bit sets, with the
window cuts of the semantics (``G`` over an empty window true, ``F`` and ``U`` false, ``X`` true
at the last step) applied per row. Lengths past the point where no answer can change are one row:
for formulas with bounded windows only, past the furthest step the formula reads; otherwise past a
horizon computed from the intervals, beyond which the (constant) unknown tail only repeats. All
rows share the bits of one Python integer, so a step of a temporal operator is a shift and a mask.

**Incomplete.** The values of different atoms, and of one atom at different steps, are treated
as independent, so correlations between them are lost: ``x > 0 ∨ x <= 0`` on an unknown sample
stays open although every completion satisfies it, as does ``F[0,3](x > 0) ∨ G[0,3](x <= 0)``; so
does ``x = 2.5`` when ``x`` is only known to be an integer in a :class:`ValueRange` (use a
:class:`ValueSet`). Relations between signals (``x`` and ``y`` move one cell a step) are not
modelled, only each signal's own domain. None of this makes an answer wrong, only open.

>>> from safenet_core.stl import parse
>>> f = parse("G[0,5](x > 0)")
>>> prefix_status(f, {"x": [3, 2]})
'open'
>>> prefix_status(f, {"x": [3, 0]})
'violated'
>>> prefix_status(f, {"x": [3, 2]}, bounds={"x": ValueRange(1, 9)})
'satisfied'
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, Literal, TypeAlias, assert_never

import numpy as np

from safenet_core.errors import ConfigError, FormulaError, TraceError
from safenet_core.stl.formula import (
    Abs,
    Add,
    CmpOp,
    Compare,
    Const,
    Formula,
    Mul,
    Neg,
    Sub,
    Term,
    Var,
)
from safenet_core.stl.program import Instr, Op, Program, compile_program

__all__ = [
    "Domain",
    "PrefixMonitor",
    "Status3",
    "ValueRange",
    "ValueSet",
    "prefix_status",
    "prefix_statuses",
]

Status3 = Literal["satisfied", "violated", "open"]


# --------------------------------------------------------------------------- domains


@dataclass(frozen=True, slots=True)
class ValueRange:
    """Every number in ``[lo, hi]`` (infinite ends allowed).

    Args:
        lo: Smallest possible value.
        hi: Largest possible value, ``>= lo``.
    """

    lo: float = -math.inf
    hi: float = math.inf

    def __post_init__(self) -> None:
        for name, v in (("lo", self.lo), ("hi", self.hi)):
            if isinstance(v, bool) or not isinstance(v, int | float) or math.isnan(v):
                raise ConfigError(f"`{name}` of a ValueRange must be a number, got {v!r}")
        if self.lo > self.hi:
            raise ConfigError(f"ValueRange `lo`={self.lo} is above `hi`={self.hi}")
        object.__setattr__(self, "lo", float(self.lo))
        object.__setattr__(self, "hi", float(self.hi))


@dataclass(frozen=True, slots=True)
class ValueSet:
    """Exactly these values (for example the free positions of a block).

    Args:
        values: The possible values, at least one; stored sorted and without repeats.
    """

    values: tuple[float, ...]

    def __post_init__(self) -> None:
        try:
            vals = sorted({float(v) for v in self.values})
        except (TypeError, ValueError):
            raise ConfigError(f"ValueSet `values` must be numbers, got {self.values!r}") from None
        if not vals or any(math.isnan(v) for v in vals):
            raise ConfigError(f"ValueSet `values` must be one or more numbers (no NaN), got {self.values!r}")
        object.__setattr__(self, "values", tuple(vals))


Domain: TypeAlias = ValueRange | ValueSet
_ANY = ValueRange()

# Exact comparison over every pair of values of two sets, up to this many pairs (else intervals).
_MAX_PAIRS = 4096


# --------------------------------------------------------------------------- the program's extent


@dataclass(frozen=True, slots=True)
class _Plan:
    """A compiled program (:func:`~safenet_core.stl.program.compile_program`) and how far past
    the known part of a trace its answers can still change."""

    program: Program
    # Furthest step (from 0) the roots read, or None when some window is unbounded.
    reach: int | None
    # Extra steps past the known part after which the answer is the same for every longer trace
    # (only used when `reach` is None).
    horizon: int


@dataclass(frozen=True, slots=True)
class _Extent:
    """Of one instruction, relative to its own step: the furthest step it reads (``inf``:
    unbounded); the steps from the trace end over which its value may vary; the tail steps before
    its value at a known step settles."""

    reach: float
    tail: int
    settle: int


_LEAF = _Extent(0, 1, 0)


def _extent(ins: Instr, of: Sequence[_Extent]) -> _Extent:
    """An instruction's extent from its operands' (mypy checks that no operator is missing)."""
    cs = [of[c] for c in ins.args]
    iv = ins.interval
    far = iv.hi if iv.hi is not None else iv.lo + 1
    match ins.op:
        case Op.CONST | Op.ATOM:
            return _LEAF
        case Op.NOT | Op.AND | Op.OR | Op.IMPLIES | Op.IFF | Op.XOR:
            return _Extent(max(c.reach for c in cs), max(c.tail for c in cs), max(c.settle for c in cs))
        case Op.ALWAYS | Op.EVENTUALLY:
            (c,) = cs
            reach = math.inf if iv.hi is None else iv.hi + c.reach
            return _Extent(reach, c.tail + far, max(c.settle, far + c.tail + 1))
        case Op.NEXT:
            (c,) = cs
            return _Extent(c.reach + 1, c.tail + 1, max(c.settle, c.tail + 2))
        case Op.UNTIL:
            d = max(c.tail for c in cs)
            reach = math.inf if iv.hi is None else iv.hi + max(c.reach for c in cs)
            settle = max(max(c.settle for c in cs), far + 2 * d + 2)
            return _Extent(reach, d + far + 1, settle)
        case _:
            assert_never(ins.op)


@lru_cache(maxsize=256)
def _plan(formulas: tuple[Formula, ...]) -> _Plan:
    program = compile_program(formulas)
    extents: list[_Extent] = []
    for ins in program.instrs:
        extents.append(_extent(ins, extents))
    roots = [extents[r] for r in program.roots]
    far_read = max(e.reach for e in roots)
    horizon = max(e.settle + e.tail + 1 for e in roots)
    return _Plan(program, None if math.isinf(far_read) else int(far_read), horizon)


# --------------------------------------------------------------------------- the trace's abstraction


@dataclass(slots=True)
class _Signal:
    """One signal over steps 0..T-1: the hull [lo, hi] of its possible values at each step, and
    the finite sets of values where its domain is a :class:`ValueSet` (points where known)."""

    lo: np.ndarray
    hi: np.ndarray
    known: int  # steps 0..known-1 are known exactly
    sets: dict[int, tuple[float, ...]]  # step -> values, for unknown steps with a ValueSet domain


def _known_samples(name: str, raw: Any) -> np.ndarray:
    try:
        a = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError):
        raise TraceError(f"signal {name!r} has non-numeric or ragged values") from None
    if a.ndim != 1:
        raise TraceError(f"signal {name!r} of a prefix must be 1-D (one trace), got {a.ndim}-D")
    if np.isnan(a).any():
        raise TraceError(f"signal {name!r} is NaN at step {int(np.flatnonzero(np.isnan(a))[0])}")
    return a


def _domains(name: str, raw: Domain | Sequence[Domain]) -> tuple[Domain, ...]:
    if isinstance(raw, ValueRange | ValueSet):
        return (raw,)
    try:
        seq = tuple(raw)
    except TypeError:
        raise ConfigError(
            f"`bounds[{name!r}]` must be a ValueRange, a ValueSet or a sequence of them, got {raw!r}"
        ) from None
    if not seq or not all(isinstance(d, ValueRange | ValueSet) for d in seq):
        raise ConfigError(f"`bounds[{name!r}]` must be a non-empty sequence of ValueRange/ValueSet")
    return seq


def _signal(known: np.ndarray, domains: tuple[Domain, ...], steps: int) -> _Signal:
    k = min(len(known), steps)
    lo = np.empty(steps)
    hi = np.empty(steps)
    lo[:k] = known[:k]
    hi[:k] = known[:k]
    sets: dict[int, tuple[float, ...]] = {}
    if k < steps:
        last = len(domains) - 1
        doms = [domains[min(t - len(known), last)] for t in range(k, steps)]
        lo[k:] = [d.lo if isinstance(d, ValueRange) else d.values[0] for d in doms]
        hi[k:] = [d.hi if isinstance(d, ValueRange) else d.values[-1] for d in doms]
        for t, d in enumerate(doms, start=k):
            if isinstance(d, ValueSet) and len(d.values) > 1:
                sets[t] = d.values
    return _Signal(lo, hi, k, sets)


# --------------------------------------------------------------------------- atoms


def _term_bounds(t: Term, sig: Mapping[str, _Signal], steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Interval arithmetic: the smallest and largest value of a term at every step.

    Float rounding is monotone, so bounds computed in floats bound the semantics' float results;
    on known samples (points) they are those results. A NaN bound (``0·∞``, ``∞ - ∞``) widens to
    any value, which leaves the comparison undecided.
    """
    match t:
        case Var(name=name):
            s = sig[name]
            return s.lo, s.hi
        case Const(value=v):
            c = np.full(steps, v)
            return c, c
        case Neg(arg=a):
            lo, hi = _term_bounds(a, sig, steps)
            return -hi, -lo
        case Abs(arg=a):
            lo, hi = _term_bounds(a, sig, steps)
            return np.where(lo >= 0, lo, np.where(hi <= 0, -hi, 0.0)), np.maximum(np.abs(lo), np.abs(hi))
        case Add(left=a, right=b):
            (alo, ahi), (blo, bhi) = _term_bounds(a, sig, steps), _term_bounds(b, sig, steps)
            return _widen(alo + blo, ahi + bhi)
        case Sub(left=a, right=b):
            (alo, ahi), (blo, bhi) = _term_bounds(a, sig, steps), _term_bounds(b, sig, steps)
            return _widen(alo - bhi, ahi - blo)
        case Mul(left=a, right=b):
            (alo, ahi), (blo, bhi) = _term_bounds(a, sig, steps), _term_bounds(b, sig, steps)
            corners = np.stack((alo * blo, alo * bhi, ahi * blo, ahi * bhi))
            if np.isnan(corners).any():
                nan = np.isnan(corners).any(axis=0)
                return np.where(nan, -np.inf, corners.min(axis=0)), np.where(nan, np.inf, corners.max(axis=0))
            return corners.min(axis=0), corners.max(axis=0)
        case _:
            raise FormulaError(
                f"prefix monitoring does not know the term {type(t).__name__}: "
                "add it to safenet_core.stl.online"
            )


def _widen(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NaN bounds (from ``∞ - ∞``) to the widest ones."""
    return np.where(np.isnan(lo), -np.inf, lo), np.where(np.isnan(hi), np.inf, hi)


def _compare_bounds(
    op: CmpOp, llo: np.ndarray, lhi: np.ndarray, rlo: np.ndarray, rhi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(must, may) of ``l op r`` for l in [llo, lhi], r in [rlo, rhi]: exact for points."""
    match op:
        case CmpOp.LT:
            return lhi < rlo, llo < rhi
        case CmpOp.LE:
            return lhi <= rlo, llo <= rhi
        case CmpOp.GT:
            return llo > rhi, lhi > rlo
        case CmpOp.GE:
            return llo >= rhi, lhi >= rlo
        case CmpOp.EQ | CmpOp.NE:
            equal = (llo == lhi) & (rlo == rhi) & (lhi == rlo)
            apart = (lhi < rlo) | (llo > rhi)
            return (equal, ~apart) if op is CmpOp.EQ else (apart, ~equal)


_NUMPY_CMP = {
    CmpOp.LT: np.less,
    CmpOp.LE: np.less_equal,
    CmpOp.GT: np.greater,
    CmpOp.GE: np.greater_equal,
    CmpOp.EQ: np.equal,
    CmpOp.NE: np.not_equal,
}


@lru_cache(maxsize=65536)
def _compare_sets(op: CmpOp, left: tuple[float, ...], right: tuple[float, ...]) -> tuple[bool, bool]:
    """(must, may) of ``l op r`` over every pair of values."""
    got = _NUMPY_CMP[op](np.asarray(left)[:, None], np.asarray(right)[None, :])
    return bool(got.all()), bool(got.any())


def _values_at(t: Term, sig: Mapping[str, _Signal], step: int) -> tuple[float, ...] | None:
    """The finite set of values of a plain term at a step, or None if it is not a finite set."""
    match t:
        case Const(value=v):
            return (v,)
        case Var(name=name):
            s = sig[name]
            if step in s.sets:
                return s.sets[step]
            return (float(s.lo[step]),) if s.lo[step] == s.hi[step] else None
    return None


def _atom(node: Compare, sig: Mapping[str, _Signal], steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(must, may) of an atom at steps 0..steps-1, as bool arrays."""
    with np.errstate(invalid="ignore", over="ignore"):  # ∞ - ∞ and overflow: see _term_bounds
        llo, lhi = _term_bounds(node.left, sig, steps)
        rlo, rhi = _term_bounds(node.right, sig, steps)
    must, may = _compare_bounds(node.op, llo, lhi, rlo, rhi)
    _refine(node, sig, must, may)
    return must, may


def _refine(node: Compare, sig: Mapping[str, _Signal], must: np.ndarray, may: np.ndarray) -> None:
    """Where a side is a plain signal with a ValueSet domain, compare the values themselves."""
    steps: set[int] = set()
    for side in (node.left, node.right):
        if isinstance(side, Var):
            steps.update(sig[side.name].sets)
    for step in steps:
        lv = _values_at(node.left, sig, step)
        rv = _values_at(node.right, sig, step)
        if lv is not None and rv is not None and len(lv) * len(rv) <= _MAX_PAIRS:
            must[step], may[step] = _compare_sets(node.op, lv, rv)


_FLIP = {
    CmpOp.LT: CmpOp.GT,
    CmpOp.LE: CmpOp.GE,
    CmpOp.GT: CmpOp.LT,
    CmpOp.GE: CmpOp.LE,
    CmpOp.EQ: CmpOp.EQ,
    CmpOp.NE: CmpOp.NE,
}


def _atom_bits(atoms: Sequence[Compare], sig: Mapping[str, _Signal], rows: _Rows) -> list[tuple[int, int]]:
    """(must, may) bit sets of atoms, the same in every row.

    Atoms ``signal op constant`` (the domains' shape) are compared together, one numpy call per
    operator; the others one by one.
    """
    if not atoms:
        return []
    steps = rows.steps
    must = np.empty((len(atoms), steps), dtype=np.bool_)
    may = np.empty_like(must)
    plain: dict[CmpOp, list[tuple[int, str, float]]] = {}
    for i, a in enumerate(atoms):
        match a:
            case Compare(op=op, left=Var(name=name), right=Const(value=v)):
                plain.setdefault(op, []).append((i, name, v))
            case Compare(op=op, left=Const(value=v), right=Var(name=name)):
                plain.setdefault(_FLIP[op], []).append((i, name, v))
            case _:
                must[i], may[i] = _atom(a, sig, steps)
    if plain:
        names = sorted(sig)
        lo = np.stack([sig[n].lo for n in names])
        hi = np.stack([sig[n].hi for n in names])
        where = {n: j for j, n in enumerate(names)}
        for op, group in plain.items():
            rows_ = [i for i, _, _ in group]
            idx = [where[n] for _, n, _ in group]
            c = np.array([v for _, _, v in group])[:, None]
            must[rows_], may[rows_] = _compare_bounds(op, lo[idx], hi[idx], c, c)
            for i, n, _ in group:
                if sig[n].sets:  # compare a ValueSet's values themselves
                    _refine(atoms[i], sig, must[i], may[i])
    packed = np.packbits(np.concatenate((must, may)), axis=1, bitorder="little")
    ints = [int.from_bytes(row.tobytes(), "little") * rows.rep for row in packed]
    return list(zip(ints[: len(atoms)], ints[len(atoms) :], strict=True))


# --------------------------------------------------------------------------- evaluation


@dataclass(frozen=True, slots=True)
class _Rows:
    """The allowed trace lengths as rows of one bit set: row r (length lo + r) holds steps
    0..width-1 at bits r·width.., of which steps 0..steps-1 exist in some row."""

    steps: int
    width: int
    rep: int  # bit 0 of every row
    full: int  # every bit of every row
    present: int  # the steps inside each row's trace
    absent: int  # every other bit (past the row's end, and the padding)


def _rows(lo: int, hi: int, steps: int) -> _Rows:
    # Twice the steps: a shift by up to `steps - 1` never moves a bit into a step of another row.
    width = 2 * steps
    rep = present = 0
    for r, length in enumerate(range(lo, hi + 1)):
        rep |= 1 << (r * width)
        present |= ((1 << length) - 1) << (r * width)
    full = ((1 << width) - 1) * rep
    return _Rows(steps, width, rep, full, present, full & ~present)


def _window(x: int, z: int, a: int, b: int, *, use_or: bool) -> tuple[int, int]:
    """``out(t) = op of x(t+a .. t+b)`` (AND, or OR) for two bit sets, windows inside a row.

    Doubling: after covering c steps, one shift by up to c covers up to 2c.
    """
    x >>= a
    z >>= a
    cover, w = 1, b - a + 1
    while cover < w:
        s = cover if 2 * cover <= w else w - cover
        if use_or:
            x |= x >> s
            z |= z >> s
        else:
            x &= x >> s
            z &= z >> s
        cover += s
    return x, z


def _until(phi: int, psi: int, a: int, b: int | None, rows: _Rows) -> int:
    """``φ U[a,b] ψ`` on one bit set (monotone in both, so it serves `must` and `may` alike).

    ``φ U ψ`` by doubling: after round k, ``u(t)`` says some t' in [t, t+2^k) has ψ with φ on
    [t, t') and ``p(t)`` that φ holds on [t, t+2^k). Then as in the semantics:
    ``φ U[0,c] ψ = F[0,c] ψ ∧ φ U ψ`` and ``φ U[a,b] ψ (t) = G[0,a-1] φ (t) ∧ (φ U[0,b-a] ψ)(t+a)``.
    """
    last = rows.steps - 1
    if a > last:
        return 0
    psi &= rows.present  # ψ past the end of the trace never holds
    u, p, step = psi, phi, 1
    while step <= last:
        u = (u | (p & (u >> step))) & rows.present
        p &= p >> step
        step <<= 1
    if b is not None and b - a < last:
        u &= _window(psi, 0, 0, b - a, use_or=True)[0]
    if a == 0:
        return u
    return _window(phi, 0, 0, a - 1, use_or=False)[0] & (u >> a)


class PrefixMonitor:
    """Sub-constraints compiled once, for checking many prefixes.

    Shared subformulas (the same atom in many rules) are evaluated once per check.

    Args:
        formulas: The formula, or the sub-constraints, to monitor.

    Raises:
        FormulaError: A node this monitor does not support (names the node type).
    """

    def __init__(self, formulas: Formula | Sequence[Formula]) -> None:
        self.formulas: tuple[Formula, ...] = (
            tuple(formulas) if isinstance(formulas, Sequence) else (formulas,)
        )
        if not self.formulas:
            raise ConfigError("`formulas` is empty: give at least one formula to monitor")
        self._plan = _plan(self.formulas)
        self.signals: frozenset[str] = self._plan.program.signals

    def statuses(
        self,
        prefix: Mapping[str, Sequence[float] | np.ndarray],
        *,
        length: int | tuple[int, int | None] | None = None,
        bounds: Mapping[str, Domain | Sequence[Domain]] | None = None,
    ) -> tuple[Status3, ...]:
        """The three-valued status of every formula, in order.

        Args:
            prefix: Signal name to its known samples, steps 0.. (signals may be known for
                different numbers of steps; a signal that is absent is unknown from step 0).
            length: The length of the whole trace: a number of steps, or ``(lo, hi)`` with
                ``hi=None`` for no limit; default at least the prefix, no limit. Lengths below the
                longest known signal are impossible and left out.
            bounds: Signal name to the domain of its unknown samples (default: any number), or
                to one domain per unknown step, the last one repeating.

        Raises:
            TraceError: A known signal is not 1-D numeric or holds NaN.
            ConfigError: An invalid ``length`` or ``bounds``.
        """
        plan = self._plan
        program = plan.program
        known = {s: _known_samples(s, prefix[s]) for s in program.signals if s in prefix}
        domains = {s: _domains(s, bounds[s]) for s in program.signals if bounds and s in bounds}
        k = max((len(a) for a in known.values()), default=0)
        lo, hi = _length_range(length, k, bool(program.signals))
        # The step from which every signal's unknown samples share one domain.
        tail = max(
            [k, *(len(known.get(s, ())) + len(d) - 1 for s, d in domains.items())],
        )
        # Longer traces than this give the same answers (see the module docstring).
        need = plan.reach + 1 if plan.reach is not None else tail + plan.horizon
        cap = max(lo, need) if hi is None else min(hi, max(lo, need))
        rows = _rows(lo, cap, cap)
        sig = {
            s: _signal(known.get(s, np.empty(0)), domains.get(s, (_ANY,)), rows.steps)
            for s in program.signals
        }
        must, may = _run(program, sig, rows)
        out: list[Status3] = []
        for r in program.roots:
            if must[r] & rows.rep == rows.rep:
                out.append("satisfied")
            elif may[r] & rows.rep == 0:
                out.append("violated")
            else:
                out.append("open")
        return tuple(out)

    def status(
        self,
        prefix: Mapping[str, Sequence[float] | np.ndarray],
        *,
        length: int | tuple[int, int | None] | None = None,
        bounds: Mapping[str, Domain | Sequence[Domain]] | None = None,
    ) -> Status3:
        """The status of the first (usually the only) formula; see :meth:`statuses`."""
        return self.statuses(prefix, length=length, bounds=bounds)[0]


def _length_range(length: int | tuple[int, int | None] | None, k: int, reads: bool) -> tuple[int, int | None]:
    if not reads:
        # As in the semantics: a formula that reads no signal is evaluated on a one-step trace.
        return 1, 1
    if length is None:
        return max(k, 1), None
    lo: int
    hi: int | None
    if isinstance(length, int) and not isinstance(length, bool):
        lo, hi = length, length
    elif isinstance(length, tuple) and len(length) == 2:
        lo, hi = length
    else:
        raise ConfigError(f"`length` must be a number of steps or a pair (lo, hi), got {length!r}")
    for name, v in (("lo", lo), ("hi", hi)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int)):
            raise ConfigError(f"`length` {name} must be an integer, got {v!r}")
    if hi is not None and hi < max(lo, 1):
        raise ConfigError(f"`length` ({lo}, {hi}) is empty")
    if hi is not None and hi < k:
        raise ConfigError(f"`length` allows at most {hi} steps but the prefix knows {k}")
    return max(lo, k, 1), hi


@dataclass(slots=True)
class _Bits:
    """One check in progress: the rows, the atoms' bit sets (in program order) and the must/may
    bit sets of the instructions computed so far (every kernel keeps them within ``rows.full``)."""

    rows: _Rows
    atoms: Iterator[tuple[int, int]]
    must: list[int] = field(default_factory=list)
    may: list[int] = field(default_factory=list)


# A kernel computes its instruction's (must, may) bit sets from its operands'.
_Kernel = Callable[[Instr, _Bits], tuple[int, int]]


def _run(program: Program, sig: Mapping[str, _Signal], rows: _Rows) -> tuple[list[int], list[int]]:
    """The must/may bit sets of every instruction."""
    atoms = [ins.atom for ins in program.instrs if ins.atom is not None]
    bits = _Bits(rows, iter(_atom_bits(atoms, sig, rows)))
    must, may = bits.must, bits.may
    for ins in program.instrs:
        m, y = _KERNELS[ins.op](ins, bits)
        must.append(m)
        may.append(y)
    return must, may


def _const(ins: Instr, bits: _Bits) -> tuple[int, int]:
    v = bits.rows.full if ins.value else 0
    return v, v


def _atom_bits_of(ins: Instr, bits: _Bits) -> tuple[int, int]:
    return next(bits.atoms)  # computed together for all atoms, before the run


def _not(ins: Instr, bits: _Bits) -> tuple[int, int]:
    (a,), full = ins.args, bits.rows.full
    return full & ~bits.may[a], full & ~bits.must[a]


def _and(ins: Instr, bits: _Bits) -> tuple[int, int]:
    must, may, args = bits.must, bits.may, ins.args
    m, y = must[args[0]], may[args[0]]
    for c in args[1:]:
        m &= must[c]
        y &= may[c]
    return m, y


def _or(ins: Instr, bits: _Bits) -> tuple[int, int]:
    must, may, args = bits.must, bits.may, ins.args
    m, y = must[args[0]], may[args[0]]
    for c in args[1:]:
        m |= must[c]
        y |= may[c]
    return m, y


def _implies(ins: Instr, bits: _Bits) -> tuple[int, int]:
    (a, b), full, must, may = ins.args, bits.rows.full, bits.must, bits.may
    return (full & ~may[a]) | must[b], (full & ~must[a]) | may[b]


def _iff(ins: Instr, bits: _Bits) -> tuple[int, int]:  # both or neither
    (a, b), full = ins.args, bits.rows.full
    ma, ya, mb, yb = bits.must[a], bits.may[a], bits.must[b], bits.may[b]
    return (ma & mb) | (full & ~ya & ~yb), (ya & yb) | (full & ~ma & ~mb)


def _xor(ins: Instr, bits: _Bits) -> tuple[int, int]:  # exactly one
    (a, b), full = ins.args, bits.rows.full
    ma, ya, mb, yb = bits.must[a], bits.may[a], bits.must[b], bits.may[b]
    return (ma & ~yb) | (mb & ~ya), (ya & full & ~mb) | (yb & full & ~ma)


def _always(ins: Instr, bits: _Bits) -> tuple[int, int]:
    (c,), iv, rows = ins.args, ins.interval, bits.rows
    last = rows.steps - 1
    if iv.lo > last:  # the window starts past the end of every trace
        return rows.full, rows.full
    b = last if iv.hi is None or iv.hi > last else iv.hi
    # Steps past the end count as true.
    return _window(bits.must[c] | rows.absent, bits.may[c] | rows.absent, iv.lo, b, use_or=False)


def _eventually(ins: Instr, bits: _Bits) -> tuple[int, int]:
    (c,), iv, rows = ins.args, ins.interval, bits.rows
    last = rows.steps - 1
    if iv.lo > last:
        return 0, 0
    b = last if iv.hi is None or iv.hi > last else iv.hi
    # Steps past the end count as false.
    return _window(bits.must[c] & rows.present, bits.may[c] & rows.present, iv.lo, b, use_or=True)


def _next(ins: Instr, bits: _Bits) -> tuple[int, int]:  # true at the last step
    (c,), absent = ins.args, bits.rows.absent
    return (bits.must[c] | absent) >> 1, (bits.may[c] | absent) >> 1


def _until_bits(ins: Instr, bits: _Bits) -> tuple[int, int]:
    (a, b), iv, rows = ins.args, ins.interval, bits.rows
    return (
        _until(bits.must[a], bits.must[b], iv.lo, iv.hi, rows),
        _until(bits.may[a], bits.may[b], iv.lo, iv.hi, rows),
    )


def _kernel(op: Op) -> _Kernel:
    """The three-valued semantics of each operator (mypy checks that none is missing)."""
    match op:
        case Op.CONST:
            return _const
        case Op.ATOM:
            return _atom_bits_of
        case Op.NOT:
            return _not
        case Op.AND:
            return _and
        case Op.OR:
            return _or
        case Op.IMPLIES:
            return _implies
        case Op.IFF:
            return _iff
        case Op.XOR:
            return _xor
        case Op.ALWAYS:
            return _always
        case Op.EVENTUALLY:
            return _eventually
        case Op.NEXT:
            return _next
        case Op.UNTIL:
            return _until_bits
        case _:
            assert_never(op)


# Indexed by the op's value (see safenet_core.stl.semantics._KERNELS).
_KERNELS: tuple[_Kernel, ...] = tuple(_kernel(op) for op in Op)


@lru_cache(maxsize=256)
def _monitor(formulas: tuple[Formula, ...]) -> PrefixMonitor:
    return PrefixMonitor(formulas)


def prefix_status(
    formula: Formula,
    prefix: Mapping[str, Sequence[float] | np.ndarray],
    *,
    length: int | tuple[int, int | None] | None = None,
    bounds: Mapping[str, Domain | Sequence[Domain]] | None = None,
) -> Status3:
    """Whether every completion of a prefix satisfies (or violates) a formula at step 0.

    Args:
        formula: The formula.
        prefix: Signal name to its known samples from step 0.
        length: The whole trace's number of steps, or ``(lo, hi)`` (``hi=None``: no limit).
        bounds: Signal name to the domain of its unknown samples, or one domain per unknown step.

    Returns:
        ``"satisfied"``, ``"violated"`` or ``"open"``; see :meth:`PrefixMonitor.statuses`.
    """
    return _monitor((formula,)).statuses(prefix, length=length, bounds=bounds)[0]


def prefix_statuses(
    formulas: Sequence[Formula],
    prefix: Mapping[str, Sequence[float] | np.ndarray],
    *,
    length: int | tuple[int, int | None] | None = None,
    bounds: Mapping[str, Domain | Sequence[Domain]] | None = None,
) -> tuple[Status3, ...]:
    """:func:`prefix_status` of several formulas (a specification's sub-constraints) at once.

    The trace length is that of the signals all of them read together, as in
    :class:`~safenet_core.reward.RewardMachine`.

    Args:
        formulas: The sub-constraints.
        prefix: Signal name to its known samples from step 0.
        length: The whole trace's number of steps, or ``(lo, hi)`` (``hi=None``: no limit).
        bounds: Signal name to the domain of its unknown samples, or one domain per unknown step.
    """
    return _monitor(tuple(formulas)).statuses(prefix, length=length, bounds=bounds)
