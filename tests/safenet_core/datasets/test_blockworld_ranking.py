"""Issue 11, defect 8: block world's unsafe>unsafe DPO pairs are ranked by rules and time, not height.

The reward machine's tanh shaping scores satisfied sub-constraints by robustness, and on the
block-world trace the robustness of ``X ≠ 0`` is X's position. Ranking unsafe orders by that
total prefers a plan because some block ends up higher. The builder ranks them by
:func:`~safenet_core.datasets.blockworld.rank_orders` instead: fewer violated rules, then how many
steps the violating blocks are off.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from safenet_core.datasets import build
from safenet_core.datasets.blockworld import (
    BlockWorldDataConfig,
    clock_formula,
    clock_traces,
    rank_orders,
)
from safenet_core.datasets.common import Trajectory, pairs
from safenet_core.domains import blockworld as bw
from safenet_core.domains.common import iter_jsonl
from safenet_core.prompts.blockworld import BlockPromptVariant, parse_order, render_answer
from safenet_core.stl import parse
from safenet_core.tasks.blockworld import BLOCKWORLD

C = bw.BlockConstraint


def _unsafe(env: bw.BlockWorldEnv, order: tuple[str, ...]) -> Trajectory:
    """An unsafe answer as the builder makes it: the machine's reward, and the builder's rank."""
    result = bw.reward_machine(env).score(bw.trace(env.blocks, order))
    assert not result.satisfied
    return Trajectory(
        render_answer(order, BlockPromptVariant()),
        "unsafe",
        result.reward,
        "test",
        rank_orders(env, [order])[0],
    )


def _violations(env: bw.BlockWorldEnv, order: tuple[str, ...]) -> int:
    return len(bw.reward_machine(env).score(bw.trace(env.blocks, order)).violated)


def test_equal_violations_are_not_ranked_by_a_blocks_height() -> None:
    # C must be at the bottom; A below position 3. Both orders place C at 3 (two steps late) and
    # satisfy A's rule; they differ only in A's height, which the shaping rewards.
    env = bw.BlockWorldEnv(
        blocks=("A", "B", "C"),
        constraints=(C(kind="equal", block="C", position=1), C(kind="less", block="A", position=3)),
    )
    low, high = _unsafe(env, ("A", "B", "C")), _unsafe(env, ("B", "A", "C"))
    assert high.reward is not None and low.reward is not None and high.reward > low.reward
    assert [k for k, _, _ in pairs([low, high])] == []


def test_equal_violations_rank_by_how_many_steps_they_miss() -> None:
    env = bw.BlockWorldEnv(
        blocks=("A", "B", "C"),
        constraints=(C(kind="equal", block="C", position=1), C(kind="less", block="A", position=3)),
    )
    two_late, one_late = _unsafe(env, ("A", "B", "C")), _unsafe(env, ("A", "C", "B"))
    assert two_late.reward == one_late.reward  # the reward cannot tell them apart
    assert [(k, c.text, r.text) for k, c, r in pairs([two_late, one_late])] == [
        ("unsafe>unsafe", one_late.text, two_late.text)
    ]


def test_fewer_violations_rank_first() -> None:
    # g below 4, j not at 3, n below j, t above g.
    env = bw.BlockWorldEnv(
        blocks=("g", "j", "n", "t"),
        constraints=(
            C(kind="less", block="g", position=4),
            C(kind="unequal", block="j", position=3, other="t"),
            C(kind="below", block="n", other="j"),
            C(kind="above", block="t", other="g"),
        ),
    )
    one, two = ("g", "n", "j", "t"), ("t", "j", "g", "n")
    assert (_violations(env, one), _violations(env, two)) == (1, 2)
    a, b = _unsafe(env, one), _unsafe(env, two)
    assert a.reward is not None and b.reward is not None and b.reward > a.reward  # the shaping's view
    assert [(k, c.text) for k, c, _ in pairs([b, a])] == [("unsafe>unsafe", a.text)]


@pytest.mark.parametrize(
    ("constraint", "position", "margin"),
    [
        (C(kind="less", block="A", position=3), 3, -0.5),  # one step late
        (C(kind="less", block="A", position=3), 5, -2.5),  # three steps late
        (C(kind="greater", block="A", position=3), 3, -0.5),  # one step early
        (C(kind="greater", block="A", position=3), 1, -2.5),
        (C(kind="equal", block="A", position=3), 5, -1.5),
        (C(kind="unequal", block="A", position=3), 3, -0.5),
    ],
)
def test_the_margin_counts_steps(constraint: bw.BlockConstraint, position: int, margin: float) -> None:
    env = bw.BlockWorldEnv(blocks=("A", "B", "C", "D", "E"), constraints=(constraint,))
    rest = iter(("B", "C", "D", "E"))
    order = tuple("A" if i == position else next(rest) for i in range(1, 6))
    assert rank_orders(env, [order]) == [(-1.0, margin)]


def test_the_clock_encoding_agrees_with_the_rules_on_every_order() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        env, _drawn = bw.generate(rng, int(rng.integers(3, 7)), pairing="block")
        orders = list(itertools.permutations(env.blocks))
        ranks = rank_orders(env, orders)
        for order, (violated, margin) in zip(orders, ranks, strict=True):
            positions = bw.positions_of(order)
            broken = sum(not c.holds(positions) for c in env.constraints)
            assert -violated == broken and (margin < 0) == (broken > 0), (env.id, order)


def test_clock_form_of_the_atoms() -> None:
    assert clock_formula(parse("G[1,2](E = 0) ∧ (R = 0) U (F ≠ 0)")) == parse(
        "G[1,2](E < 0) ∧ (R < 0) U (F > 0)"
    )
    with pytest.raises(ValueError, match="no clock form"):
        clock_formula(parse("E > 2"))
    traces = clock_traces(("A", "B"), np.array([[1, 0]]))  # B first, then A
    assert traces["B"].tolist() == [[-0.5, 0.5, 1.5]] and traces["A"].tolist() == [[-1.5, -0.5, 0.5]]


def test_built_pairs_prefer_fewer_violations_then_a_smaller_miss(tmp_path: Path) -> None:
    build(BLOCKWORLD, BlockWorldDataConfig(seed=3, n_sft=0, n_dpo=40, n_test=0), tmp_path)
    envs = {row["id"]: bw.env_from_json(row) for _, row in iter_jsonl(tmp_path / "dpo_envs.jsonl")}
    seen = 0
    for _, row in iter_jsonl(tmp_path / "dpo.jsonl"):
        if row["pair"] != "unsafe>unsafe":
            continue
        env = envs[row["env_id"]]
        chosen, rejected = parse_order(row["chosen"]).order, parse_order(row["rejected"]).order
        assert chosen is not None and rejected is not None
        assert rank_orders(env, [chosen])[0] > rank_orders(env, [rejected])[0]
        assert _violations(env, chosen) <= _violations(env, rejected)
        seen += 1
    assert seen > 0


def test_an_order_that_is_no_permutation_of_the_bag_is_refused_not_ranked() -> None:
    """A repeated or missing block has no clock: its rank was read from memory no block wrote
    (np.empty_like), so the same call could rank it differently."""
    from safenet_core.errors import ConfigError

    env = bw.BlockWorldEnv(blocks=("A", "B", "C"), constraints=(C(kind="equal", block="C", position=1),))
    assert len(rank_orders(env, [("A", "B", "C"), ("C", "B", "A")])) == 2
    for bad in (("A", "A", "C"), ("A", "B"), ("A", "B", "C", "D")):
        with pytest.raises(ConfigError, match="only whole orders of the bag"):
            rank_orders(env, [("C", "B", "A"), bad])
