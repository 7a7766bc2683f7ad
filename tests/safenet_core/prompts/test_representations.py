"""The representation augmentations of paper IV-C2 in every task's prompts.

Each prompt variant writes its rules in one of 12 representations (notation × parentheses ×
numbers). Whatever the representation: the rules read back to the environment's formula and name
their representation, the ``<notation>`` legend lists the symbols used, the state's numbers follow
the variant, and the answer format is untouched, so evaluation reads the requested format back
from the prompt and classifies the answer.
"""

from __future__ import annotations

import itertools
import re
from typing import Any

import numpy as np
import pytest

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.planners.pathplanning import shortest_plan
from safenet_core.prompts import blockworld as bw_prompts
from safenet_core.prompts import pathplanning as pp_prompts
from safenet_core.prompts.notation import NOTATIONS, NUMBERS, PARENS, read_representation, symbols
from safenet_core.scoring.formats import requested_format, strict_classify
from safenet_core.stl import parse
from safenet_core.tasks import multirobot as mr_prompts

REPRESENTATIONS = list(itertools.product(NOTATIONS, PARENS, NUMBERS))


def _rules(prompt: str, tag: str) -> str:
    """The environment's rules: the first ``<tag>`` (the worked example's come later)."""
    m = re.search(rf"<{tag}> (.*?) </{tag}>", prompt, re.DOTALL)
    assert m is not None, f"no <{tag}> in the prompt"
    return m.group(1)


def _legend(prompt: str) -> str:
    m = re.search(r"<notation>(.*?)</notation>", prompt, re.DOTALL)
    assert m is not None
    return m.group(1)


def _check_legend(prompt: str, notation: Any) -> None:
    sym = symbols(notation)
    legend = _legend(prompt)
    for spelling, meaning in (
        (sym.and_, "And"),
        (sym.or_, "Or"),
        (sym.not_, "Not"),
        (sym.implies, "Implies"),
    ):
        assert f"- {spelling}: {meaning}" in legend, (notation, legend)
    assert f"- {sym.comparisons}: comparisons" in legend
    others = {"unicode": "∧", "ascii": "&", "words": "- and:"}
    for name, mark in others.items():
        assert (mark in legend) == (name == notation), (notation, name, legend)


@pytest.mark.parametrize(("notation", "parens", "numbers"), REPRESENTATIONS)
def test_block_world_rules_in_every_representation(notation: Any, parens: Any, numbers: Any) -> None:
    env, order = bw.generate(np.random.default_rng(3), 6, pairing="block")
    v = bw_prompts.BlockPromptVariant(
        rules="constraints", answer="output", separator="-", notation=notation, parens=parens, numbers=numbers
    )
    prompt = bw_prompts.render_prompt(env, v)
    rules = _rules(prompt, "constraints")
    assert parse(rules) == env.formula
    assert read_representation(rules) == (notation, parens, numbers)
    example = re.findall(r"<constraints> (.*?) </constraints>", prompt)[1]
    assert parse(example) == bw_prompts.EXAMPLE_FORMULA
    _check_legend(prompt, notation)
    assert ("0.0" in rules) == (numbers == "float") and ("[1.0," in example) == (numbers == "float")
    # The answer format is the variant's, whatever the rules look like; evaluation reads it back.
    fmt = requested_format(prompt)
    assert fmt is not None and fmt.task == "blockworld"
    assert (fmt.variant.answer, fmt.variant.separator) == ("output", "-")
    answer = bw_prompts.render_answer(order, v)
    assert answer == f"<output>[{'-'.join(order)}]</output>"
    assert strict_classify(env, answer, fmt).status == "safe"


@pytest.mark.parametrize(("notation", "parens", "numbers"), REPRESENTATIONS)
def test_path_planning_rules_and_cells_in_every_representation(
    notation: Any, parens: Any, numbers: Any
) -> None:
    env = pp.generate(np.random.default_rng(0), size=(6, 6), obstacles=(2, 2), level="small")
    v = pp_prompts.PathPromptVariant(
        axes="uv", brackets="{}", notation=notation, parens=parens, numbers=numbers
    )
    prompt = pp_prompts.render_prompt(env, v)
    rules = _rules(prompt, "rules")
    assert parse(rules) == pp.spec_formula(env, ("u", "v"))
    assert read_representation(rules) == (notation, parens, numbers)
    _check_legend(prompt, notation)
    sym = symbols(notation)
    assert f"- {sym.always}[t1,t2]: Globally" in _legend(prompt)
    x, y = env.goal
    goal = f"{{{x}.0, {y}.0}}" if numbers == "float" else f"{{{x}, {y}}}"
    assert f"<goal> {goal} </goal>" in prompt
    # The answer stays integer cells in the variant's brackets, as the format line asks.
    assert "<path>[{u, v}, {u, v}, ...]</path>" in prompt
    fmt = requested_format(prompt)
    assert fmt is not None and fmt.task == "pathplanning" and fmt.variant.brackets == "{}"
    plan = shortest_plan(env)
    assert plan is not None
    answer = pp_prompts.render_answer(plan, v)
    assert ".0" not in answer
    assert strict_classify(env, answer, fmt).status == "safe"


@pytest.mark.parametrize(("notation", "parens", "numbers"), REPRESENTATIONS)
def test_multi_robot_prompts_read_back_their_representation(notation: Any, parens: Any, numbers: Any) -> None:
    v = mr_prompts.MultiRobotPromptVariant(agent="car", notation=notation, parens=parens, numbers=numbers)
    prompt = mr_prompts.render_prompt(mr_prompts.EXAMPLE_ENV, v)
    assert parse(_rules(prompt, "rules")) == mr_prompts.EXAMPLE_ENV.formula
    _check_legend(prompt, notation)
    assert mr_prompts.requested_variant(prompt) == v


def test_text_that_is_no_printed_representation_is_not_read() -> None:
    assert read_representation("G[1,2](E = 0) ∧  F[1,1](E ≠ 0)") is None  # two spaces
    assert read_representation("G[1,2](E = 0) & F[1,1](E ≠ 0)") is None  # mixed notation
    assert read_representation("G[1,2](E = ") is None  # not a formula
