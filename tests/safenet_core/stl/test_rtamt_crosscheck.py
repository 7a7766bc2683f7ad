"""Zero disagreements with RTAMT's discrete-time offline monitor on random formulas and traces."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from stl_strategies import formulas, traces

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
    return [float(v) for _, v in spec.evaluate(data)]


# RTAMT has no [a,∞) intervals and crashes on one-step traces, so those are left out here; the
# naive-definition property in test_semantics covers them.
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(formulas(allow_half_open=False, max_leaves=10), traces(min_len=2, max_len=16))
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
