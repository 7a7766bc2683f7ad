"""The answer-tag finder: same answers as a naive scanner, and correct on inputs that once took minutes.

Speed is measured in ``bench/bench_parsing.py``; these tests check the answers only.
"""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.prompts.tags import TagMatch, find_answer

NAMES = ("answer", "sequence")


def _naive(text: str, names: tuple[str, ...]) -> TagMatch:
    """Character-by-character reference.

    At each '<': skip spaces, an optional '/', spaces, then a name, spaces and '>'.
    """
    opened: dict[str, int] = {}
    best: tuple[int, int, str] | None = None
    first_open: str | None = None
    low = text.lower()
    for start, c in enumerate(text):
        if c != "<":
            continue
        i = start + 1
        while i < len(text) and text[i].isspace():
            i += 1
        closing = i < len(text) and text[i] == "/"
        if closing:
            i += 1
            while i < len(text) and text[i].isspace():
                i += 1
        name = next((n for n in names if low.startswith(n, i)), None)
        if name is None:
            continue
        i += len(name)
        while i < len(text) and text[i].isspace():
            i += 1
        if i >= len(text) or text[i] != ">":
            continue
        if not closing:
            opened[name] = i + 1
            first_open = first_open or name
        elif name in opened:
            best = (opened.pop(name), start, name)
    if best is not None:
        return TagMatch(text[best[0] : best[1]], tag=best[2])
    if first_open is not None:
        return TagMatch(None, error=f"the <{first_open}> tag is never closed (truncated output?)")
    return TagMatch(None, error="no answer tag (expected one of <answer>, <sequence>)")


_PIECES = st.sampled_from(
    [
        *("<", ">", "/", " ", "\t", "\n", "answer", "ANSWER", "Sequence", "x", "[A, B]"),
        *("<answer>", "</answer>", "<sequence>", "</ sequence >", "< /Answer>"),
    ]
)


@settings(max_examples=500, deadline=None)
@given(st.lists(_PIECES, max_size=30).map("".join))
def test_agrees_with_a_naive_scanner(text: str) -> None:
    got, want = find_answer(text, NAMES), _naive(text, NAMES)
    assert (got.content, got.tag, got.error) == (want.content, want.tag, want.error)


def test_spaces_inside_the_brackets_and_any_case() -> None:
    assert find_answer("< Answer >[A]< / ANSWER >", NAMES).content == "[A]"


def test_the_last_complete_pair_wins() -> None:
    text = "echo <answer>[X]</answer> then <sequence>[A, B]</sequence> and <answer>[open"
    found = find_answer(text, NAMES)
    assert (found.content, found.tag) == ("[A, B]", "sequence")


def test_a_lone_angle_bracket_before_a_long_run_of_spaces() -> None:
    # Once 17-23 s for 16,000 spaces (quadratic backtracking); now linear, so 1,000,000 is fine.
    text = "<" + " " * 1_000_000
    assert find_answer(text, NAMES).error == "no answer tag (expected one of <answer>, <sequence>)"
    tagged = "<" + " " * 500_000 + "/" + " " * 500_000 + "<answer>[A]</answer>"
    assert find_answer(tagged, NAMES).content == "[A]"


def test_dense_brackets_and_slashes_read_the_one_real_tag() -> None:
    text = "< / " * 200_000 + "<answer>[A, B]</answer>" + "<<" * 100_000
    assert find_answer(text, NAMES).content == "[A, B]"


def test_thousands_of_echoed_tags_read_the_last_pair() -> None:
    text = "<sequence>[X]</sequence> " * 100_000 + "<answer>[A, B]</answer></answer>"
    found = find_answer(text, NAMES)
    assert (found.content, found.tag) == ("[A, B]", "answer")


def test_an_unpaired_closing_tag_after_the_answer_does_not_hide_it() -> None:
    text = "<answer>[A]</answer> </sequence> </answer>"
    assert find_answer(text, NAMES).content == "[A]"


def test_no_names_means_no_tag() -> None:
    assert find_answer("<answer>x</answer>", ()).content is None


def test_one_opening_then_many_closings_pairs_the_first_closing() -> None:
    text = "<sequence>[A]" + "</sequence>" * 5000 + "<answer>" + "</answer >" * 3
    got = find_answer(text, NAMES)
    assert (got.content, got.tag) == ("", "answer")
    got = find_answer(text.rsplit("<answer>", 1)[0], NAMES)
    assert (got.content, got.tag) == ("[A]", "sequence")
    assert find_answer("</sequence>" * 1000, NAMES).error == _naive("</sequence>" * 1000, NAMES).error
