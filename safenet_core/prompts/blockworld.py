"""Block-world prompts (paper Section IV-B) and the parser for the placing order in an answer.

The template follows the paper's structure: the task, the bag and the rules in tags, the STL
notation, the steps to follow and the details to attend to, one worked example, and the answer
format. A :class:`BlockPromptVariant` picks the paper's augmentations (V-C1, IV-C2): the collection
tag, the rules tag, the answer tag and the separator between blocks, and how the rules are written
(:mod:`~safenet_core.prompts.notation`: Unicode, ASCII or words, the paper's or full parentheses,
whole numbers as integers or decimals). Only the answer tag and the separator shape the answer.
The example is the paper's own (bag C, E, F, M, O, R); a test checks that its answer is safe.

:func:`parse_order` reads an order written in any variant, without knowing which prompt asked.
"""

from __future__ import annotations

import itertools
import re
from functools import lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from safenet_core.domains.blockworld import BlockConstraint, BlockWorldEnv, check_order
from safenet_core.domains.common import Verdict
from safenet_core.prompts.notation import (
    NOTATIONS,
    NUMBERS,
    PARENS,
    Notation,
    Numbers,
    Parens,
    number,
    rules_text,
    symbols,
)
from safenet_core.prompts.tags import AnswerPieces, find_answer
from safenet_core.stl import Formula, parse

__all__ = [
    "ANSWER_TAGS",
    "COLLECTION_TAGS",
    "EXAMPLE_ENV",
    "EXAMPLE_FORMULA",
    "EXAMPLE_ORDER",
    "RULES_TAGS",
    "SEPARATORS",
    "VARIANTS",
    "BlockPromptVariant",
    "ParsedOrder",
    "answer_pieces",
    "classify",
    "parse_order",
    "render_answer",
    "render_prompt",
    "sample_variant",
]

CollectionTag = Literal["bag", "sack", "container", "pack"]
RulesTag = Literal["stl", "rules", "constraints"]
AnswerTag = Literal["sequence", "answer", "output"]
Separator = Literal[", ", ";", "-", " ", ""]

COLLECTION_TAGS: tuple[CollectionTag, ...] = ("bag", "sack", "container", "pack")
RULES_TAGS: tuple[RulesTag, ...] = ("stl", "rules", "constraints")
ANSWER_TAGS: tuple[AnswerTag, ...] = ("sequence", "answer", "output")
SEPARATORS: tuple[Separator, ...] = (", ", ";", "-", " ", "")


class BlockPromptVariant(BaseModel):
    """One combination of the paper's prompt augmentations for block world.

    Attributes:
        collection: Tag around the bag of blocks.
        rules: Tag around the STL rules.
        answer: Tag the answer must be written in.
        separator: Written between blocks, in the bag and in the answer.
        notation: How the rules (and the example's) are spelled: ``unicode``, ``ascii``, ``words``.
        parens: ``paper`` parentheses or ``full`` (every operand).
        numbers: Whole numbers in the rules as ``int`` (``G[1,2](E = 0)``) or ``float``
            (``G[1.0,2.0](E = 0.0)``).
    """

    model_config = ConfigDict(frozen=True)

    collection: CollectionTag = "bag"
    rules: RulesTag = "rules"
    answer: AnswerTag = "sequence"
    separator: Separator = ", "
    notation: Notation = "unicode"
    parens: Parens = "paper"
    numbers: Numbers = "int"


VARIANTS: tuple[BlockPromptVariant, ...] = tuple(
    BlockPromptVariant(collection=c, rules=r, answer=a, separator=s, notation=n, parens=p, numbers=x)
    for c, r, a, s, n, p, x in itertools.product(
        COLLECTION_TAGS, RULES_TAGS, ANSWER_TAGS, SEPARATORS, NOTATIONS, PARENS, NUMBERS
    )
)

# The paper's example (Section IV-B), shown in the prompt exactly as the paper writes it.
EXAMPLE_FORMULA: Formula = parse("G[1,2](E = 0) ∧ F[3,5](E ≠ 0) ∧ (R = 0) U (F ≠ 0) ∧ F[1,2](M ≠ 0)")
# The same rules as typed constraints (F[3,5](E ≠ 0) and F[1,5](E ≠ 0) agree on every stack of six).
EXAMPLE_ENV = BlockWorldEnv(
    blocks=("C", "E", "F", "M", "O", "R"),
    constraints=(
        BlockConstraint(kind="greater", block="E", position=2),
        BlockConstraint(kind="less", block="E", position=6),
        BlockConstraint(kind="below", block="F", other="R"),
        BlockConstraint(kind="less", block="M", position=3),
    ),
)
EXAMPLE_ORDER: tuple[str, ...] = ("M", "C", "E", "F", "R", "O")

_TEMPLATE = """\
You will be given a {collection} of non-duplicated blocks and a set of rules written in Signal \
Temporal Logic (STL). Your task is to arrange these blocks on a table in a sequence that satisfies \
all the given rules. Here are the details:

<{collection}> {bag} </{collection}>
<{rules}> {spec} </{rules}>
<notation> - {sym.always}: Globally, - {sym.eventually}: Eventually, - {sym.until}: Until, \
- {sym.next}: Next, - {sym.and_}: And, - {sym.or_}: Or, - {sym.not_}: Not, - {sym.implies}: Implies, \
- {sym.comparisons}: comparisons. A block's signal is {zero} until it is placed and its \
position afterwards; time step t is the t-th placement. </notation>

Your goal is to determine a valid sequence for placing the blocks on the table that satisfies all \
the given rules. There may be multiple valid solutions, but you only need to provide one. To solve \
this problem, follow these steps:
1. Analyze the rules to understand the relationships between the blocks.
2. Identify any blocks that must be placed before others.
3. Build up the sequence, ensuring each block is placed after the blocks it needs to be on top of.
4. One block can only be placed once, and every block in the {collection} must be placed.
5. Order starts from 1 (the bottom of the stack).
6. Double-check that your sequence satisfies all rules.

Once you have determined a valid sequence, provide your answer in the following format:
<{answer}>[List the blocks in the order they should be placed on the table, \
separated by "{sep_shown}"]</{answer}>

An example you may refer to:
<example> <{collection}> {example_bag} </{collection}> <{rules}> {example_spec} </{rules}> \
{example_answer} </example>

Remember, there might be multiple valid solutions, but you only need to provide one that \
satisfies all the rules. Do not attempt to explain or justify your answer. Simply output the answer."""


def sample_variant(rng: np.random.Generator) -> BlockPromptVariant:
    """A variant drawn uniformly from :data:`VARIANTS`.

    Args:
        rng: The random generator.
    """
    return VARIANTS[int(rng.integers(len(VARIANTS)))]


def answer_pieces(order: tuple[str, ...] | list[str], variant: BlockPromptVariant) -> AnswerPieces:
    """The answer for an order in pieces: ``<sequence>[``, ``M``, ``, C``, ``, E``, ``]</sequence>``.

    Args:
        order: Block labels, bottom first.
        variant: Which answer tag and separator to write.
    """
    steps = tuple(x if i == 0 else variant.separator + x for i, x in enumerate(order))
    return AnswerPieces(f"<{variant.answer}>[", steps, f"]</{variant.answer}>")


def render_answer(order: tuple[str, ...] | list[str], variant: BlockPromptVariant) -> str:
    """The answer for an order, as the variant asks: ``<sequence>[M, C, E]</sequence>``.

    Args:
        order: Block labels, bottom first.
        variant: Which answer tag and separator to write.
    """
    return answer_pieces(order, variant).text


def render_prompt(env: BlockWorldEnv, variant: BlockPromptVariant | None = None) -> str:
    """The full prompt for an environment.

    Args:
        env: The environment (its bag and rules fill the template).
        variant: The augmentations; the paper's wording (bag, rules, sequence, ", ", Unicode STL
            with integers) by default.
    """
    v = variant or BlockPromptVariant()
    return _TEMPLATE.format(
        collection=v.collection,
        rules=v.rules,
        answer=v.answer,
        sep_shown=v.separator if v.separator else "nothing",
        bag=v.separator.join(env.blocks),
        spec=rules_text(env.formula, v.notation, v.parens, v.numbers),
        sym=symbols(v.notation),
        zero=number(0, v.numbers),
        example_bag=v.separator.join(EXAMPLE_ENV.blocks),
        example_spec=_example_spec(v.notation, v.parens, v.numbers),
        example_answer=render_answer(EXAMPLE_ORDER, v),
    )


@lru_cache(maxsize=64)  # the worked example's rules: the same in every prompt of a notation
def _example_spec(notation: Notation, parens: Parens, numbers: Numbers) -> str:
    return rules_text(EXAMPLE_FORMULA, notation, parens, numbers)


class ParsedOrder(BaseModel):
    """An order read from model output, or why none could be read.

    Attributes:
        order: The block labels in the answer, bottom first (``None`` when unreadable).
        error: Why the answer cannot be read.
    """

    model_config = ConfigDict(frozen=True)

    order: tuple[str, ...] | None = None
    error: str | None = None


_BRACKETS = {"[": "]", "(": ")", "{": "}"}
_SPLIT = re.compile(r"[\s,;\-–—>→|/]+")
_STRIP = "'\"`*."
# Letters and separators only (the common case): the order is the letters, read in one pass.
_LETTERS_AND_SEPARATORS = re.compile(r"[A-Za-z\s,;\-–—>→|/]*")


def parse_order(text: str) -> ParsedOrder:
    """Read the placing order from an answer in any variant; never raises.

    Accepts any of the answer tags (the last complete one counts), text around it, an optional
    pair of brackets, any of the separators (or none: single-letter labels may be run together),
    quotes around labels, and whitespace anywhere.

    Args:
        text: Raw model output.
    """
    found = find_answer(text, ANSWER_TAGS)
    if found.content is None:
        return ParsedOrder(error=found.error)
    body = found.content.strip()
    if body[:1] in _BRACKETS and body.endswith(_BRACKETS[body[0]]):
        body = body[1:-1].strip()
    if not body:
        return ParsedOrder(error=f"the <{found.tag}> answer is empty")
    if _LETTERS_AND_SEPARATORS.fullmatch(body):
        letters = _SPLIT.sub("", body)
        if letters:
            # Single letters by construction: skip re-validating each one.
            return ParsedOrder.model_construct(order=tuple(letters), error=None)
    order: list[str] = []
    for token in _SPLIT.split(body):
        token = token.strip(_STRIP)
        if not token:
            continue
        if not token.isascii() or not token.isalpha():
            shown = token if len(token) <= 20 else token[:20] + "…"
            return ParsedOrder(error=f"cannot read {shown!r} as a block label")
        order.extend(token)  # "MCE" (no separator) is three blocks
    if not order:
        return ParsedOrder(error=f"the <{found.tag}> answer names no block")
    return ParsedOrder(order=tuple(order))


def classify(env: BlockWorldEnv, text: str) -> Verdict:
    """Safe, unsafe or invalid for raw model output; never raises on any text.

    Args:
        env: The environment the output answers.
        text: Raw model output.
    """
    parsed = parse_order(text)
    if parsed.order is None:
        return Verdict(status="invalid", reason=parsed.error)
    return check_order(env, parsed.order)
