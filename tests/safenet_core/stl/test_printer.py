"""The printer's other representations of one formula (paper IV-C2): every spelling reads back.

``to_text`` writes a formula in Unicode, ASCII or words, with the paper's or full
parenthesisation, and with whole numbers as integers or decimals. The prompts draw these as
augmentations, so each must parse back to exactly the same tree.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from stl_strategies import all_formulas, formulas

from safenet_core.stl import Formula, parse
from safenet_core.stl.printer import PARENTHESISATIONS, STYLES, to_text

SPELLINGS = list(itertools.product(STYLES, PARENTHESISATIONS, (False, True)))

PAPER_EXAMPLE = "G[1,2](E = 0) ∧ F[3,5](E ≠ 0) ∧ (R = 0) U (F ≠ 0) ∧ F[1,2](M ≠ 0)"


def _round_trips(f: Formula) -> None:
    for style, parens, floats in SPELLINGS:
        text = to_text(f, style, parens=parens, floats=floats)
        assert parse(text) == f, (style, parens, floats, text)
        # Printing what was read gives the same text: the spelling is canonical for its options.
        assert to_text(parse(text), style, parens=parens, floats=floats) == text


@settings(max_examples=300, deadline=None)
@given(all_formulas())
def test_every_spelling_parses_back_to_the_same_formula(f: Formula) -> None:
    _round_trips(f)


@settings(max_examples=200, deadline=None)
@given(formulas(names=("G", "F", "X", "U", "x"), arithmetic=True, propositions=True, equivalences=True))
def test_every_spelling_round_trips_with_operator_letters_as_signals(f: Formula) -> None:
    _round_trips(f)


@pytest.mark.parametrize(
    ("style", "parens", "floats", "text"),
    [
        ("unicode", "paper", False, PAPER_EXAMPLE),
        ("ascii", "paper", False, "G[1,2](E == 0) & F[3,5](E != 0) & (R == 0) U (F != 0) & F[1,2](M != 0)"),
        (
            "words",
            "paper",
            False,
            "always[1,2](E == 0) and eventually[3,5](E != 0) and (R == 0) until (F != 0) "
            "and eventually[1,2](M != 0)",
        ),
        (
            "unicode",
            "full",
            False,
            "(G[1,2](E = 0)) ∧ (F[3,5](E ≠ 0)) ∧ ((R = 0) U (F ≠ 0)) ∧ (F[1,2](M ≠ 0))",
        ),
        (
            "unicode",
            "paper",
            True,
            "G[1.0,2.0](E = 0.0) ∧ F[3.0,5.0](E ≠ 0.0) ∧ (R = 0.0) U (F ≠ 0.0) ∧ F[1.0,2.0](M ≠ 0.0)",
        ),
    ],
)
def test_the_papers_example_in_each_representation(style: str, parens: str, floats: bool, text: str) -> None:
    f = parse(PAPER_EXAMPLE)
    assert to_text(f, style, parens=parens, floats=floats) == text  # type: ignore[arg-type]
    assert parse(text) == f


def test_words_keep_not_apart_from_an_operator_after_it() -> None:
    f = parse("¬G F(x > 1) ∧ ¬X(y = 0)")
    assert to_text(f, "words") == "not always eventually(x > 1) and not next(y == 0)"
    assert parse(to_text(f, "words")) == f


def test_non_integral_numbers_stay_as_written_with_floats() -> None:
    f = parse("G[0,3](x > 0.5 ∧ y < -2)")
    assert to_text(f, floats=True) == "G[0.0,3.0](x > 0.5 ∧ y < -2.0)"


def test_unknown_options_are_refused() -> None:
    f = parse("x > 0")
    with pytest.raises(ValueError, match="`style` must be one of unicode, ascii, words"):
        to_text(f, "latex")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="`parens` must be one of paper, full"):
        to_text(f, parens="none")  # type: ignore[arg-type]
