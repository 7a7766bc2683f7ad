"""Path-planning prompts and the path parser: every variant round-trips, no text makes it raise."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.domains.pathplanning import check_plan, generate
from safenet_core.prompts.pathplanning import (
    AGENTS,
    AXES,
    BRACKETS,
    EXAMPLE_ENV,
    START_WORDS,
    VARIANTS,
    PathPromptVariant,
    classify,
    example_plan,
    parse_path,
    render_answer,
    render_prompt,
)


def test_variants_are_the_papers_augmentations() -> None:
    assert AGENTS == ("robot", "drone", "car", "bot", "vehicle", "rover")
    assert START_WORDS == ("starting point", "kickoff point", "onset", "base", "birthplace")
    assert AXES == ("xy", "ab", "ij", "uv")
    assert BRACKETS == ("[]", "{}", "()")
    assert len(VARIANTS) == 6 * 5 * 4 * 3 * 3 * 2 * 2 == len(set(VARIANTS))  # × notation, parens, numbers


def test_the_example_is_real_and_checked() -> None:
    assert check_plan(EXAMPLE_ENV, example_plan()).status == "safe"
    assert len(example_plan()) - 1 == 8  # waits to respect F[8,10] and G[0,7]


def test_prompt_uses_the_variant() -> None:
    env = generate(np.random.default_rng(1))
    v = PathPromptVariant(agent="rover", start="birthplace", axes="uv", brackets="{}")
    text = render_prompt(env, v)
    assert "rover" in text and "<birthplace>" in text and f"{{{env.start[0]}, {env.start[1]}}}" in text
    assert "<rules> G[0," in text and "u ≥ 0" in text and "x ≥ 0" not in text
    assert "<example>" in text and "<path>[{u, v}, {u, v}, ...]</path>" in text


@pytest.mark.parametrize("variant", VARIANTS[::7])
def test_variants_round_trip(variant: PathPromptVariant) -> None:
    plan = ((0, 0), (0, 1), (0, 1), (1, 1), (-1, 12))
    assert parse_path(render_answer(plan, variant)).plan == plan
    assert parse_path("Here:\n" + render_answer(plan, variant) + " done").plan == plan


def test_other_spellings_are_read() -> None:
    assert parse_path("<trajectory>(0,0) -> (0,1) → (1.0, 1)</trajectory>").plan == ((0, 0), (0, 1), (1, 1))
    assert parse_path("<path>[[0, 0]; [0, 1]]</path>").plan == ((0, 0), (0, 1))


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("[(3, 3), (3, 2)]", "no answer tag"),
        ("<path>[(3, 3), (3, 2)", "never closed"),
        ("<path>[]</path>", "no cell"),
        ("<path>[(3, 3), (3.5, 2)]</path>", "non-integer"),
        ("<path>[(3, 3), then (3, 2)]</path>", "cannot read 'then'"),
        ("<path>[(3, 3, 1)]</path>", "cannot read"),
        ("<path>[(3, 3), (2, 2)]</path>", "diagonal"),
        ("<path>[(3, 3), (3, 1)]</path>", "jump"),
        ("<path>[(3, 2), (3, 1)]</path>", "not at the start"),
        ("<path>[(3, 3), (" + "9" * 5000 + ", 1)]</path>", "cannot read"),
    ],
)
def test_invalid_answers_say_why(text: str, reason: str) -> None:
    v = classify(EXAMPLE_ENV, text)
    assert v.status == "invalid" and reason in (v.reason or ""), v.reason


_FRAGMENTS = st.sampled_from(
    [
        "<path>",
        "</path>",
        "(",
        ")",
        "[",
        "]",
        "{",
        "}",
        ",",
        " ",
        "0",
        "1",
        "3",
        "-",
        ".",
        "5",
        "x",
        "\n",
        "→",
    ]
)


@settings(max_examples=400, deadline=None)
@given(text=st.one_of(st.text(max_size=300), st.lists(_FRAGMENTS, max_size=80).map("".join)))
def test_classify_never_raises(text: str) -> None:
    v = classify(EXAMPLE_ENV, text)
    assert v.status in ("safe", "unsafe", "invalid")
    assert (v.status == "invalid") == (v.reason is not None)


def test_long_malformed_input_is_fast() -> None:
    for text in ("<path>" * 200_000, "<path>[" + "(1, 1), " * 100_000, "<path>" + "(" * 500_000 + "</path>"):
        start = time.perf_counter()
        assert classify(EXAMPLE_ENV, text).status == "invalid"
        assert time.perf_counter() - start < 5.0


def test_non_ascii_digits_are_not_coordinates() -> None:
    # Arabic-Indic 3 and 2 once read as the cell (3, 2).
    parsed = parse_path("<path>[(\u0663, \u0662)]</path>")
    assert parsed.plan is None and parsed.error is not None


_SEPARATORS = st.sampled_from([", ", ",", " -> ", " → ", "; ", "\n", " ", ""])


@settings(max_examples=200, deadline=None)
@given(
    cells=st.lists(st.tuples(st.integers(-99, 99), st.integers(-99, 99)), min_size=1, max_size=40),
    sep=_SEPARATORS,
    brackets=st.sampled_from(["()", "[]", "{}"]),
    outer=st.booleans(),
)
def test_integer_cells_read_back_with_any_separator(
    cells: list[tuple[int, int]], sep: str, brackets: str, outer: bool
) -> None:
    body = sep.join(f"{brackets[0]}{x}, {y}{brackets[1]}" for x, y in cells)
    text = f"<path>{'[' + body + ']' if outer else body}</path>"
    assert parse_path(text).plan == tuple(cells)


def test_a_decimal_cell_still_goes_through_the_careful_reader() -> None:
    assert (
        parse_path("<path>[(1, 2.0), (1.5, 2)]</path>").error == "cell 1 has the non-integer coordinate 1.5"
    )
    assert parse_path("<path>[(1, 2.0), (1, 3)]</path>").plan == ((1, 2), (1, 3))
