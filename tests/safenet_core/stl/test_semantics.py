"""Semantics: hand-checked cases, algebraic properties, fast kernels against naive definitions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stl_strategies import all_formulas, intervals, traces

from safenet_core.errors import TraceError
from safenet_core.stl import (
    Always,
    And,
    Batch,
    Eventually,
    Formula,
    Implies,
    Interval,
    Monitor,
    Next,
    Not,
    Or,
    Until,
    Verdict,
    evaluate,
    parse,
    robustness,
    robustness_signal,
    satisfaction_signal,
    satisfied,
    stack_traces,
)
from safenet_core.stl.formula import (
    Abs,
    Add,
    BoolConst,
    CmpOp,
    Compare,
    Const,
    Iff,
    Mul,
    Neg,
    Prop,
    Sub,
    Term,
    Var,
    Xor,
)
from safenet_core.stl.windows import naive_window_reduce, until_unbounded, window_reduce

INF = math.inf


def rob(text: str, **signals: list[float]) -> list[float]:
    return robustness_signal(parse(text), signals)[0].tolist()


def sat(text: str, **signals: list[float]) -> list[bool]:
    return satisfaction_signal(parse(text), signals)[0].tolist()


# --------------------------------------------------------------------------- hand-checked


def test_atoms_follow_section_iii_a() -> None:
    x = [0.0, 1.0, 2.0, 3.0]
    assert rob("x > 1", x=x) == [-1, 0, 1, 2]
    assert rob("x < 1", x=x) == [1, 0, -1, -2]
    assert rob("x >= 1", x=x) == [-1, 0, 1, 2]
    assert rob("x <= 1", x=x) == [1, 0, -1, -2]
    assert rob("x = 1", x=x) == [-1, 0, -1, -2]
    assert rob("x ≠ 1", x=x) == [1, 0, 1, 2]
    assert sat("x > 1", x=x) == [False, False, True, True]
    assert sat("x >= 1", x=x) == [False, True, True, True]
    assert sat("x = 1", x=x) == [False, True, False, False]
    assert sat("x ≠ 1", x=x) == [True, False, True, True]


def test_comparisons_of_terms_are_the_difference_of_their_sides() -> None:
    x1, x2 = [0.0, 1.0, 2.0, 0.0], [0.0, 0.0, 0.0, 2.0]
    y1, y2 = [0.0, 0.0, 3.0, 0.0], [0.0, 1.0, 1.0, 0.0]
    # Manhattan distance of two robots, 0 1 4 2 at the four steps.
    collision = "abs(x1 - x2) + abs(y1 - y2) >= 1"
    assert rob(collision, x1=x1, x2=x2, y1=y1, y2=y2) == [-1, 1, 3, 1]
    assert sat(collision, x1=x1, x2=x2, y1=y1, y2=y2) == [False, True, True, True]
    assert rob("x1 - x2 > 1", x1=x1, x2=x2) == [-1, 0, 1, -3]
    assert rob("1 < x1 - x2", x1=x1, x2=x2) == [-1, 0, 1, -3]
    assert rob("x1 + x2 < 2", x1=x1, x2=x2) == [2, 1, 0, 0]
    assert rob("2 * x1 = x2 * 2", x1=x1, x2=x2) == [0, -2, -4, -4]
    assert rob("-x1 != x2", x1=x1, x2=x2) == [0, 1, 2, 2]
    assert sat("-x1 != x2", x1=x1, x2=x2) == [False, True, True, True]
    assert rob("G[0,1](abs(x1 - x2) <= 2)", x1=x1, x2=x2) == [1, 0, 0, 0]


def test_terms_are_computed_in_the_written_order() -> None:
    # (x + 0.1) + 0.2 and x + (0.1 + 0.2) differ in floating point; each keeps its own order.
    left, right = rob("x + 0.1 + 0.2 > 0", x=[3.0]), rob("x + (0.1 + 0.2) > 0", x=[3.0])
    assert left == [(3.0 + 0.1) + 0.2] and right == [3.0 + (0.1 + 0.2)] and left != right


def test_bare_signals_are_propositions_with_rtamts_robustness() -> None:
    a, b = [0.0, 1.0, 1.0, 0.0], [1.0, 1.0, 0.0, 0.0]
    assert rob("G a", a=a) == [0, 0, 0, 0]
    assert sat("G[0,1] a", a=a) == [False, True, False, False]
    assert rob("a U b", a=a, b=b) == [1, 1, 0, 0]
    assert sat("F[0,2] a", a=a) == [True, True, True, False]
    assert rob("¬a", a=[2.0, -3.0]) == [-2, 3]
    # A proposition is `a > 0` in both semantics, also for a non-Boolean signal.
    x = [-2.0, 0.0, 0.5, 3.0]
    assert rob("x", x=x) == rob("x > 0", x=x) and sat("x", x=x) == sat("x > 0", x=x)


def test_iff_and_xor() -> None:
    x, y = [0.0, 2.0, -1.0, 3.0], [1.0, -2.0, 0.0, 5.0]
    assert sat("x > 0 ⇔ y > 0", x=x, y=y) == [False, False, True, True]
    assert sat("x > 0 ⊕ y > 0", x=x, y=y) == [True, True, False, False]
    assert rob("x ⇔ y", x=x, y=y) == [-1, -4, -1, -2]  # RTAMT: -|ρ1 - ρ2|
    assert rob("x ⊕ y", x=x, y=y) == [1, 4, 1, 2]  # RTAMT: |ρ1 - ρ2|
    # Both sides +∞ (empty G windows at the end): RTAMT's -|∞ - ∞| is NaN, ours is 0.
    assert rob("G[5,6] x ⇔ G[5,6] y", x=x, y=y) == [0, 0, 0, 0]
    assert rob("G[5,6] x ⊕ F[5,6] y", x=x, y=y) == [INF] * 4


def test_iff_robustness_can_disagree_with_the_verdict() -> None:
    """RTAMT's ⇔ measures how far apart the sides are: both true, far apart, is negative."""
    v = evaluate(parse("x > 0 ⇔ y > 0"), {"x": [1.0], "y": [3.0]})
    assert v == Verdict(True, -2.0)
    v = evaluate(parse("x > 0 ⊕ y > 0"), {"x": [1.0], "y": [3.0]})
    assert v == Verdict(False, 2.0)


def test_windows_are_cut_at_the_trace_end() -> None:
    x = [0.0, 1.0, 2.0]
    assert rob("G[1,5](x > 0)", x=x) == [1, 2, INF]
    assert rob("F[1,5](x > 0)", x=x) == [2, 2, -INF]
    assert sat("G[1,5](x > 0)", x=x) == [True, True, True]
    assert sat("F[1,5](x > 0)", x=x) == [True, True, False]
    assert rob("F[3,5](x > 0)", x=x) == [-INF, -INF, -INF]
    assert rob("G(x > 0)", x=x) == [0, 1, 2]


def test_bounded_until_needs_left_before_but_not_at_the_goal_step() -> None:
    # ψ at step 2 only; φ holds at 0 and 1 but not at 2: still satisfied.
    phi = [1.0, 1.0, 0.0, 0.0]
    psi = [0.0, 0.0, 1.0, 0.0]
    assert sat("(p > 0) U[1,3] (q > 0)", p=phi, q=psi) == [True, True, False, False]
    assert rob("(p > 0) U[1,3] (q > 0)", p=phi, q=psi) == [1, 1, 0, -INF]
    # φ breaks at step 1, before ψ: violated at step 0.
    assert sat("(p > 0) U (q > 0)", p=[1.0, 0.0, 1.0, 1.0], q=psi) == [False, False, True, False]


def test_next_is_vacuously_true_at_the_last_step() -> None:
    assert rob("X(x > 0)", x=[0.0, 1.0, 2.0]) == [1, 2, INF]
    assert sat("X(x > 0)", x=[0.0, 1.0, -2.0]) == [True, False, True]
    assert sat("F[1,1](x > 0)", x=[0.0, 1.0, -2.0]) == [True, False, False]


def test_boolean_constants_and_implication() -> None:
    assert rob("true", x=[0.0]) == [INF]
    assert rob("false ∨ x > 0", x=[1.0]) == [1]
    assert rob("x > 0 ⇒ y > 0", x=[1.0, -1.0], y=[-2.0, -2.0]) == [-1, 1]
    assert sat("x > 0 ⇒ y > 0", x=[1.0, -1.0], y=[-2.0, -2.0]) == [False, True]


def test_equality_verdict_comes_from_the_boolean_semantics() -> None:
    # Robustness 0 either way: the verdict must not be read from its sign.
    v_eq = evaluate(parse("x = 2"), {"x": [2]})
    v_ne = evaluate(parse("x ≠ 2"), {"x": [2]})
    assert (v_eq.satisfied, v_eq.robustness) == (True, 0.0)
    assert (v_ne.satisfied, v_ne.robustness) == (False, 0.0)


def test_evaluate_at_a_later_step_and_out_of_range() -> None:
    f = parse("x > 0")
    assert evaluate(f, {"x": [0, 5]}, t=1).robustness == 5
    with pytest.raises(TraceError, match="outside the trace"):
        evaluate(f, {"x": [0, 5]}, t=2)


def test_bad_traces_name_the_signal() -> None:
    f = parse("x > 0 ∧ y > 0")
    with pytest.raises(TraceError, match="no signal 'y'"):
        evaluate(f, {"x": [1, 2]})
    with pytest.raises(TraceError, match="'y' has shape 3 steps but 'x' has 2 steps"):
        evaluate(f, {"x": [1, 2], "y": [1, 2, 3]})
    with pytest.raises(TraceError, match="'x' is NaN at step 1"):
        evaluate(f, {"x": [1, float("nan")], "y": [1, 2]})
    with pytest.raises(TraceError, match="'x' has non-numeric"):
        evaluate(f, {"x": ["a", "b"], "y": [1, 2]})
    with pytest.raises(TraceError, match="at least one step"):
        evaluate(f, {"x": [], "y": []})
    with pytest.raises(TraceError, match="checks one trace"):
        evaluate(f, {"x": [[1], [2]], "y": [[1], [2]]})


def test_extra_signals_are_ignored() -> None:
    assert evaluate(parse("x > 0"), {"x": [1], "unused": ["not even numbers"]}).satisfied


# --------------------------------------------------------------------------- properties


def _naive_term(term: Term, tr: dict[str, np.ndarray], t: int) -> float:
    match term:
        case Var(name=name):
            return float(tr[name][t])
        case Const(value=v):
            return v
        case Neg(arg=a):
            return -_naive_term(a, tr, t)
        case Abs(arg=a):
            return abs(_naive_term(a, tr, t))
        case Add(left=a, right=b):
            return _naive_term(a, tr, t) + _naive_term(b, tr, t)
        case Sub(left=a, right=b):
            return _naive_term(a, tr, t) - _naive_term(b, tr, t)
        case Mul(left=a, right=b):
            return _naive_term(a, tr, t) * _naive_term(b, tr, t)
    raise AssertionError(term)


def _naive_rob(f: Formula, tr: dict[str, np.ndarray], t: int) -> float:
    """Direct transcription of the definitions, one step at a time (the oracle)."""
    n = len(next(iter(tr.values())))
    match f:
        case BoolConst(value=v):
            return INF if v else -INF
        case Compare(op=op, left=a, right=b):
            lv, rv = _naive_term(a, tr, t), _naive_term(b, tr, t)
            return {
                CmpOp.LT: rv - lv,
                CmpOp.LE: rv - lv,
                CmpOp.GT: lv - rv,
                CmpOp.GE: lv - rv,
                CmpOp.EQ: -abs(lv - rv),
                CmpOp.NE: abs(lv - rv),
            }[op]
        case Prop(name=name):
            return float(tr[name][t])
        case Iff(left=a, right=b) | Xor(left=a, right=b):
            ra, rb = _naive_rob(a, tr, t), _naive_rob(b, tr, t)
            gap = 0.0 if ra == rb else abs(ra - rb)  # ∞ and ∞ are as close as can be
            return -gap if isinstance(f, Iff) else gap
        case Not(arg=g):
            return -_naive_rob(g, tr, t)
        case And(args=gs):
            return min(_naive_rob(g, tr, t) for g in gs)
        case Or(args=gs):
            return max(_naive_rob(g, tr, t) for g in gs)
        case Implies(left=a, right=b):
            return max(-_naive_rob(a, tr, t), _naive_rob(b, tr, t))
        case Always(arg=g, interval=iv) | Eventually(arg=g, interval=iv):
            hi = n - 1 if iv.hi is None else min(t + iv.hi, n - 1)
            vals = [_naive_rob(g, tr, s) for s in range(t + iv.lo, hi + 1)]
            if isinstance(f, Always):
                return min(vals, default=INF)
            return max(vals, default=-INF)
        case Next(arg=g):
            return _naive_rob(g, tr, t + 1) if t + 1 < n else INF
        case Until(left=a, right=b, interval=iv):
            hi = n - 1 if iv.hi is None else min(t + iv.hi, n - 1)
            best = -INF
            for s in range(t + iv.lo, hi + 1):
                held = min((_naive_rob(a, tr, k) for k in range(t, s)), default=INF)
                best = max(best, min(_naive_rob(b, tr, s), held))
            return best
    raise AssertionError(f)


@settings(max_examples=300, deadline=None)
@given(all_formulas(max_leaves=8), traces(max_len=9))
def test_batched_evaluator_equals_the_naive_definition(f: Formula, tr: dict[str, np.ndarray]) -> None:
    got = robustness_signal(f, tr)[0]
    n = len(tr["x"])
    want = [_naive_rob(f, tr, t) for t in range(n)]
    assert got.tolist() == want


@settings(max_examples=200, deadline=None)
@given(all_formulas(), traces())
def test_negation_negates_robustness_and_verdict(f: Formula, tr: dict[str, np.ndarray]) -> None:
    assert np.array_equal(robustness_signal(Not(f), tr), -robustness_signal(f, tr))
    assert np.array_equal(satisfaction_signal(Not(f), tr), ~satisfaction_signal(f, tr))


@settings(max_examples=200, deadline=None)
@given(all_formulas(max_leaves=6), traces(), st.sampled_from(["G", "F"]), intervals())
def test_always_eventually_duality(f: Formula, tr: dict[str, np.ndarray], op: str, iv: Interval) -> None:
    lhs: Formula
    if op == "G":
        lhs, rhs = Always(f, iv), Not(Eventually(Not(f), iv))
    else:
        lhs, rhs = Eventually(f, iv), Not(Always(Not(f), iv))
    assert np.array_equal(robustness_signal(lhs, tr), robustness_signal(rhs, tr))
    assert np.array_equal(satisfaction_signal(lhs, tr), satisfaction_signal(rhs, tr))


@settings(max_examples=300, deadline=None)
@given(all_formulas(equivalences=False), traces())
def test_nonzero_robustness_agrees_with_the_verdict(f: Formula, tr: dict[str, np.ndarray]) -> None:
    r = robustness_signal(f, tr)
    s = satisfaction_signal(f, tr)
    assert not np.any((r > 0) & ~s)
    assert not np.any((r < 0) & s)


@settings(max_examples=100, deadline=None)
@given(all_formulas(), traces(n=7, max_len=12))
def test_batched_equals_one_at_a_time(f: Formula, tr: dict[str, np.ndarray]) -> None:
    batch_r = robustness(f, tr)
    batch_s = satisfied(f, tr)
    for i in range(7):
        one = {k: v[i] for k, v in tr.items()}
        v = evaluate(f, one)
        assert v.robustness == batch_r[i]
        assert v.satisfied == batch_s[i]


@settings(max_examples=300, deadline=None)
@given(
    st.integers(1, 5),
    st.integers(1, 70),
    st.integers(0, 12),
    st.one_of(st.none(), st.integers(0, 80)),
    st.booleans(),
    st.integers(0, 2**32 - 1),
)
def test_fast_window_equals_naive(
    n: int, t: int, lo: int, width: int | None, use_max: bool, seed: int
) -> None:
    x = np.random.default_rng(seed).integers(-5, 6, size=(n, t)).astype(float)
    hi = None if width is None else lo + width
    identity = -INF if use_max else INF
    x = x.T  # the kernels are time-major: (T, N)
    fast = window_reduce(x, lo, hi, use_max=use_max, identity=identity)
    slow = naive_window_reduce(x, lo, hi, use_max=use_max, identity=identity)
    assert np.array_equal(fast, slow)
    fb = window_reduce(x > 0, lo, hi, use_max=use_max, identity=not use_max)
    sb = naive_window_reduce(x > 0, lo, hi, use_max=use_max, identity=not use_max)
    assert np.array_equal(fb, sb)


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 4), st.integers(1, 300), st.integers(0, 2**32 - 1))
def test_until_scan_equals_backward_recursion(n: int, t: int, seed: int) -> None:
    """Long traces take the parallel clamp scan; short ones the dense form; both are exact."""
    rng = np.random.default_rng(seed)
    phi = rng.integers(-4, 5, size=(n, t)).astype(float)
    psi = rng.integers(-4, 5, size=(n, t)).astype(float)
    phi, psi = phi.T, psi.T  # time-major
    want = np.empty((t, n))
    nxt = np.full(n, -INF)
    for s in range(t - 1, -1, -1):
        nxt = np.maximum(psi[s], np.minimum(phi[s], nxt))
        want[s] = nxt
    assert np.array_equal(until_unbounded(phi, psi), want)
    assert np.array_equal(until_unbounded(phi > 0, psi > 0), want > 0)


def test_shared_subformulas_are_evaluated_once() -> None:
    goal = parse("x = 3 ∧ y = 4")
    f = And((Eventually(goal), Always(Not(goal))))
    m = Monitor(f)
    # x = 3, y = 4, their ∧, F, ¬, G and the root ∧: the goal is computed once, not twice.
    assert len(m.run({"x": [3], "y": [4]}, boolean=True)) == 7
    assert m.slot(goal) == m.slot(parse("x = 3 ∧ y = 4"))


def test_monitor_matches_the_functions() -> None:
    f = parse("G[0,3](x <= 2) ∧ F[1,3](x = 2)")
    tr = {"x": np.array([[0, 1, 2, 2], [0, 0, 0, 3]], dtype=float)}
    m = Monitor(f)
    assert np.array_equal(m.robustness(tr), robustness(f, tr))
    assert np.array_equal(m.satisfied(tr), satisfied(f, tr))
    with pytest.raises(KeyError, match="not a subformula"):
        m.slot(parse("z > 0"))


def test_constant_only_comparisons() -> None:
    assert evaluate(parse("1 < 2"), {}).satisfied
    assert evaluate(Compare(CmpOp.EQ, Const(1), Const(1)), {}).robustness == 0
    assert evaluate(parse("abs(-3) - 2 * 2 < -(0.5)"), {}) == Verdict(True, 0.5)  # -1 < -0.5
    # A constant-only atom beside a signal one broadcasts over the batch.
    assert robustness_signal(parse("x > 0 ∧ 2 * 3 > 5"), {"x": [3.0, 0.5]}).tolist() == [[1.0, 0.5]]


@settings(max_examples=300, deadline=None)
@given(all_formulas(), traces(n=3, max_len=12))
def test_evaluating_at_one_step_equals_the_full_signal(f: Formula, tr: dict[str, np.ndarray]) -> None:
    """At one step, operators reduce over their windows instead of sliding: same numbers."""
    full_r = robustness_signal(f, tr)
    full_s = satisfaction_signal(f, tr)
    for t in range(full_r.shape[1]):
        assert np.array_equal(robustness(f, tr, t=t), full_r[:, t])
        assert np.array_equal(satisfied(f, tr, t=t), full_s[:, t])


@settings(max_examples=60, deadline=None)
@given(all_formulas(max_leaves=8), traces(n=9, max_len=10))
def test_large_batches_evaluated_in_slices_give_the_same_numbers(
    f: Formula, tr: dict[str, np.ndarray]
) -> None:
    _same_in_slices(f, tr)


def _same_in_slices(f: Formula, tr: dict[str, np.ndarray] | Batch) -> None:
    import safenet_core.stl.semantics as semantics

    whole_r, whole_s = robustness(f, tr), satisfied(f, tr)
    saved = semantics._CHUNK_VALUES, semantics._MIN_CHUNK_TRACES
    semantics._CHUNK_VALUES, semantics._MIN_CHUNK_TRACES = 16, 1  # slices of one or a few traces
    try:
        assert np.array_equal(robustness(f, tr), whole_r)
        assert np.array_equal(satisfied(f, tr), whole_s)
    finally:
        semantics._CHUNK_VALUES, semantics._MIN_CHUNK_TRACES = saved


def test_long_windows_at_one_step_equal_the_full_signal() -> None:
    """Long, narrow windows take a transposed reduction; it must give the same numbers."""
    rng = np.random.default_rng(3)
    tr = {"x": rng.integers(-3, 4, (5, 300)).astype(float), "y": rng.integers(-3, 4, (5, 300)).astype(float)}
    f = parse("G[0,299](x ≥ -2 ∧ ¬(x = 1 ∧ y = 1)) ∧ F[20,250](x = 3) ∧ (y < 3) U[5,200] (x = -3)")
    assert np.array_equal(robustness(f, tr), robustness_signal(f, tr)[:, 0])
    assert np.array_equal(satisfied(f, tr), satisfaction_signal(f, tr)[:, 0])


@st.composite
def ragged(draw: st.DrawFn, n: int = 6, max_len: int = 12) -> list[dict[str, np.ndarray]]:
    """Single traces of different lengths (at least one step each)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lengths = [draw(st.integers(1, max_len)) for _ in range(n)]
    return [{s: rng.integers(-3, 4, size=k).astype(float) for s in ("x", "y")} for k in lengths]


@settings(max_examples=300, deadline=None)
@given(all_formulas(), ragged())
def test_traces_of_several_lengths_in_one_batch_equal_each_alone(
    f: Formula, trs: list[dict[str, np.ndarray]]
) -> None:
    """A temporal operator never reads past a trace's own end: every window, `X` and `U` is cut
    where the trace ends, exactly as when it is evaluated alone (bit for bit, -0.0 included)."""
    batch = stack_traces(trs)
    lengths = [len(t["x"]) for t in trs]
    assert batch.length == max(lengths)
    for t in range(min(lengths)):
        r, s = robustness(f, batch, t=t), satisfied(f, batch, t=t)
        for i, one in enumerate(trs):
            alone_r, alone_s = robustness(f, one, t=t)[0], satisfied(f, one, t=t)[0]
            assert r[i] == alone_r and math.copysign(1, r[i]) == math.copysign(1, alone_r), (i, t)
            assert s[i] == alone_s, (i, t)


@settings(max_examples=40, deadline=None)
@given(all_formulas(max_leaves=8), ragged(n=9, max_len=10))
def test_several_lengths_in_slices_give_the_same_numbers(
    f: Formula, trs: list[dict[str, np.ndarray]]
) -> None:
    _same_in_slices(f, stack_traces(trs))


def test_stacked_traces_refuse_what_they_cannot_answer() -> None:
    f = parse("G(x > 0) ∧ F[0,2](y = 1)")
    batch = stack_traces([{"x": [1, 2, 3], "y": [1, 0, 0]}, {"x": [1], "y": [0]}])
    assert batch.lengths is not None and batch.lengths.tolist() == [3, 1]
    assert satisfied(f, batch).tolist() == [True, False]
    assert robustness(f, batch).tolist() == [0.0, -1.0]
    with pytest.raises(TraceError, match=r"step t=1 is outside trace 1 \(steps 0..0\)"):
        robustness(f, batch, t=1)
    with pytest.raises(TraceError, match="one length"):
        robustness_signal(f, batch)
    with pytest.raises(TraceError, match="one length"):
        Monitor(f).run(batch, boolean=True)
    with pytest.raises(TraceError, match="no traces"):
        stack_traces([])
    with pytest.raises(TraceError, match=r"trace 1: signal 'y' has shape 1 steps but 'x' has 2 steps"):
        stack_traces([{"x": [1], "y": [0]}, {"x": [1, 2], "y": [0]}])
    with pytest.raises(TraceError, match="trace 0: traces must have at least one step"):
        stack_traces([{"x": [], "y": []}])
    with pytest.raises(TraceError, match=r"trace 1: the trace has no signal 'y'"):
        stack_traces([{"x": [1], "y": [0]}, {"x": [1]}])
    # Traces of one length make an ordinary batch.
    assert stack_traces([{"x": [1, 2]}, {"x": [3, 4]}]).lengths is None
