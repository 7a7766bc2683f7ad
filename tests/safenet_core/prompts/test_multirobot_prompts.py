"""Multi-robot prompts and the parser: every variant round-trips and is read back, no text makes it raise."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.domains.multirobot import check_plan, generate
from safenet_core.prompts import pathplanning as pp_prompts
from safenet_core.tasks.multirobot import (
    AGENTS,
    AXES,
    BRACKETS,
    EXAMPLE_ENV,
    START_WORDS,
    VARIANTS,
    MultiRobotPromptVariant,
    classify,
    example_plan,
    parse_paths,
    render_answer,
    render_prompt,
    requested_variant,
)

PLAN = (((0, 0), (0, 1), (0, 1), (1, 1)), ((3, 3), (3, 2), (-1, 12), (2, 2)), ((5, 5),) * 4)


def test_variants_are_path_plannings_augmentations() -> None:
    assert (AGENTS, START_WORDS, AXES, BRACKETS) == (
        pp_prompts.AGENTS,
        pp_prompts.START_WORDS,
        pp_prompts.AXES,
        pp_prompts.BRACKETS,
    )
    assert len(VARIANTS) == 6 * 5 * 4 * 3 * 3 * 2 * 2 == len(set(VARIANTS))  # × notation, parens, numbers


def test_the_example_is_real_and_checked() -> None:
    assert check_plan(EXAMPLE_ENV, example_plan()).status == "safe"
    # Robot 1 may not arrive before step 4, and the gap is shared: it steps aside for robot 2.
    assert (0, 2) in example_plan()[0]


def test_prompt_uses_the_variant_and_lists_every_robot() -> None:
    env = generate(np.random.default_rng(1), level="medium")
    v = MultiRobotPromptVariant(agent="rover", start="birthplace", axes="uv", brackets="{}")
    text = render_prompt(env, v)
    assert "the birthplaces of 3 rovers" in text and "<birthplace> rover 1: {" in text
    first = env.robots[0]
    assert f"rover 1: {{{first.start[0]}, {first.start[1]}}}; rover 2:" in text
    assert f"<goal> rover 1: {{{first.goal[0]}, {first.goal[1]}}}" in text
    assert "<rules> G[0," in text and "u1 ≥ 0" in text and "u3 ≥ 0" in text and "x1" not in text
    assert "<paths>\nrover 1: [{u, v}, {u, v}, ...]\nrover 2: [{u, v}, {u, v}, ...]\nrover 3:" in text
    assert "<example>" in text and render_answer(example_plan(), v) in text


# Every 7th variant meets each value of every field, and all 12 representations of the rules.
@pytest.mark.parametrize("variant", VARIANTS[::7])
def test_every_variant_round_trips_and_is_read_back_from_its_prompt(variant: MultiRobotPromptVariant) -> None:
    answer = render_answer(PLAN, variant)
    assert parse_paths(answer).plan == PLAN
    assert parse_paths("Here:\n" + answer + " done").plan == PLAN
    assert requested_variant(render_prompt(EXAMPLE_ENV, variant)) == variant


def test_requested_variant_is_none_for_other_prompts() -> None:
    assert requested_variant(pp_prompts.render_prompt(pp_prompts.EXAMPLE_ENV)) is None
    assert requested_variant("plan something") is None


@pytest.mark.parametrize(
    "text",
    [
        "<paths>\nR1: [(0,0), (0,1), (0,1), (1,1)]\nR2: [(3,3), (3,2), (-1,12), (2,2)]\n"
        "R3: [(5,5)]+[(5,5)]*3</paths>",
        "<paths>R3: (5,5) (5,5) (5,5) (5,5) R1: (0,0)->(0,1)->(0,1)->(1,1) "
        "R2: (3,3),(3,2),(-1,12),(2,2)</paths>",
        "<answer>\n- robot_1: [[0, 0], [0, 1], [0, 1], [1, 1]]\n"
        "- robot_2: [[3, 3], [3, 2], [-1, 12], [2, 2]]\n"
        "- robot_3: [[5, 5], [5, 5], [5, 5], [5, 5]]\n</answer>",
        "<path>[(0, 0), (0, 1), (0, 1), (1, 1)]\n[(3, 3), (3, 2), (-1, 12), (2, 2)]\n\n"
        "[(5, 5), (5, 5), (5, 5), (5, 5)]</path>",
        "<trajectories>(0,0)(0,1)(0,1)(1.0,1) | (3,3)(3,2)(-1,12)(2,2) | (5,5)(5,5)(5,5)(5,5)</trajectories>",
        "<path>1:(0,0)(0,1)(0,1)(1,1)2:(3,3)(3,2)(-1,12)(2,2)3:(5,5)(5,5)(5,5)(5,5)</path>",
    ],
)
def test_other_spellings_are_read(text: str) -> None:
    got = parse_paths(text)
    if "*3" in text:  # arithmetic on lists is not a path
        assert got.plan is None and "robot 3: cannot read '+'" in (got.error or ""), got.error
    else:
        assert got.plan == PLAN, got.error


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("robot 1: [(0, 1)]\nrobot 2: [(2, 1)]", "no answer tag"),
        ("<paths>\nrobot 1: [(0, 1)", "never closed"),
        ("<paths>\n\n</paths>", "contains no path"),
        ("<paths>\nrobot 1: []\nrobot 2: [(2, 1)]</paths>", "robot 1: the path contains no cell"),
        ("<paths>\nrobot 1: [(0, 1)]\nrobot 1: [(2, 1)]</paths>", "robot 1 has 2 paths"),
        (
            "<paths>\nrobot 1: [(0, 1)]\nrobot 3: [(2, 1)]</paths>",
            "no path for robot 2 (the paths are labelled 1, 3)",
        ),
        (
            "<paths>\nrobot 1: [(0, 1), (0.5, 1)]\nrobot 2: [(2, 1)]</paths>",
            "robot 1: cell 1 has the non-integer",
        ),
        ("<paths>\nrobot 1: [(0, 1), then (0, 2)]\nrobot 2: [(2, 1)]</paths>", "robot 1: cannot read 'then'"),
        ("<paths>Here you go robot 1: [(0, 1)]\nrobot 2: [(2, 1)]</paths>", "cannot read 'Here you go'"),
        ("<paths>\nrobot 1: [(0, 1), (0, 1)]\n</paths>", "the answer has 1 path, but the map has 2 robots"),
        ("<paths>\nrobot 1: [(0, 1), (0, 1)]\nrobot 2: [(2, 1)]\n</paths>", "different lengths"),
        ("<paths>\nrobot 1: [(0, 1), (1, 1)]\nrobot 2: [(2, 1), (1, 0)]\n</paths>", "robot 2: step 1"),
        (
            "<paths>\nrobot 1: [(0, 1), (1, 1)]\nrobot 2: [(2, 2), (2, 1)]\n</paths>",
            "robot 2: the path starts",
        ),
        ("<paths>Move each robot to its goal.</paths>", "cannot read"),
    ],
)
def test_invalid_answers_say_why(text: str, reason: str) -> None:
    v = classify(EXAMPLE_ENV, text)
    assert v.status == "invalid" and reason in (v.reason or ""), v.reason


_FRAGMENTS = st.sampled_from(
    [
        "<paths>",
        "</paths>",
        "robot 1:",
        "R2:",
        "3:",
        "(",
        ")",
        "[",
        "]",
        ",",
        " ",
        "0",
        "1",
        "-",
        ".",
        "\n",
        "|",
        "x",
    ]
)


@settings(max_examples=400, deadline=None)
@given(text=st.one_of(st.text(max_size=300), st.lists(_FRAGMENTS, max_size=80).map("".join)))
def test_classify_never_raises(text: str) -> None:
    v = classify(EXAMPLE_ENV, text)
    assert v.status in ("safe", "unsafe", "invalid")
    assert (v.status == "invalid") == (v.reason is not None)


def test_long_malformed_input_is_fast() -> None:
    for text in (
        "<paths>" * 200_000,
        "<paths>robot 1: [" + "(1, 1), " * 100_000,
        "<paths>" + "robot 1:" * 100_000 + "</paths>",
        "<paths>" + "a" * 500_000 + "1:</paths>",
        "<paths>" + "(" * 500_000 + "</paths>",
    ):
        start = time.perf_counter()
        assert classify(EXAMPLE_ENV, text).status == "invalid"
        assert time.perf_counter() - start < 5.0


def test_non_ascii_digits_are_not_coordinates_or_labels() -> None:
    parsed = parse_paths("<paths>robot \u0661: [(\u0663, \u0662)]</paths>")
    assert parsed.plan is None and parsed.error is not None
