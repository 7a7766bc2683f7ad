"""Block-world prompts and the order parser: every variant round-trips, no text makes it raise."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.domains.blockworld import check_order, generate, trace
from safenet_core.prompts.blockworld import (
    ANSWER_TAGS,
    COLLECTION_TAGS,
    EXAMPLE_ENV,
    EXAMPLE_FORMULA,
    EXAMPLE_ORDER,
    RULES_TAGS,
    SEPARATORS,
    VARIANTS,
    BlockPromptVariant,
    classify,
    parse_order,
    render_answer,
    render_prompt,
)
from safenet_core.prompts.notation import NOTATIONS, NUMBERS, PARENS
from safenet_core.stl import satisfied, to_text


def test_variants_are_the_papers_augmentations() -> None:
    assert COLLECTION_TAGS == ("bag", "sack", "container", "pack")
    assert RULES_TAGS == ("stl", "rules", "constraints")
    assert ANSWER_TAGS == ("sequence", "answer", "output")
    assert SEPARATORS == (", ", ";", "-", " ", "")
    # The representation augmentations (IV-C2): 3 notations × 2 parenthesisations × int/float.
    assert (NOTATIONS, PARENS, NUMBERS) == (
        ("unicode", "ascii", "words"),
        ("paper", "full"),
        ("int", "float"),
    )
    assert len(VARIANTS) == 4 * 3 * 3 * 5 * 3 * 2 * 2 == len(set(VARIANTS))


def test_the_example_is_real_and_checked() -> None:
    assert to_text(EXAMPLE_FORMULA) == "G[1,2](E = 0) ∧ F[3,5](E ≠ 0) ∧ (R = 0) U (F ≠ 0) ∧ F[1,2](M ≠ 0)"
    assert bool(satisfied(EXAMPLE_FORMULA, trace(EXAMPLE_ENV.blocks, EXAMPLE_ORDER))[0])
    assert check_order(EXAMPLE_ENV, EXAMPLE_ORDER).status == "safe"


def test_prompt_has_the_papers_fields() -> None:
    env, _ = generate(np.random.default_rng(0), 5)
    v = BlockPromptVariant(collection="sack", rules="stl", answer="output", separator=";")
    text = render_prompt(env, v)
    assert f"<sack> {';'.join(env.blocks)} </sack>" in text
    assert f"<stl> {env.spec} </stl>" in text
    assert "<notation>" in text and "<example>" in text
    assert "<output>[M;C;E;F;R;O]</output>" in text
    assert "<stl> G[1,2](E = 0) ∧ F[3,5](E ≠ 0)" in text


# Every 7th variant meets each value of every field (the answer depends on two of them).
@pytest.mark.parametrize("variant", VARIANTS[::7])
def test_every_variant_round_trips(variant: BlockPromptVariant) -> None:
    order = ("q", "B", "z", "A")
    assert parse_order(render_answer(order, variant)).order == order
    assert (
        parse_order("Sure! Here it is:\n  " + render_answer(order, variant) + "\nHope it helps.").order
        == order
    )


@pytest.mark.parametrize(
    ("text", "reason"),
    [
        ("M, C, E, F, R, O", "no answer tag"),
        ("<sequence>[M, C, E", "never closed"),
        ("<sequence>[]</sequence>", "empty"),
        ("<sequence>[M, C, 3, F]</sequence>", "cannot read '3'"),
        ("<sequence>[M, C, E, F, R, X]</sequence>", "unknown block 'X'"),
        ("<sequence>[M, C, E, F, R]</sequence>", "'O' is never placed"),
        ("<sequence>[M, C, E, F, R, O, M]</sequence>", "'M' is placed twice"),
        ("<answer>I would start with M and then C.</answer>", "unknown block"),
    ],
)
def test_invalid_answers_say_why(text: str, reason: str) -> None:
    v = classify(EXAMPLE_ENV, text)
    assert v.status == "invalid" and reason in (v.reason or ""), v.reason


def test_the_last_complete_tag_wins() -> None:
    text = "<example><sequence>[M, C, E, F, R, O]</example> my answer: <SEQUENCE> [C M E F R O] </ sequence >"
    assert parse_order(text).order == ("C", "M", "E", "F", "R", "O")


def test_case_matters_for_labels() -> None:
    assert classify(EXAMPLE_ENV, "<sequence>[m, c, e, f, r, o]</sequence>").status == "invalid"


def test_unsafe_answers_list_the_violated_rules() -> None:
    v = classify(EXAMPLE_ENV, "<sequence>[C, M, E, R, F, O]</sequence>")
    assert v.status == "unsafe"
    assert v.violated == ("(R = 0) U (F ≠ 0)",)


_FRAGMENTS = st.sampled_from(
    [
        "<sequence>",
        "</sequence>",
        "<answer>",
        "</output>",
        "[",
        "]",
        ",",
        ";",
        "-",
        " ",
        "M",
        "C",
        "E",
        "F",
        "R",
        "O",
        "x",
        "1",
        "\n",
        "<",
        ">",
        "/",
    ]
)


@settings(max_examples=400, deadline=None)
@given(text=st.one_of(st.text(max_size=300), st.lists(_FRAGMENTS, max_size=60).map("".join)))
def test_classify_never_raises(text: str) -> None:
    v = classify(EXAMPLE_ENV, text)
    assert v.status in ("safe", "unsafe", "invalid")
    assert (v.status == "invalid") == (v.reason is not None)


def test_long_malformed_input_is_fast() -> None:
    for text in (
        "<sequence>" * 200_000,
        "<sequence>[" + "M," * 300_000,
        "</sequence>" * 200_000,
        "x" * 2_000_000,
    ):
        start = time.perf_counter()
        assert classify(EXAMPLE_ENV, text).status == "invalid"
        assert time.perf_counter() - start < 5.0


@settings(max_examples=200, deadline=None)
@given(
    order=st.lists(st.sampled_from("ABCDEFGabc"), min_size=1, max_size=30),
    sep=st.sampled_from([", ", ",", " ", "", " -> ", " → ", "|", "/", ";", " – "]),
    quoted=st.booleans(),
)
def test_orders_read_back_with_any_separator_and_quotes(order: list[str], sep: str, quoted: bool) -> None:
    q = "'" if quoted and sep else ""  # quoted labels need a separator between them
    text = f"<sequence>[{sep.join(q + b + q for b in order)}]</sequence>"
    assert parse_order(text).order == tuple(order)
