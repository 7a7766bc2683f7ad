"""Prefix (three-valued) monitoring: sound against the full semantics on every completion, exact on
complete traces, and hand-checked cases for every operator, the trace length and the bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from stl_strategies import SIGNALS, formulas, traces

from safenet_core.errors import ConfigError, FormulaError, TraceError
from safenet_core.stl import Formula, parse, satisfied
from safenet_core.stl.online import (
    Domain,
    PrefixMonitor,
    ValueRange,
    ValueSet,
    prefix_status,
    prefix_statuses,
)

# --------------------------------------------------------------------------- the property

# How the unknown samples may be bounded in the property: no bound, the strategies' value range,
# the same as a finite set, a tighter set, and one domain per step.
_BOUNDS: dict[str, dict[str, Domain | list[Domain]] | None] = {
    "none": None,
    "range": {s: ValueRange(-3, 3) for s in SIGNALS},
    "set": {s: ValueSet(tuple(range(-3, 4))) for s in SIGNALS},
    "small": {s: ValueSet((-1, 0, 2)) for s in SIGNALS},
    "per-step": {"x": [ValueSet((0,)), ValueRange(-1, 1), ValueSet((1, 3))], "y": ValueRange(0, 2)},
}


def _sample(rng: np.random.Generator, domain: Domain, size: int) -> np.ndarray:
    """Random values of a domain, its ends included."""
    if isinstance(domain, ValueSet):
        return rng.choice(np.array(domain.values), size=size)
    lo = domain.lo if math.isfinite(domain.lo) else -6.0
    hi = domain.hi if math.isfinite(domain.hi) else 6.0
    values = rng.integers(math.floor(lo), math.ceil(hi) + 1, size=size).astype(float)
    values = np.clip(values, lo, hi)
    if not math.isfinite(domain.lo) and not math.isfinite(domain.hi):
        # Now and then a value far away or between the integers.
        odd = rng.random(size) < 0.1
        values[odd] = rng.choice([-1e9, 1e9, 0.5, -2.5], size=int(odd.sum()))
    return values


def _completions(
    rng: np.random.Generator,
    prefix: dict[str, np.ndarray],
    length: int,
    bounds: dict[str, Domain | list[Domain]] | None,
    n: int,
) -> dict[str, np.ndarray]:
    """n random completions of a prefix to ``length`` steps, within the bounds."""
    out = {}
    for s in SIGNALS:
        known = prefix.get(s, np.empty(0))[:length]
        raw = (bounds or {}).get(s, ValueRange())
        seq = [raw] if isinstance(raw, ValueRange | ValueSet) else list(raw)
        cols = [np.full(n, v) for v in known]
        for t in range(len(known), length):
            cols.append(_sample(rng, seq[min(t - len(known), len(seq) - 1)], n))
        out[s] = np.stack(cols, axis=1)
    return out


@settings(max_examples=600, deadline=None)
@given(
    formulas(max_leaves=8, arithmetic=True, propositions=True, equivalences=True),
    traces(min_len=1, max_len=12),
    st.data(),
)
def test_a_decided_prefix_agrees_with_every_completion(
    f: Formula, full: dict[str, np.ndarray], data: st.DataObject
) -> None:
    n_steps = len(full["x"])
    kx = data.draw(st.integers(0, n_steps), label="known x")
    ky = data.draw(st.one_of(st.just(kx), st.integers(0, n_steps)), label="known y")
    bounds_name = data.draw(st.sampled_from(sorted(_BOUNDS)), label="bounds")
    bounds = _BOUNDS[bounds_name]
    k = max(kx, ky, 1)
    length_kind = data.draw(st.sampled_from(["exact", "open", "range"]), label="length")
    if length_kind == "exact":
        length: int | tuple[int, int | None] = n_steps
        lengths = [n_steps]
    elif length_kind == "open":
        length = (k, None)
        # Short, middling and far longer than any window, so that the horizon is exercised.
        lengths = sorted({k, k + 1, n_steps, k + 7, k + 25, k + 90})
    else:
        hi = k + data.draw(st.integers(0, 6))
        length = (k, hi)
        lengths = list(range(k, hi + 1))
    prefix = {"x": full["x"][:kx], "y": full["y"][:ky]}
    status = prefix_status(f, prefix, length=length, bounds=bounds)
    if status == "open":
        return
    want = status == "satisfied"
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="seed"))
    for m in lengths:
        batch = _completions(rng, prefix, m, bounds, 48)
        got = satisfied(f, batch)
        assert (got == want).all(), (status, m, {s: v[~(got == want)][0].tolist() for s, v in batch.items()})
    # The drawn trace itself is a completion when it lies within the bounds.
    if bounds_name in ("none", "range", "set") and n_steps in lengths:
        assert bool(satisfied(f, full)[0]) == want


@settings(max_examples=300, deadline=None)
@given(
    formulas(max_leaves=10, arithmetic=True, propositions=True, equivalences=True),
    traces(min_len=1, max_len=14),
)
def test_a_complete_trace_is_decided_as_the_semantics_decides_it(
    f: Formula, full: dict[str, np.ndarray]
) -> None:
    want = "satisfied" if satisfied(f, full)[0] else "violated"
    assert prefix_status(f, full, length=len(full["x"])) == want


@settings(max_examples=200, deadline=None)
@given(st.lists(formulas(max_leaves=6), min_size=1, max_size=6), traces(min_len=1, max_len=10), st.data())
def test_the_batch_form_is_the_single_form_of_each(
    fs: list[Formula], full: dict[str, np.ndarray], data: st.DataObject
) -> None:
    k = data.draw(st.integers(0, len(full["x"])))
    prefix = {s: v[:k] for s, v in full.items()}
    bounds: dict[str, Domain] = {"x": ValueRange(-3, 3), "y": ValueSet((0, 1))}
    batch = prefix_statuses(fs, prefix, bounds=bounds, length=(k, k + 5))
    assert batch == tuple(prefix_status(f, prefix, bounds=bounds, length=(k, k + 5)) for f in fs)


# --------------------------------------------------------------------------- hand-checked


def status(text: str, length: int | tuple[int, int | None] | None = None, bounds=None, **known) -> str:  # type: ignore[no-untyped-def]
    return prefix_status(parse(text), known, length=length, bounds=bounds)


def test_always_is_violated_at_the_first_bad_sample_and_open_until_then() -> None:
    assert status("G[0,5](x > 0)", x=[]) == "open"
    assert status("G[0,5](x > 0)", x=[1, 2, 3]) == "open"
    assert status("G[0,5](x > 0)", x=[1, 2, 0]) == "violated"
    assert status("G[0,5](x > 0)", x=[1, 2, 3, 4, 5, 6]) == "satisfied"
    # The window is cut at the end of the trace: a trace that may stop now satisfies it so far.
    assert status("G[0,5](x > 0)", length=3, x=[1, 2, 3]) == "satisfied"
    assert status("G[0,5](x > 0)", length=(3, 4), x=[1, 2, 3]) == "open"
    assert status("G[2,5](x > 0)", length=(1, 2), x=[0]) == "satisfied"  # the window lies past the end


def test_eventually_is_satisfied_when_hit_and_violated_when_the_window_has_passed() -> None:
    assert status("F[0,5](x > 3)", x=[0, 4]) == "satisfied"
    assert status("F[0,5](x > 3)", x=[0, 1]) == "open"
    assert status("F[0,5](x > 3)", x=[0, 1, 2, 3, 3, 0]) == "violated"
    assert status("F[0,5](x > 3)", length=2, x=[0, 1]) == "violated"  # no more steps to come
    assert status("F[6,9](x > 3)", length=(1, 6), x=[9]) == "violated"  # the window starts past the end
    assert status("F(x > 3)", x=[0, 1, 2]) == "open"


def test_until_needs_its_left_side_up_to_the_goal() -> None:
    assert status("(x = 0) U (y = 1)", x=[0, 0, 5], y=[0, 1, 0]) == "satisfied"
    assert status("(x = 0) U (y = 1)", x=[0, 5], y=[0, 0]) == "violated"  # left side broke first
    assert status("(x = 0) U (y = 1)", x=[0, 0], y=[0, 0]) == "open"
    assert status("(x = 0) U[0,2] (y = 1)", x=[0, 0, 0], y=[0, 0, 0]) == "violated"  # window gone
    assert status("(x = 0) U[2,4] (y = 1)", x=[0, 0, 7], y=[1, 1, 1]) == "satisfied"  # goal at step 2
    assert status("(x = 0) U[2,4] (y = 1)", x=[0, 9], y=[1, 1]) == "violated"  # left broke before 2
    assert status("(x = 0) U (y = 1)", length=(2, None), x=[0, 0], y=[0, 0]) == "open"
    assert status("(x = 0) U (y = 1)", length=2, x=[0, 0], y=[0, 0]) == "violated"


def test_next_is_true_at_the_last_step() -> None:
    assert status("X(x > 0)", x=[0, 1]) == "satisfied"
    assert status("X(x > 0)", x=[0, 0]) == "violated"
    assert status("X(x > 0)", x=[0]) == "open"  # the trace may end here (true) or go on (unknown)
    assert status("X(x > 0)", length=1, x=[0]) == "satisfied"
    assert status("X(x > 0)", length=(2, None), x=[0], bounds={"x": ValueRange(-5, 0)}) == "violated"


def test_nested_operators() -> None:
    # Every step up to 4 must see x = 1 within the next two steps.
    f = "G[0,4] F[0,2](x = 1)"
    assert status(f, x=[1, 0, 0]) == "open"
    assert status(f, x=[1, 0, 0, 0]) == "violated"  # step 1 sees no 1 in steps 1..3
    assert status(f, x=[0, 1, 0, 1, 0, 1, 0]) == "satisfied"  # steps 0..4 all see one in time
    assert status("F[0,3] G[0,2](x > 0)", x=[0, 1, 1, 1]) == "satisfied"
    assert status("¬F[0,3](x > 5)", x=[0, 9]) == "violated"
    assert status("(x > 0) → F[1,2](y > 0)", x=[0], y=[]) == "satisfied"  # false premise
    assert status("(x > 0) → F[1,2](y > 0)", x=[1], y=[0, 0, 0]) == "violated"


def test_bounds_decide_what_an_unbounded_sample_leaves_open() -> None:
    assert status("G[0,5](x > 0)", x=[1, 2]) == "open"
    assert status("G[0,5](x > 0)", x=[1, 2], bounds={"x": ValueRange(1, 9)}) == "satisfied"
    assert status("F[0,5](x > 3)", x=[0], bounds={"x": ValueRange(-9, 3)}) == "violated"
    # A finite set is compared value by value: 3 is not among the possible values.
    assert status("F[1,3](x = 3)", x=[0], bounds={"x": ValueSet((0, 2, 4))}) == "violated"
    assert status("F[1,3](x = 3)", x=[0], bounds={"x": ValueRange(0, 4)}) == "open"
    # One domain per unknown step, the last repeating.
    per_step = {"x": [ValueSet((0,)), ValueSet((5,))]}
    assert status("F[1,1](x = 0) ∧ G[2,6](x = 5)", x=[9], bounds=per_step, length=(2, None)) == "satisfied"
    assert status("F[1,1](x = 0) ∧ G[2,6](x = 5)", x=[9], bounds=per_step) == "open"  # may end at 1 step
    # Two unknown signals: their ranges decide `x < y` when they do not overlap.
    assert status("G[0,3](x < y)", bounds={"x": ValueRange(0, 1), "y": ValueRange(2, 3)}) == "satisfied"
    assert status("G[0,3](x < y)", bounds={"x": ValueRange(0, 2), "y": ValueRange(2, 3)}) == "open"


def test_arithmetic_terms_are_bounded_by_interval_arithmetic() -> None:
    near = {"x": ValueRange(0, 2), "y": ValueRange(5, 6)}
    assert status("G[0,4](abs(x - y) >= 3)", bounds=near) == "satisfied"
    assert status("G[0,4](abs(x - y) >= 4)", bounds=near) == "open"
    assert status("F[0,4](x + y > 8.5)", bounds=near) == "violated"
    assert status("G[0,4](-2 * x <= 0)", bounds=near) == "satisfied"
    assert status("abs(x - y) + abs(x - 1) < 1", x=[1], y=[1.5], length=1) == "satisfied"
    # 0·x on an unbounded x: ∞ is a possible value and 0·∞ is NaN, so it stays undecided.
    assert status("0 * x < 1", x=[]) == "open"
    assert status("0 * x < 1", x=[3]) == "satisfied"


def test_bare_signals_and_equivalences() -> None:
    assert status("G[0,2] x", x=[1, 2, 0.5]) == "satisfied"  # a bare signal holds where it is > 0
    assert status("G[0,2] x", x=[1, 0]) == "violated"
    assert status("x U y", x=[1, 1], y=[0, 3]) == "satisfied"
    assert status("(x > 0) ⇔ (y > 0)", x=[1], y=[2]) == "satisfied"
    assert status("(x > 0) ⇔ (y > 0)", x=[1], y=[]) == "open"
    assert status("(x > 0) ⇔ (y > 0)", x=[1], bounds={"y": ValueRange(-5, 0)}) == "violated"
    assert status("(x > 0) ⊕ (y > 0)", x=[0], bounds={"y": ValueRange(1, 5)}) == "satisfied"
    assert status("F[0,3](x > 0) ⊕ G[0,3](y > 0)", x=[0, 5], y=[0]) == "satisfied"


def test_documented_incompleteness_stays_open() -> None:
    # Correlations between atoms are not tracked: these hold on every completion but stay open.
    assert status("(x > 0) ∨ (x <= 0)", x=[]) == "open"
    assert status("F[0,3](x > 0) ∨ G[0,3](x <= 0)", x=[]) == "open"


def test_unbounded_windows_are_decided_over_any_length() -> None:
    assert status("G(x >= 0)", bounds={"x": ValueRange(0, 9)}, x=[1, 2]) == "satisfied"
    assert status("F(x > 0)", bounds={"x": ValueRange(-9, 0)}, x=[0, 0], length=(2, None)) == "violated"
    assert status("F G (x > 0)", bounds={"x": ValueSet((1, 2))}, x=[0], length=(2, None)) == "satisfied"
    # A one-step trace violates `G F`, every longer one satisfies it.
    assert status("G F (x > 0)", bounds={"x": ValueSet((1, 2))}, x=[0]) == "open"
    assert status("G F (x > 0)", bounds={"x": ValueSet((1, 2))}, x=[0], length=(2, None)) == "satisfied"


def test_a_formula_without_signals_is_checked_on_one_step_as_in_the_semantics() -> None:
    assert status("F[1,1](true)", x=[1, 2, 3]) == "violated"
    assert status("true") == "satisfied"


def test_monitor_is_reusable_and_checks_its_input() -> None:
    mon = PrefixMonitor([parse("G[0,3](x > 0)"), parse("F[0,3](y = 1)")])
    assert mon.signals == frozenset({"x", "y"})
    assert mon.statuses({"x": [1, 1, 1, 1], "y": [0, 1]}) == ("satisfied", "satisfied")
    assert mon.statuses({"x": [0], "y": [0, 0, 0, 0]}) == ("violated", "violated")
    with pytest.raises(TraceError, match="NaN at step 1"):
        mon.statuses({"x": [1, math.nan]})
    with pytest.raises(ConfigError, match="`length` allows at most 2 steps"):
        mon.statuses({"x": [1, 1, 1]}, length=2)
    with pytest.raises(ConfigError, match="`length`"):
        mon.statuses({"x": [1]}, length=(4, 2))
    with pytest.raises(ConfigError, match="bounds"):
        mon.statuses({"x": [1]}, bounds={"x": (0, 1)})  # type: ignore[dict-item]
    with pytest.raises(ConfigError, match="above"):
        ValueRange(2, 1)
    with pytest.raises(ConfigError, match="one or more"):
        ValueSet(())
    with pytest.raises(FormulaError, match="does not know the formula node"):
        PrefixMonitor(object())  # type: ignore[arg-type]
