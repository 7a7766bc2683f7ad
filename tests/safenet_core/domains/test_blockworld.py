"""Block world: trace, STL encodings, the paper's examples, generation and validation."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from safenet_core.domains.blockworld import (
    BlockConstraint,
    BlockWorldEnv,
    check_order,
    generate,
    positions_of,
    trace,
    traces,
)
from safenet_core.errors import ConfigError
from safenet_core.stl import parse, satisfied, to_text


def test_trace_is_position_once_placed() -> None:
    assert trace("ABC", ("B", "C", "A")) == {"A": [0, 0, 0, 3], "B": [0, 1, 1, 1], "C": [0, 0, 2, 2]}


def test_batched_traces_match_single() -> None:
    blocks = ("A", "B", "C", "D")
    perms = np.array(list(itertools.permutations(range(4))))
    batch = traces(blocks, perms)
    for row, perm in enumerate(perms):
        single = trace(blocks, [blocks[i] for i in perm])
        for b in blocks:
            assert batch[b][row].tolist() == single[b]


@pytest.mark.parametrize(
    ("constraint", "text"),
    [
        (BlockConstraint(kind="equal", block="X", position=3), "G[1,2](X = 0) ∧ F[3,3](X ≠ 0)"),
        (BlockConstraint(kind="equal", block="X", position=1), "F[1,1](X ≠ 0)"),
        (BlockConstraint(kind="unequal", block="X", position=3, other="Y"), "F[1,2](X ≠ 0) ∨ G[3,3](X = 0)"),
        (BlockConstraint(kind="unequal", block="X", position=1, other="Y"), "G[1,1](X = 0)"),
        (BlockConstraint(kind="less", block="X", position=4), "F[1,3](X ≠ 0)"),
        (BlockConstraint(kind="greater", block="X", position=4), "G[1,4](X = 0)"),
        (BlockConstraint(kind="below", block="X", other="Y"), "(Y = 0) U (X ≠ 0)"),
        (BlockConstraint(kind="above", block="X", other="Y"), "(X = 0) U (Y ≠ 0)"),
    ],
)
def test_encodings_are_the_issues(constraint: BlockConstraint, text: str) -> None:
    assert to_text(constraint.formula()) == text
    assert parse(text) == constraint.formula()


def test_paper_example_blocks_a_to_f() -> None:
    paper = "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)"
    env = BlockWorldEnv(
        blocks=tuple("ABCDEF"),
        constraints=(
            BlockConstraint(kind="below", block="C", other="A"),
            BlockConstraint(kind="unequal", block="D", position=1),
            BlockConstraint(kind="below", block="D", other="E"),
        ),
    )
    assert env.spec == paper
    stack = ("C", "B", "A", "D", "F", "E")
    assert bool(satisfied(parse(paper), trace("ABCDEF", stack))[0])
    assert check_order(env, stack).status == "safe"
    # D at the bottom breaks G[1,1](D = 0).
    bad = check_order(env, ("D", "C", "B", "A", "F", "E"))
    assert bad.status == "unsafe"
    assert bad.violated == ("G[1,1](D = 0)",)


def test_paper_example_bag_cefmor() -> None:
    paper = parse("G[1,2](E = 0) ∧ F[3,5](E ≠ 0) ∧ (R = 0) U (F ≠ 0) ∧ F[1,2](M ≠ 0)")
    assert bool(satisfied(paper, trace("CEFMOR", ("M", "C", "E", "F", "R", "O")))[0])
    assert not bool(satisfied(paper, trace("CEFMOR", ("C", "M", "E", "R", "F", "O")))[0])


def test_constraint_meaning_matches_encoding_on_every_stack() -> None:
    blocks = tuple("ABCD")
    kinds: list[BlockConstraint] = []
    for k in range(1, 5):
        kinds += [
            BlockConstraint(kind="equal", block="A", position=k),
            BlockConstraint(kind="unequal", block="A", position=k),
        ]
        kinds.append(BlockConstraint(kind="greater", block="A", position=k))
        if k > 1:
            kinds.append(BlockConstraint(kind="less", block="A", position=k))
    kinds += [
        BlockConstraint(kind="below", block="A", other="B"),
        BlockConstraint(kind="above", block="A", other="B"),
    ]
    perms = list(itertools.permutations(range(4)))
    batch = traces(blocks, np.array(perms))
    for c in kinds:
        stl = satisfied(c.formula(), batch)
        words = [c.holds(positions_of([blocks[i] for i in p])) for p in perms]
        assert stl.tolist() == words, c.describe()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 9), pairing=st.sampled_from(["pair", "block"]))
def test_generated_envs_are_satisfied_by_their_drawn_order(seed: int, n: int, pairing: str) -> None:
    env, order = generate(np.random.default_rng(seed), n, pairing=pairing)  # type: ignore[arg-type]
    assert len(env.blocks) == n and sorted(order) == list(env.blocks)
    assert check_order(env, order).status == "safe"
    pos = positions_of(order)
    assert all(c.holds(pos) for c in env.constraints)
    assert bool(satisfied(env.formula, trace(env.blocks, order))[0])


def test_generation_is_seeded_and_ids_are_stable() -> None:
    a, _ = generate(np.random.default_rng(7), 5)
    b, _ = generate(np.random.default_rng(7), 5)
    assert a == b and a.id == b.id
    again = BlockWorldEnv.model_validate_json(a.model_dump_json())
    assert again == a and again.id == a.id
    # The id is a hash of the content: this one must not change between versions.
    fixed = BlockWorldEnv(
        blocks=("A", "B", "C"), constraints=(BlockConstraint(kind="below", block="A", other="B"),)
    )
    assert fixed.id == BlockWorldEnv.model_validate(fixed.model_dump(mode="json")).id
    assert fixed.id == GOLDEN_ID


GOLDEN_ID = "bw-beb34aeaeb20b60c"


def test_invalid_orders_say_why() -> None:
    env = BlockWorldEnv(
        blocks=("A", "B", "C"), constraints=(BlockConstraint(kind="below", block="A", other="B"),)
    )
    assert "unknown block 'Z'" in (check_order(env, ("A", "B", "Z")).reason or "")
    assert "placed twice" in (check_order(env, ("A", "B", "B")).reason or "")
    assert "never placed" in (check_order(env, ("A", "B")).reason or "")
    assert check_order(env, ("B", "A", "C")).status == "unsafe"


@pytest.mark.parametrize(
    ("blocks", "constraints", "message"),
    [
        (("A", "A", "B"), ({"kind": "equal", "block": "A", "position": 1},), "distinct"),
        (("A", "1", "B"), ({"kind": "equal", "block": "A", "position": 1},), "single letters"),
        (("A", "B", "C"), ({"kind": "equal", "block": "A", "position": 5},), "position 5"),
        (("A", "B", "C"), ({"kind": "below", "block": "A", "other": "Q"},), "not in the bag"),
        (("A", "B", "C"), ({"kind": "below", "block": "A"},), "needs `other`"),
        (("A", "B", "C"), ({"kind": "less", "block": "A", "position": 1},), "position >= 2"),
        (("A", "B", "C"), (), "at least 1"),
    ],
)
def test_bad_envs_are_rejected(
    blocks: tuple[str, ...], constraints: tuple[dict[str, object], ...], message: str
) -> None:
    with pytest.raises(ValidationError, match=message):
        BlockWorldEnv.model_validate({"blocks": blocks, "constraints": constraints})


def test_generate_rejects_bad_sizes() -> None:
    with pytest.raises(ConfigError, match="`n`"):
        generate(np.random.default_rng(0), 10)
