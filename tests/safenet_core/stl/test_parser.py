"""The parser: every spelling the paper and ASCII users write, single-letter signals, errors."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from stl_strategies import all_formulas, formulas

from safenet_core.errors import ParseError
from safenet_core.stl import (
    Abs,
    Add,
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Iff,
    Implies,
    Interval,
    Mul,
    Neg,
    Next,
    Not,
    Or,
    Prop,
    Sub,
    Until,
    Var,
    Xor,
    parse,
    signals,
    to_text,
)

GOLDEN = Path(__file__).parent / "golden"


def eq(name: str, v: float) -> Compare:
    return Compare(CmpOp.EQ, Var(name), Const(v))


def ne(name: str, v: float) -> Compare:
    return Compare(CmpOp.NE, Var(name), Const(v))


@pytest.mark.parametrize(
    "text",
    ["a > 0 ∧ b > 0", "a > 0 & b > 0", "a > 0 && b > 0", "a > 0 and b > 0", r"a > 0 /\ b > 0"],
)
def test_and_spellings(text: str) -> None:
    assert parse(text) == And((Compare.of("a", ">", 0), Compare.of("b", ">", 0)))


@pytest.mark.parametrize("text", ["a > 0 ∨ b > 0", "a > 0 | b > 0", "a > 0 || b > 0", "a > 0 or b > 0"])
def test_or_spellings(text: str) -> None:
    assert parse(text) == Or((Compare.of("a", ">", 0), Compare.of("b", ">", 0)))


@pytest.mark.parametrize("text", ["¬(a > 0)", "!(a > 0)", "~(a > 0)", "not (a > 0)", "not a > 0"])
def test_not_spellings(text: str) -> None:
    assert parse(text) == Not(Compare.of("a", ">", 0))


@pytest.mark.parametrize("text", ["a > 0 ⇒ b > 0", "a > 0 -> b > 0", "a > 0 => b > 0", "a > 0 implies b > 0"])
def test_implies_spellings(text: str) -> None:
    assert parse(text) == Implies(Compare.of("a", ">", 0), Compare.of("b", ">", 0))


@pytest.mark.parametrize(
    ("text", "op"),
    [
        ("x ≠ 1", "!="),
        ("x != 1", "!="),
        ("x !== 1", "!="),
        ("x ≤ 1", "<="),
        ("x <= 1", "<="),
        ("x ≥ 1", ">="),
        ("x >= 1", ">="),
        ("x = 1", "=="),
        ("x == 1", "=="),
        ("x < 1", "<"),
        ("x > 1", ">"),
    ],
)
def test_comparison_spellings(text: str, op: str) -> None:
    assert parse(text) == Compare.of("x", op, 1)


@pytest.mark.parametrize(
    "text", ["G[1,2](x > 0)", "G_[1,2](x > 0)", "G[1, 2](x > 0)", "G[1:2](x > 0)", "always[1,2](x > 0)"]
)
def test_interval_spellings(text: str) -> None:
    assert parse(text) == Always(Compare.of("x", ">", 0), Interval(1, 2))


def test_unbounded_and_half_open_intervals() -> None:
    body = Compare.of("x", ">", 0)
    assert parse("F(x > 0)") == Eventually(body)
    assert parse("F[2,inf](x > 0)") == Eventually(body, Interval(2, None))
    assert parse("F[2,∞)(x > 0)") == Eventually(body, Interval(2, None))
    assert parse("eventually (x > 0)") == Eventually(body)


def test_decimal_negative_and_exponent_constants() -> None:
    assert parse("x >= 0.0") == Compare.of("x", ">=", 0)
    assert parse("x > -2.5") == Compare.of("x", ">", -2.5)
    assert parse("x < 1e3") == Compare.of("x", "<", 1000)
    assert parse("x < .5") == Compare.of("x", "<", 0.5)
    assert parse("3 < x") == Compare(CmpOp.LT, Const(3), Var("x"))
    assert parse("x < y") == Compare(CmpOp.LT, Var("x"), Var("y"))


def test_arithmetic_terms() -> None:
    x1, x2, y1, y2 = Var("x1"), Var("x2"), Var("y1"), Var("y2")
    collision = parse("abs(x1 - x2) + abs(y1 - y2) >= 1")
    assert collision == Compare(CmpOp.GE, Add(Abs(Sub(x1, x2)), Abs(Sub(y1, y2))), Const(1))
    assert collision == Compare.of(abs(x1 - x2) + abs(y1 - y2), ">=", 1)  # the Python sugar
    assert signals(collision) == {"x1", "x2", "y1", "y2"}
    x, y = Var("x"), Var("y")
    assert parse("x + y > 3") == Compare(CmpOp.GT, Add(x, y), Const(3))
    assert parse("2 * x <= x * 2") == Compare(CmpOp.LE, Mul(Const(2), x), Mul(x, Const(2)))
    assert parse("x - y - 1 < 0") == Compare(CmpOp.LT, Sub(Sub(x, y), Const(1)), Const(0))
    assert parse("x - (y - 1) < 0") == Compare(CmpOp.LT, Sub(x, Sub(y, Const(1))), Const(0))
    assert parse("x + y * 2 = 0") == Compare(CmpOp.EQ, Add(x, Mul(y, Const(2))), Const(0))
    assert parse("(x + y) * 2 = 0") == Compare(CmpOp.EQ, Mul(Add(x, y), Const(2)), Const(0))
    # Unary minus: on a number it is the constant, on anything else a Neg node.
    assert parse("-x > -2") == Compare(CmpOp.GT, Neg(x), Const(-2))
    assert parse("-2 * x > 0") == Compare(CmpOp.GT, Mul(Const(-2), x), Const(0))
    assert parse("-(2) > - -2") == Compare(CmpOp.GT, Neg(Const(2)), Neg(Const(-2)))
    assert parse("x - -y != 0") == Compare(CmpOp.NE, Sub(x, Neg(y)), Const(0))


def test_parenthesised_terms_and_formulas_are_told_apart() -> None:
    x, y = Var("x"), Var("y")
    assert parse("(x + y) > 3") == Compare(CmpOp.GT, Add(x, y), Const(3))
    assert parse("((x)) > 3") == Compare.of("x", ">", 3)
    assert parse("(x > 3) ∧ (x + y) * 2 < 1") == And(
        (Compare.of("x", ">", 3), Compare(CmpOp.LT, Mul(Add(x, y), Const(2)), Const(1)))
    )
    assert parse("G[0,2](abs(x - y) >= 1)") == Always(
        Compare(CmpOp.GE, Abs(Sub(x, y)), Const(1)), Interval(0, 2)
    )


def test_operator_letters_next_to_arithmetic() -> None:
    """``G + 1`` cannot start a formula, so G is a signal; ``G -x`` can, so G is always."""
    g = Var("G")
    assert parse("G + 1 > 2") == Compare(CmpOp.GT, Add(g, Const(1)), Const(2))
    assert parse("G * 2 > 2") == Compare(CmpOp.GT, Mul(g, Const(2)), Const(2))
    assert parse("G -x > 0") == Always(Compare(CmpOp.GT, Neg(Var("x")), Const(0)))
    assert parse("(G) - 1 > 0") == Compare(CmpOp.GT, Sub(g, Const(1)), Const(0))
    assert to_text(parse("(G) - 1 > 0")) == "(G) - 1 > 0"
    assert parse("x > G - 1") == Compare(CmpOp.GT, Var("x"), Sub(g, Const(1)))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("x * y > 0", "`*` needs a constant on one side"),
        ("abs(x > 0", "expected ')' or an operator, found '>'"),
        ("x + > 0", "expected a signal name or a number, found '>'"),
        ("x + y", "expected a comparison operator after `x + y`, found end of input"),
        ("abs = 1", "'abs' is a keyword"),
    ],
)
def test_arithmetic_errors(text: str, message: str) -> None:
    with pytest.raises(ParseError, match=re.escape(message)):
        parse(text)


def test_bare_signals_are_propositions() -> None:
    a, b = Prop("a"), Prop("b")
    assert parse("always(a)") == Always(a)
    assert parse("a U b") == Until(a, b)
    assert parse("F[0,2] a") == Eventually(a, Interval(0, 2))
    assert parse("G[0,3](x)") == Always(Prop("x"), Interval(0, 3))
    assert parse("¬a ∧ X b") == And((Not(a), Next(b)))
    assert parse("a -> b") == Implies(a, b)
    assert signals(parse("a U (x > 0)")) == {"a", "x"}
    # Operator letters before something that cannot be an operand are signals.
    assert parse("x > 0 ∧ G") == And((Compare.of("x", ">", 0), Prop("G")))
    assert parse("(F) U (G)") == Until(Prop("F"), Prop("G"))
    assert parse("G X") == Always(Prop("X"))


@pytest.mark.parametrize("text", ["a iff b", "a <-> b", "a <=> b", "a ⇔ b", "a ↔ b"])
def test_iff_spellings(text: str) -> None:
    assert parse(text) == Iff(Prop("a"), Prop("b"))


@pytest.mark.parametrize("text", ["a xor b", "a ⊕ b"])
def test_xor_spellings(text: str) -> None:
    assert parse(text) == Xor(Prop("a"), Prop("b"))


def test_iff_and_xor_bind_loosest_and_do_not_chain() -> None:
    a, b, c = Prop("a"), Prop("b"), Prop("c")
    assert parse("a ⇒ b ⇔ c") == Iff(Implies(a, b), c)
    assert parse("a ⇔ b ⇒ c") == Iff(a, Implies(b, c))
    assert parse("a ∨ b ⊕ c ∧ a") == Xor(Or((a, b)), And((c, a)))
    assert parse("(a ⇔ b) ⊕ c") == Xor(Iff(a, b), c)
    assert parse("x < 0 <-> y >= 0") == Iff(Compare.of("x", "<", 0), Compare.of("y", ">=", 0))
    assert to_text(Iff(Iff(a, b), Xor(b, c))) == "(a ⇔ b) ⇔ (b ⊕ c)"
    assert to_text(Iff(Implies(a, b), c), "ascii") == "a -> b <-> c"
    with pytest.raises(ParseError, match="do not chain"):
        parse("a xor b iff c")


@pytest.mark.parametrize(
    ("text", "interval"),
    [
        ("F[0.0, 4.0](x > 0)", Interval(0, 4)),
        ("F[0.0:4.0](x > 0)", Interval(0, 4)),
        ("F[1., 2e0](x > 0)", Interval(1, 2)),
        ("F[2.0,inf](x > 0)", Interval(2, None)),
    ],
)
def test_integral_float_bounds(text: str, interval: Interval) -> None:
    assert parse(text) == Eventually(Compare.of("x", ">", 0), interval)


def test_a_non_integral_bound_names_its_column() -> None:
    with pytest.raises(ParseError, match=r"interval bound 4\.5 is not a whole number") as info:
        parse("F[0.0, 4.5](x > 0)")
    assert (info.value.line, info.value.column) == (1, 8)
    with pytest.raises(ParseError, match="not a whole number"):
        parse("F[0, 4.0000000000000001](x > 0)")  # exact: not rounded to 4


@pytest.mark.parametrize("word", ["historically", "once", "since", "prev", "rise", "fall", "unless"])
@pytest.mark.parametrize(
    "shape", ["{w}(x > 0)", "{w}[0,2](x > 0)", "(a > 0) {w} (b > 0)", "G[0,3]({w} a)", "x > 0 ∧ {w} = 1"]
)
def test_unsupported_rtamt_keywords_say_so_wherever_they_appear(word: str, shape: str) -> None:
    text = shape.format(w=word)
    with pytest.raises(ParseError) as info:
        parse(text)
    err = info.value
    assert err.message.startswith(f"`{word}` is not supported (")
    assert err.column == text.index(word) + 1
    caret_line = str(err).splitlines()[2]
    assert caret_line.index("^") == str(err).splitlines()[1].index(word)


def test_rtamt_letters_are_signals_unless_used_as_operators() -> None:
    assert parse("H = 1 ∧ S > 0 ∧ O") == And((Compare.of("H", "==", 1), Compare.of("S", ">", 0), Prop("O")))
    for text in ["O(x > 0)", "Y[0,1](x > 0)", "(a > 0) W (b > 0)", "a S b"]:
        with pytest.raises(ParseError, match="is not supported"):
            parse(text)


def test_paper_block_world_example() -> None:
    f = parse("(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)")
    assert f == And(
        (
            Until(eq("A", 0), ne("C", 0)),
            Always(eq("D", 0), Interval(1, 1)),
            Until(eq("E", 0), ne("D", 0)),
        )
    )


def test_paper_prompt_example_with_block_named_f() -> None:
    f = parse("G[1,2](E = 0) ∧ F[3,5](E ≠ 0) ∧ (R = 0) U (F ≠ 0) ∧ F[1,2](M ≠ 0)")
    assert f == And(
        (
            Always(eq("E", 0), Interval(1, 2)),
            Eventually(ne("E", 0), Interval(3, 5)),
            Until(eq("R", 0), ne("F", 0)),
            Eventually(ne("M", 0), Interval(1, 2)),
        )
    )


def test_paper_rtamt_style_spelling_from_the_experiments_section() -> None:
    # Section V-C writes the same formula as (A == 0)U(C! = 0) ... with a space inside "!=".
    f = parse("(A == 0)U(C != 0) ∧ G[1, 1](D == 0) ∧ (E == 0)U(D != 0)")
    assert f == parse("(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)")


def test_paper_path_planning_example() -> None:
    f = parse(
        "G((x ≥ 0.0 ∧ x ≤ 3.0 ∧ y ≥ 0.0 ∧ y ≤ 3.0) ∧ ¬(x = 2.0 ∧ y = 1.0)) ∧ "
        "F_[8,10](x = 0.0 ∧ y = 1.0) ∧ G_[0,7] ¬(x = 0.0 ∧ y = 1.0)"
    )
    assert isinstance(f, And) and len(f.args) == 3
    goal = And((eq("x", 0), eq("y", 1)))
    assert f.args[1] == Eventually(goal, Interval(8, 10))
    assert f.args[2] == Always(Not(goal), Interval(0, 7))


@pytest.mark.parametrize("letter", ["G", "F", "U", "X"])
def test_operator_letters_as_signals(letter: str) -> None:
    """Blocks are named A-Z: a letter followed by a comparison is always a signal."""
    assert parse(f"{letter} = 0") == eq(letter, 0)
    assert parse(f"G[1,2]({letter} = 0)") == Always(eq(letter, 0), Interval(1, 2))
    assert parse(f"(R = 0) U ({letter} ≠ 0)") == Until(eq("R", 0), ne(letter, 0))
    assert parse(f"({letter} = 0) U (R ≠ 0)") == Until(eq(letter, 0), ne("R", 0))
    assert parse(f"F[1,2]({letter} ≠ 0)") == Eventually(ne(letter, 0), Interval(1, 2))


def test_letters_decided_by_grammar_not_by_guessing() -> None:
    # U after a complete operand is until; G before an operand is always; X before one is next.
    assert parse("U = 0 U X = 1") == Until(eq("U", 0), eq("X", 1))
    assert parse("G G = 1") == Always(eq("G", 1))
    assert parse("X X = 1") == Next(eq("X", 1))
    assert parse("F F ≠ 0") == Eventually(ne("F", 0))
    assert parse("(G = 0) U[1,3] (F = 0)") == Until(eq("G", 0), eq("F", 0), Interval(1, 3))


def test_precedence() -> None:
    a, b, c = (Compare.of(s, ">", 0) for s in "abc")
    assert parse("a > 0 ∨ b > 0 ∧ c > 0") == Or((a, And((b, c))))
    assert parse("a > 0 ∧ b > 0 U c > 0") == And((a, Until(b, c)))
    assert parse("a > 0 ⇒ b > 0 ⇒ c > 0") == Implies(a, Implies(b, c))
    assert parse("a > 0 U b > 0 U c > 0") == Until(a, Until(b, c))
    assert parse("¬a > 0 ∧ b > 0") == And((Not(a), b))
    assert parse("G a > 0 ∧ b > 0") == And((Always(a), b))
    assert parse("((a > 0))") == a


def test_nary_chains_and_parenthesised_groups_keep_their_shape() -> None:
    a, b, c = (Compare.of(s, ">", 0) for s in "abc")
    assert parse("a > 0 ∧ b > 0 ∧ c > 0") == And((a, b, c))
    assert parse("(a > 0 ∧ b > 0) ∧ c > 0") == And((And((a, b)), c))


def test_multiline_input() -> None:
    assert parse("G[0,3](x > 0)\n  ∧ F[1,2](y = 1)") == parse("G[0,3](x > 0) ∧ F[1,2](y = 1)")


@settings(max_examples=400, deadline=None)
@given(all_formulas())
def test_round_trip_unicode_and_ascii(f) -> None:  # type: ignore[no-untyped-def]
    assert parse(to_text(f)) == f
    assert parse(to_text(f, "ascii")) == f
    assert to_text(parse(to_text(f))) == to_text(f)


@settings(max_examples=300, deadline=None)
@given(formulas(names=("G", "F", "X", "U", "x"), arithmetic=True, propositions=True, equivalences=True))
def test_round_trip_with_operator_letters_as_signals(f) -> None:  # type: ignore[no-untyped-def]
    assert parse(to_text(f)) == f
    assert parse(to_text(f, "ascii")) == f


def test_printer_writes_terms_with_the_fewest_parentheses() -> None:
    for text in [
        "abs(x1 - x2) + abs(y1 - y2) ≥ 1",
        "x - (y - 1) > 0",
        "x - y - 1 > 0",
        "(x + y) * 2 > 3",
        "2 * (3 * x) > 0",
        "-(x * 2) > 0",
        "-x * 2 > 0",
        "- -x > 0",
        "-(2) < - -2",
        "x * -2 = x - -2",
        "G(x + y > 3)",
    ]:
        assert to_text(parse(text)) == text


def test_printer_matches_the_papers_notation() -> None:
    text = "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)"
    assert to_text(parse(text)) == text
    assert to_text(parse(text), "ascii") == "(A == 0) U (C != 0) & G[1,1](D == 0) & (E == 0) U (D != 0)"
    assert to_text(parse("G_[0,7] ¬(x = 0.0 ∧ y = 1.0)")) == "G[0,7] ¬(x = 0 ∧ y = 1)"


# Each case: (golden file stem, bad input). Regenerate the files after an intended change with
#   SAFENET_REGEN_GOLDEN=1 .venv/bin/pytest tests/safenet_core/stl/test_parser.py -k golden
ERROR_CASES = [
    ("unclosed_paren", "G[1,2](U = 0"),
    ("missing_operand", "x <"),
    ("reversed_interval", "G[5,2](x > 0)"),
    ("operator_without_operand", "x > 0 ∧ G[0,2]"),
    ("chained_comparison", "0 <= x <= 3"),
    ("bad_character", "x > 0 $ y"),
    ("empty", ""),
    ("decimal_bound", "F[1.5,3](x > 0)"),
    ("negative_bound", "F[-1,3](x > 0)"),
    ("keyword_as_signal", "and = 3"),
    ("next_with_interval", "X[1,2](x > 0)"),
    ("unmatched_close", "x > 0)"),
    ("term_without_comparison", "G[0,3](x + 1)"),
    ("second_line", "G[0,3](x > 0) ∧\n  F[1,2](y = )"),
    ("trailing_junk", "x > 0 y > 0"),
    ("huge_constant", "x < 1e999"),
    ("product_of_signals", "abs(x1 - x2) * y > 1"),
    ("division", "x / 2 > 1"),
    ("past_time_historically", "historically(x > 0)"),
    ("past_time_once", "G[0,4](once[0,2](x > 0))"),
    ("past_time_since", "(a > 0) since (b > 0)"),
    ("past_time_prev", "prev(x) > 0"),
    ("past_time_rise", "F[0,3](rise(a))"),
    ("past_time_fall", "fall(a) -> b"),
    ("past_time_letter_h", "H[0,3](x > 0)"),
    ("past_time_letter_s", "(a > 0) S (b > 0)"),
    ("unless", "(a > 0) unless (b > 0)"),
    ("sqrt", "sqrt(x * 2) >= 1"),
    ("time_units", "G[0:5 s](x > 0)"),
    ("iff_chain", "a ⇔ b ⇔ c"),
]


@pytest.mark.parametrize(("name", "text"), ERROR_CASES, ids=[c[0] for c in ERROR_CASES])
def test_parse_error_golden(name: str, text: str) -> None:
    import os

    with pytest.raises(ParseError) as info:
        parse(text)
    err = info.value
    assert err.line >= 1 and err.column >= 1
    assert err.source == text
    path = GOLDEN / f"parse_error_{name}.txt"
    rendered = str(err) + "\n"
    if os.environ.get("SAFENET_REGEN_GOLDEN"):
        path.write_text(rendered, encoding="utf-8")
    assert rendered == path.read_text(encoding="utf-8")


def test_caret_points_at_the_problem() -> None:
    with pytest.raises(ParseError) as info:
        parse("G[0,3](x > 0) ∧ F[1,2](y $ 1)")
    err = info.value
    assert (err.line, err.column) == (1, 26)
    source_line, caret_line = str(err).splitlines()[1:]
    assert caret_line.index("^") == source_line.index("$")


def test_parse_rejects_non_strings() -> None:
    with pytest.raises(TypeError, match="takes a str"):
        parse(3)  # type: ignore[arg-type]
