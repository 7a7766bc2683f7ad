"""Wilson intervals and exact McNemar tests against hand-computed values, plus their properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from safenet_core.errors import ConfigError
from safenet_core.scoring.stats import compare_paired, format_ci, mcnemar_exact, wilson_interval


def test_wilson_matches_the_closed_form_roots() -> None:
    # The Wilson bounds are the roots of (n + z²) p² − (2k + z²) p + k²/n = 0, solved here
    # independently of the implementation's center ± half form.
    z, k, n = 1.959963984540054, 351, 512
    a, b, c = n + z * z, -(2 * k + z * z), k * k / n
    d = math.sqrt(b * b - 4 * a * c)
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx((-b - d) / (2 * a), abs=1e-12)
    assert hi == pytest.approx((-b + d) / (2 * a), abs=1e-12)
    assert (round(lo, 4), round(hi, 4)) == (0.6441, 0.7243)


def test_wilson_values_of_the_issue() -> None:
    # The rerun of issue 15: SFT 338/512 is "66.0 % [61.8, 70.0]".
    assert format_ci(338, 512) == "66.0 % [61.8, 70.0]"
    assert format_ci(351, 512) == "68.6 % [64.4, 72.4]"


def test_wilson_edges() -> None:
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(3.8415 / 13.8415, abs=1e-4)  # z²/(n+z²)
    lo, hi = wilson_interval(10, 10)
    assert hi == 1.0 and lo == pytest.approx(10 / 13.8415, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    # A wider confidence gives a wider interval; 68.27 % is z = 1.
    assert wilson_interval(5, 10, confidence=0.99)[0] < wilson_interval(5, 10)[0]
    lo1, hi1 = wilson_interval(5, 10, confidence=0.6826894921370859)
    assert hi1 - lo1 == pytest.approx(2 * math.sqrt(0.25 / 10 + 1 / 400) / 1.1, abs=1e-9)


@pytest.mark.parametrize(("k", "n", "conf"), [(-1, 5, 0.95), (6, 5, 0.95), (1, -1, 0.95), (1, 5, 1.0)])
def test_wilson_refuses_bad_input(k: int, n: int, conf: float) -> None:
    with pytest.raises(ConfigError):
        wilson_interval(k, n, confidence=conf)


@given(st.integers(0, 2000).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_properties(kn: tuple[int, int]) -> None:
    k, n = kn
    lo, hi = wilson_interval(k, n)
    assert 0.0 <= lo <= hi <= 1.0
    if n:
        assert lo <= k / n <= hi
        # Symmetric: failures get the mirrored interval.
        lo2, hi2 = wilson_interval(n - k, n)
        assert lo2 == pytest.approx(1 - hi, abs=1e-12) and hi2 == pytest.approx(1 - lo, abs=1e-12)


def test_mcnemar_exact_sums_written_out() -> None:
    # b = 1, c = 5: n = 6, P(X <= 1) = (C(6,0) + C(6,1)) / 2^6 = 7/64, two-sided 14/64.
    assert mcnemar_exact(1, 5) == 14 / 64
    # 0 vs 6: 2 · 1/64.
    assert mcnemar_exact(0, 6) == 2 / 64
    # 2 vs 8: n = 10, (1 + 10 + 45) / 1024 · 2 = 112/1024.
    assert mcnemar_exact(8, 2) == 112 / 1024
    # Balanced or no flips: no evidence.
    assert mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(0, 0) == 1.0
    # 0 vs 1: 2 · 1/2 = 1.
    assert mcnemar_exact(0, 1) == 1.0
    with pytest.raises(ConfigError):
        mcnemar_exact(-1, 2)


@given(st.integers(0, 300), st.integers(0, 300))
def test_mcnemar_properties(b: int, c: int) -> None:
    p = mcnemar_exact(b, c)
    assert 0.0 <= p <= 1.0
    assert p == mcnemar_exact(c, b)
    # One more flip in the majority direction never makes the evidence weaker.
    if b >= c:
        assert mcnemar_exact(b + 1, c) <= p


def test_compare_paired_counts_and_verdicts() -> None:
    ids = [f"e{i}" for i in range(20)]
    a = {e: i < 10 for i, e in enumerate(ids)}  # safe on e0..e9
    b = {e: i < 2 or i >= 10 for i, e in enumerate(ids)}  # lost e2..e9, gained e10..e19
    cmp = compare_paired(a, b)
    assert (cmp.both, cmp.a_only, cmp.b_only, cmp.neither) == (2, 8, 10, 0)
    assert cmp.n == 20 and cmp.r_safe_a == 0.5 and cmp.r_safe_b == 0.6
    assert cmp.verdict == "no measurable difference" and cmp.p_value == mcnemar_exact(8, 10)
    better = compare_paired(dict.fromkeys(ids, False), dict.fromkeys(ids, True))
    assert better.b_only == 20 and better.verdict == "improves"
    assert better.p_value == 2 / 2**20
    worse = compare_paired(dict.fromkeys(ids, True), dict.fromkeys(ids, False))
    assert worse.verdict == "worsens" and worse.to_json()["verdict"] == "worsens"
    same = compare_paired(a, a)
    assert same.p_value == 1.0 and same.verdict == "no measurable difference"
    # alpha decides: 2/64 is significant at 0.05, not at 0.01.
    six = {f"e{i}": False for i in range(6)}
    assert compare_paired(six, dict.fromkeys(six, True)).verdict == "improves"
    assert compare_paired(six, dict.fromkeys(six, True), alpha=0.01).verdict == "no measurable difference"


def test_compare_paired_needs_the_same_environments() -> None:
    with pytest.raises(ConfigError, match="same environments: 1 only in the first"):
        compare_paired({"x": True, "y": False}, {"y": True})
