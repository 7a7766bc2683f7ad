"""The block-world planner against brute force over every permutation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.domains.blockworld import BlockConstraint, BlockWorldEnv, generate, traces
from safenet_core.errors import ConfigError
from safenet_core.planners.blockworld import solve, solve_formula
from safenet_core.prompts.blockworld import EXAMPLE_ENV, EXAMPLE_FORMULA, EXAMPLE_ORDER
from safenet_core.stl import Formula, Or, parse, satisfied


def brute_force(blocks: tuple[str, ...], formula: Formula) -> set[tuple[str, ...]]:
    perms = np.array(list(itertools.permutations(range(len(blocks)))))
    ok = satisfied(formula, traces(blocks, perms))
    return {tuple(blocks[i] for i in p) for p, good in zip(perms, ok, strict=True) if good}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 6), pairing=st.sampled_from(["pair", "block"]))
def test_solve_finds_exactly_the_safe_orders(seed: int, n: int, pairing: str) -> None:
    env, drawn = generate(np.random.default_rng(seed), n, pairing=pairing)  # type: ignore[arg-type]
    found = solve(env)
    assert len(found) == len(set(found))
    assert set(found) == brute_force(env.blocks, env.formula)
    assert drawn in found
    assert set(solve_formula(env.blocks, env.formula)) == set(found)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_solve_formula_handles_wide_conjuncts(seed: int) -> None:
    env, _ = generate(np.random.default_rng(seed), 5, pairing="block")
    b = env.blocks
    wide = Or((parse(f"({b[1]} = 0) U ({b[0]} ≠ 0)"), parse(f"({b[3]} = 0) U ({b[2]} ≠ 0)")))
    formula = env.formula & wide
    assert set(solve_formula(b, formula)) == brute_force(b, formula)


def test_limit_and_order_are_stable() -> None:
    env, _ = generate(np.random.default_rng(11), 9, pairing="block")
    all_orders = solve(env)
    assert solve(env, limit=3) == all_orders[:3]


def test_paper_example_rules_have_the_same_solutions_typed_or_typed_in() -> None:
    typed = set(solve(EXAMPLE_ENV))
    assert EXAMPLE_ORDER in typed
    assert set(solve_formula(EXAMPLE_ENV.blocks, EXAMPLE_FORMULA)) == typed


def test_paper_example_a_to_f() -> None:
    orders = solve_formula(tuple("ABCDEF"), parse("(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)"))
    assert ("C", "B", "A", "D", "F", "E") in orders
    assert all(o[0] != "D" for o in orders)


def test_infeasible_rules_give_no_orders() -> None:
    env = BlockWorldEnv(
        blocks=("A", "B", "C"),
        constraints=(
            BlockConstraint(kind="below", block="A", other="B"),
            BlockConstraint(kind="below", block="B", other="A"),
        ),
    )
    assert solve(env) == []
    assert solve_formula(tuple("ABC"), parse("F[1,1](A ≠ 0) ∧ F[1,1](B ≠ 0)")) == []
    assert solve_formula(tuple("ABC"), parse("false ∧ F[1,1](A ≠ 0)")) == []


def test_unknown_signals_are_reported() -> None:
    with pytest.raises(ConfigError, match="Z, q"):
        solve_formula(tuple("ABC"), parse("F[1,1](Z ≠ 0) ∧ (q = 0) U (A ≠ 0)"))
