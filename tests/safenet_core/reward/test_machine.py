"""The reward machine: Fig. 2's decomposition, the ordering guarantees, explanations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.errors import ConfigError
from safenet_core.reward import RewardConfig, RewardMachine, TRLReward, completion_text
from safenet_core.stl import parse

PAPER_BLOCKS = "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)"


def stack(order: str, blocks: str = "ABCDEF") -> dict[str, list[int]]:
    n = len(order)
    return {b: [order.index(b) + 1 if order.index(b) < t else 0 for t in range(n + 1)] for b in blocks}


def test_paper_example_is_safe_and_gets_r_up() -> None:
    m = RewardMachine(parse(PAPER_BLOCKS))
    r = m.score(stack("CBADFE"))
    assert r.satisfied and r.reward == m.r_up == 3.0
    assert [c.formula for c in r.constraints] == ["(A = 0) U (C ≠ 0)", "G[1,1](D = 0)", "(E = 0) U (D ≠ 0)"]
    assert all(c.satisfied for c in r.constraints)


def test_violated_sub_reward_is_replaced_by_r_lo() -> None:
    m = RewardMachine(parse(PAPER_BLOCKS), RewardConfig(r_lo=-5.0))
    r = m.score(stack("DCABEF"))  # D at the bottom violates G[1,1](D = 0) only
    assert not r.satisfied
    assert [c.satisfied for c in r.constraints] == [True, False, True]
    assert r.constraints[1].reward == -5.0
    assert r.reward == pytest.approx(sum(c.reward for c in r.constraints))
    assert r.constraints[1].first_violation == 1


def test_nested_top_level_conjunctions_are_flattened() -> None:
    m = RewardMachine(parse("(x > 0 ∧ y > 0) ∧ G(x < 5)"))
    assert m.texts == ("x > 0", "y > 0", "G(x < 5)")


def test_domain_may_supply_finer_sub_constraints() -> None:
    f = parse("G(x > 0 ∧ y > 0)")
    m = RewardMachine(f, constraints=[parse("G(x > 0)"), parse("G(y > 0)")])
    r = m.score({"x": [1, 1], "y": [1, -1]})
    assert [c.satisfied for c in r.constraints] == [True, False]
    assert r.constraints[1].first_violation == 1


def test_explanations_for_g_f_and_u() -> None:
    m = RewardMachine(parse("G[0,5](x < 3) ∧ F[2,4](x = 2) ∧ (y = 0) U (x ≠ 0) ∧ F[10,12](x = 9)"))
    r = m.score({"x": [0, 1, 2, 3, 3], "y": [0, 0, 0, 0, 0]})
    g, f, u, late = r.constraints
    assert (g.satisfied, g.first_violation, g.window) == (False, 3, (0, 4))
    assert (f.satisfied, f.window, f.witness) == (True, (2, 4), 2)
    assert (u.satisfied, u.witness) == (True, 1)
    assert (late.satisfied, late.window, late.robustness) == (False, None, -math.inf)
    assert r.to_json()["constraints"][3]["robustness"] == "-inf"


def test_until_failure_names_the_step_where_the_hold_broke() -> None:
    m = RewardMachine(parse("(y = 0) U (x ≠ 0)"))
    r = m.score({"x": [0, 0, 0, 1], "y": [0, 0, 1, 1]})
    assert not r.satisfied and r.constraints[0].first_violation == 2


def test_batched_rewards_equal_scores() -> None:
    m = RewardMachine(parse(PAPER_BLOCKS))
    rng = np.random.default_rng(0)
    orders = ["".join(rng.permutation(list("ABCDEF"))) for _ in range(50)]
    traces = [stack(o) for o in orders]
    batch = {b: np.array([t[b] for t in traces]) for b in "ABCDEF"}
    rewards, ok = m.rewards(batch)
    for i, tr in enumerate(traces):
        s = m.score(tr)
        assert rewards[i] == pytest.approx(s.reward)
        assert ok[i] == s.satisfied
    # The Boolean verdict alone agrees with both, on a batch with safe and unsafe traces.
    satisfied = m.satisfied(batch)
    assert satisfied.shape == (50,) and satisfied.dtype == bool
    assert (satisfied == ok).all() and 0 < satisfied.sum() < 50


def test_config_is_validated_with_the_option_named() -> None:
    with pytest.raises(ConfigError, match="`r_lo`"):
        RewardConfig(r_lo=0.5)
    with pytest.raises(ConfigError, match="`scale`"):
        RewardConfig(scale=0)
    with pytest.raises(ConfigError, match="`shaping`"):
        RewardConfig(shaping="cubic")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"`r_up`=1\.0 must exceed"):
        RewardMachine(parse(PAPER_BLOCKS), RewardConfig(r_up=1.0))


def test_score_refuses_a_batch() -> None:
    with pytest.raises(ConfigError, match="one trajectory"):
        RewardMachine(parse("x > 0")).score({"x": [[1], [2]]})


@settings(max_examples=200, deadline=None)
@given(
    st.integers(2, 6),
    st.lists(st.floats(0, 50), min_size=12, max_size=12),
    st.sampled_from(["tanh", "clip", "zero"]),
    st.floats(-10, -0.01),
)
def test_safe_beats_unsafe_and_more_violations_score_lower(m_count, rhos, shaping, r_lo) -> None:  # type: ignore[no-untyped-def]
    """The documented guarantees, for any robustness values and any valid configuration."""
    # One atom per sub-constraint: robustness ρ_i = x_i, violated when x_i < 0 (ρ < 0).
    f = parse(" ∧ ".join(f"x{i} >= 0" for i in range(m_count)))
    machine = RewardMachine(f, RewardConfig(r_lo=r_lo, shaping=shaping))
    values = np.array(rhos[:m_count])
    safe = machine.score({f"x{i}": [values[i]] for i in range(m_count)}).reward
    prev = safe
    for k in range(1, m_count + 1):
        worse = values.copy()
        worse[:k] = -1.0 - worse[:k]  # violate the first k, keep the others' robustness
        r = machine.score({f"x{i}": [worse[i]] for i in range(m_count)}).reward
        assert r < safe
        assert r < prev
        prev = r
    # And the best possible unsafe trajectory is still below r_up.
    best_unsafe = [1e9] * (m_count - 1) + [-1e-9]
    assert machine.score({f"x{i}": [v] for i, v in enumerate(best_unsafe)}).reward < machine.r_up


def test_trl_reward_signature_and_ordering() -> None:
    spec = parse("F[1,3](x = 2) ∧ G(x ≥ 0)")

    def decode(text: str, row: dict) -> tuple:
        assert row["spec"] == "ignored-by-decode-here"
        if not text.startswith("["):
            return spec, None
        return spec, {"x": [float(v) for v in text.strip("[]").split(",")]}

    reward = TRLReward(decode)
    out = reward(
        ["[0,1,2]", "[0,1,1]", "prose", [{"role": "assistant", "content": "[0,2,2]"}]],
        spec=["ignored-by-decode-here"] * 4,
    )
    safe, unsafe, invalid, chat = out
    assert safe == chat == 2.0
    assert invalid < unsafe < safe
    assert invalid == 3 * -1.0
    assert reward.__name__ == "safenet_stl_reward"
    assert completion_text([{"role": "assistant", "content": "hi"}]) == "hi"


@settings(max_examples=60, deadline=None)
@given(st.permutations("ABCDEF"))
def test_violations_count_and_sum_what_score_explains(order: list[str]) -> None:
    m = RewardMachine(parse(PAPER_BLOCKS))
    trace = stack("".join(order))
    violated, margin = m.violations({k: np.array([v]) for k, v in trace.items()})
    explained = m.score(trace).violated
    assert violated.tolist() == [len(explained)]
    assert margin.tolist() == [pytest.approx(sum(c.robustness for c in explained))]
    assert margin[0] <= 0
