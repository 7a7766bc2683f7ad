"""The parser's limits: deep or long text is a ParseError with a position, never a RecursionError.

And the limits are closed under printing: whatever parses, its canonical text parses back to it.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.errors import ParseError
from safenet_core.stl import parse, to_text
from safenet_core.stl.parser import MAX_BOUND, MAX_CHARS, MAX_DEPTH

# Pieces that each open one level of nesting (the ones ending in "(" are closed at the end).
_OPENERS = [
    "!",
    "¬",
    "G ",
    "F[0,2] ",
    "X ",
    "always ",
    "(y = 1) U ",
    "y = 1 U[1,2] ",
    "y = 1 -> ",
    "(",
    "y = 0 & (",
    "y = 0 | (",
]
_ATOMS = [
    "x = 0",
    "(x = 0)",
    "((x = 0))",
    "true",
    "(false)",
    "x <= -2",
    "G = 1",
    "abs(x - y) + 2 * y >= 1",
    "(abs(x - (y - 1)) * -2) < -(x)",
    "a",
    "(G)",
    "(a <-> x > 1)",
    "(a xor (b))",
]


@st.composite
def deep_text(draw: st.DrawFn) -> str:
    pieces = draw(st.lists(st.sampled_from(_OPENERS), max_size=MAX_DEPTH + 20))
    atom = draw(st.sampled_from(_ATOMS))
    closing = ")" * sum(p.endswith("(") for p in pieces)
    return "".join(pieces) + atom + closing


@settings(max_examples=300, deadline=None)
@given(deep_text())
def test_deep_text_parses_or_is_refused_and_what_parses_round_trips(text: str) -> None:
    try:
        f = parse(text)
    except ParseError as e:
        assert "nests deeper than 100 levels" in e.message, e
        assert e.line == 1 and 1 <= e.column <= len(text)
        return
    for style in ("unicode", "ascii"):
        assert parse(to_text(f, style)) == f


@pytest.mark.parametrize("n", [MAX_DEPTH + 1, 300, 2_000])
@pytest.mark.parametrize(
    "make",
    [
        lambda n: "(" * n + "x = 0 & y = 0" + ")" * n,
        lambda n: "!" * n + "x = 0",
        lambda n: "G " * n + "x = 0",
        lambda n: "x = 0 U " * n + "x = 0",
        lambda n: "x = 0 -> " * n + "x = 0",
        lambda n: "!(" * n + "x = 0" + ")" * n,
    ],
)
def test_past_the_depth_limit_is_a_parse_error(make: object, n: int) -> None:
    text = make(n)  # type: ignore[operator]
    with pytest.raises(ParseError, match="nests deeper than 100 levels") as e:
        parse(text)
    assert e.value.line == 1 and e.value.column > MAX_DEPTH // 2


@pytest.mark.parametrize(
    "make",
    [
        lambda n: "x" + " + x" * n + " > 0",  # a left-leaning chain: no recursion, a tall tree
        lambda n: "-" * n + "x > 0",
        lambda n: "abs(" * n + "x" + ")" * n + " > 0",
        lambda n: "(" * n + "x" + ")" * n + " > 0",
        lambda n: "x" + " - (x" * n + ")" * n + " > 0",
    ],
)
@pytest.mark.parametrize("n", [MAX_DEPTH + 1, 3_000])
def test_past_the_depth_limit_terms_are_a_parse_error(make: object, n: int) -> None:
    text = make(n)  # type: ignore[operator]
    with pytest.raises(ParseError, match="nests deeper than 100 levels"):
        parse(text)


@given(st.integers(0, MAX_DEPTH), st.sampled_from(["+", "-", "*"]), st.integers(0, 60))
@settings(max_examples=100, deadline=None)
def test_terms_at_the_limit_round_trip(ops: int, op: str, prefix: int) -> None:
    """A term as tall as the limit, under formula operators, reads back from its printed text."""
    rhs = " 2" if op == "*" else " x"
    text = "G " * prefix + "(x" + f" {op}{rhs}" * ops + " > 0)"
    f = parse(text)
    for style in ("unicode", "ascii"):
        assert parse(to_text(f, style)) == f


def test_parentheses_around_comparisons_do_not_count() -> None:
    # The printer writes G(x = 0): a G chain at the limit must still read back.
    f = parse("G " * MAX_DEPTH + "x = 0")
    assert parse(to_text(f)) == f
    assert parse("(" * MAX_DEPTH + "(x = 0)" + ")" * MAX_DEPTH) == parse("x = 0")


def test_bounds_numbers_and_length() -> None:
    assert parse(f"G[0,{MAX_BOUND}](x = 0)") is not None
    with pytest.raises(ParseError, match="interval bound 1000000001 is too large"):
        parse(f"G[0,{MAX_BOUND + 1}](x = 0)")
    with pytest.raises(ParseError, match="is too large"):
        parse("G[0," + "0" * 30 + "1" + "0" * 5000 + "](x = 0)")
    assert parse("G[0," + "0" * 30 + "7](x = 0)") == parse("G[0,7](x = 0)")
    with pytest.raises(ParseError, match="longer than 20,000 characters") as e:
        parse("x = 0" + " " * MAX_CHARS)
    assert e.value.column == MAX_CHARS + 1
    assert len(str(e.value)) < 400


@pytest.mark.parametrize("digit", ["\u0663", "\u06f3", "\u0969", "\uff13", "\U0001d7d1"])
def test_only_ascii_digits_are_numbers(digit: str) -> None:
    with pytest.raises(ParseError, match="unexpected character"):
        parse(f"x = {digit}")
    with pytest.raises(ParseError):
        parse(f"G[0,{digit}](x = 0)")


def test_a_long_line_is_shown_as_a_window_around_the_error() -> None:
    with pytest.raises(ParseError) as e:
        parse("x = 0 & " * 1000 + "x = = 0")
    shown = str(e.value).splitlines()
    assert shown[0].startswith("line 1, column 8005: ")
    assert len(shown[1]) < 120 and shown[1].startswith("1 | …")
    assert shown[1].endswith("x = = 0")
    assert shown[2].index("^") == len(shown[1]) - len("= 0")  # under the second '='
