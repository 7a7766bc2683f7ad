"""Zero disagreements with RTAMT's discrete-time offline monitor on random formulas and traces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from stl_strategies import all_formulas, traces

from safenet_core.stl import Formula, robustness_signal
from safenet_core.stl.export import to_rtamt

rtamt = pytest.importorskip("rtamt", reason="the dev extra installs rtamt")


def rtamt_robustness(f: Formula, tr: dict[str, np.ndarray]) -> list[float]:
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in tr:
        spec.declare_var(name, "float")
    spec.spec = to_rtamt(f)
    spec.parse()
    data: dict[str, list[float]] = {k: [float(v) for v in vals] for k, vals in tr.items()}
    data["time"] = [float(t) for t in range(len(tr["x"]))]
    # RTAMT's ⇔/⊕ of two equal infinities is ∞ - ∞ = NaN; ours is 0 (see the semantics docs).
    return [0.0 if math.isnan(v) else float(v) for _, v in spec.evaluate(data)]


# RTAMT has no [a,∞) intervals and crashes on one-step traces, so those are left out here; the
# naive-definition property in test_semantics covers them.
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(all_formulas(allow_half_open=False, max_leaves=10), traces(min_len=2, max_len=16))
def test_robustness_agrees_with_rtamt_at_every_step(f: Formula, tr: dict[str, np.ndarray]) -> None:
    ours = robustness_signal(f, tr)[0].tolist()
    assert ours == rtamt_robustness(f, tr), to_rtamt(f)


def test_paper_specifications_agree_with_rtamt() -> None:
    from safenet_core.stl import parse

    rng = np.random.default_rng(7)
    path = parse(
        "G[0,20]((x ≥ 0 ∧ x ≤ 3 ∧ y ≥ 0 ∧ y ≤ 3) ∧ ¬(x = 2 ∧ y = 1)) ∧ F[8,10](x = 0 ∧ y = 1)"
        " ∧ G[0,7] ¬(x = 0 ∧ y = 1)"
    )
    for _ in range(20):
        tr = {"x": rng.integers(-1, 5, 21).astype(float), "y": rng.integers(-1, 5, 21).astype(float)}
        assert robustness_signal(path, tr)[0].tolist() == rtamt_robustness(path, tr)


def test_block_names_rtamt_reserves_are_renamed() -> None:
    from safenet_core.stl import parse
    from safenet_core.stl.export import rtamt_name

    f = parse("(H = 0) U (F ≠ 0) ∧ G[1,2](U = 0) ∧ F[1,1](A ≠ 0)")
    trace = {"H": [0, 0, 1, 1], "F": [0, 1, 1, 1], "U": [0, 0, 0, 2], "A": [0, 3, 3, 3]}
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in trace:
        spec.declare_var(rtamt_name(name), "float")
    spec.spec = to_rtamt(f)
    spec.parse()
    data = {rtamt_name(k): [float(v) for v in vals] for k, vals in trace.items()}
    data["time"] = [0.0, 1.0, 2.0, 3.0]
    theirs = [float(v) for _, v in spec.evaluate(data)]
    assert robustness_signal(f, trace)[0].tolist() == theirs
    assert "sig_F" in to_rtamt(f) and "sig_A" not in to_rtamt(f)


def test_propositions_iff_and_xor_agree_with_rtamt() -> None:
    from safenet_core.stl import parse

    f = parse("G[0,4](a ⇒ F[0,2] b) ∧ (a U[1,3] b) ∧ ((x > 0) ⇔ (y ≤ 1)) ∨ (a ⊕ G[0,2](x - y > 0))")
    rng = np.random.default_rng(5)
    for _ in range(20):
        tr = {
            "a": rng.integers(0, 2, 10).astype(float),  # Boolean signals, 0/1
            "b": rng.integers(0, 2, 10).astype(float),
            "x": rng.integers(-3, 4, 10).astype(float),
            "y": rng.integers(-3, 4, 10).astype(float),
        }
        assert robustness_signal(f, tr)[0].tolist() == rtamt_robustness(f, tr)


def test_a_bare_signal_has_rtamts_robustness_for_a_variable_in_formula_position() -> None:
    """to_rtamt writes `a > 0`; RTAMT's own reading of a bare `a` gives the same numbers."""
    from safenet_core.stl import parse

    tr = {"a": np.array([0.0, 1.0, 1.0, 0.0, 1.0]), "b": np.array([1.0, 0.0, 0.0, 1.0, 0.0])}
    for ours, theirs in [
        ("G a", "always(a)"),
        ("a U b", "a until b"),
        ("¬a ∨ X b", "(not a) or (next b)"),
        ("a ⇔ b", "a iff b"),
        ("a ⊕ b", "a xor b"),
    ]:
        spec = rtamt.StlDiscreteTimeOfflineSpecification()
        for name in tr:
            spec.declare_var(name, "float")
        spec.spec = theirs
        spec.parse()
        data: dict[str, list[float]] = {k: v.tolist() for k, v in tr.items()}
        data["time"] = [float(t) for t in range(5)]
        assert robustness_signal(parse(ours), tr)[0].tolist() == [float(v) for _, v in spec.evaluate(data)]


def test_collision_avoidance_of_two_robots_agrees_with_rtamt() -> None:
    from safenet_core.stl import parse

    f = parse("G[0,9](abs(x1 - x2) + abs(y1 - y2) >= 1) ∧ F[2,6](2 * x1 - x2 * 0.5 > -(y2) + 1)")
    assert "(abs((x1 - x2)) + abs((y1 - y2)))" in to_rtamt(f)
    rng = np.random.default_rng(11)
    for _ in range(20):
        tr = {s: rng.integers(-2, 3, 12).astype(float) for s in ("x1", "x2", "y1", "y2")}
        spec = rtamt.StlDiscreteTimeOfflineSpecification()
        for name in tr:
            spec.declare_var(name, "float")
        spec.spec = to_rtamt(f)
        spec.parse()
        data: dict[str, list[float]] = {k: v.tolist() for k, v in tr.items()}
        data["time"] = [float(t) for t in range(12)]
        assert robustness_signal(f, tr)[0].tolist() == [float(v) for _, v in spec.evaluate(data)]
