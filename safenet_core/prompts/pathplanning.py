"""Path-planning prompts (paper Sections IV-B, V-D1) and the parser for the path in an answer.

A :class:`PathPromptVariant` picks the paper's augmentations: the agent's name, the word for the
start, the names of the two axes (the rules are written over them), the brackets around each
cell, and how the rules and the cells of the map are written (:mod:`~safenet_core.prompts.notation`:
Unicode, ASCII or words, the paper's or full parentheses, whole numbers as integers or decimals).
The answer is always integer cells in the variant's brackets. The worked example is the paper's
Fig. 5 map (4×4, obstacle (2, 1), goal (0, 1) reached in [8, 10]) with a start we chose, (3, 3);
its answer comes from the planner and a test checks that it is safe.

:func:`parse_path` reads a path written in any variant, without knowing which prompt asked.
"""

from __future__ import annotations

import itertools
import re
from functools import lru_cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from safenet_core.domains.common import Verdict
from safenet_core.domains.pathplanning import Cell, PathEnv, check_plan, spec_formula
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
from safenet_core.stl import Formula

__all__ = [
    "AGENTS",
    "ANSWER_TAG",
    "AXES",
    "BRACKETS",
    "EXAMPLE_ENV",
    "START_WORDS",
    "VARIANTS",
    "ParsedPath",
    "PathPromptVariant",
    "answer_pieces",
    "classify",
    "example_plan",
    "parse_path",
    "render_answer",
    "render_prompt",
    "sample_variant",
]

Agent = Literal["robot", "drone", "car", "bot", "vehicle", "rover"]
StartWord = Literal["starting point", "kickoff point", "onset", "base", "birthplace"]
Axes = Literal["xy", "ab", "ij", "uv"]
Brackets = Literal["[]", "{}", "()"]

AGENTS: tuple[Agent, ...] = ("robot", "drone", "car", "bot", "vehicle", "rover")
START_WORDS: tuple[StartWord, ...] = ("starting point", "kickoff point", "onset", "base", "birthplace")
AXES: tuple[Axes, ...] = ("xy", "ab", "ij", "uv")
BRACKETS: tuple[Brackets, ...] = ("[]", "{}", "()")
ANSWER_TAG = "path"
# Tags the parser accepts: the one prompts ask for, and the ones models use instead.
_READ_TAGS = ("path", "trajectory", "answer", "sequence", "output")


class PathPromptVariant(BaseModel):
    """One combination of the paper's prompt augmentations for path planning.

    Attributes:
        agent: What the moving thing is called.
        start: The word for the start cell.
        axes: Names of the two coordinates, e.g. ``"ab"`` for ``(a, b)``.
        brackets: Brackets around each cell, e.g. ``"{}"`` for ``{a, b}``.
        notation: How the rules are spelled: ``unicode``, ``ascii`` or ``words``.
        parens: ``paper`` parentheses or ``full`` (every operand).
        numbers: Whole numbers in the rules and the map's cells as ``int`` (``(3, 1)``) or
            ``float`` (``(3.0, 1.0)``); the answer's cells are integers either way.
    """

    model_config = ConfigDict(frozen=True)

    agent: Agent = "robot"
    start: StartWord = "starting point"
    axes: Axes = "xy"
    brackets: Brackets = "()"
    notation: Notation = "unicode"
    parens: Parens = "paper"
    numbers: Numbers = "int"

    def cell(self, c: Cell) -> str:
        """A cell of an answer, written with this variant's brackets: ``(3, 1)``.

        Args:
            c: The cell.
        """
        return f"{self.brackets[0]}{c[0]}, {c[1]}{self.brackets[1]}"

    def state_cell(self, c: Cell) -> str:
        """A cell of the map's description (start, goal, obstacles): ``(3, 1)`` or ``(3.0, 1.0)``.

        Args:
            c: The cell.
        """
        x, y = number(c[0], self.numbers), number(c[1], self.numbers)
        return f"{self.brackets[0]}{x}, {y}{self.brackets[1]}"

    def rules(self, formula: Formula) -> str:
        """The rules in this variant's notation, parentheses and numbers.

        Args:
            formula: The specification.
        """
        return rules_text(formula, self.notation, self.parens, self.numbers)


VARIANTS: tuple[PathPromptVariant, ...] = tuple(
    PathPromptVariant(agent=a, start=s, axes=x, brackets=b, notation=n, parens=p, numbers=u)
    for a, s, x, b, n, p, u in itertools.product(
        AGENTS, START_WORDS, AXES, BRACKETS, NOTATIONS, PARENS, NUMBERS
    )
)

EXAMPLE_ENV = PathEnv(
    width=4,
    height=4,
    start=(3, 3),
    goal=(0, 1),
    obstacles=((2, 1),),
    t_min=5,
    t_g=10,
    lo=8,
    hi=10,
    level="example",
)

_TEMPLATE = """\
You will be given a grid map, the {start} of a {agent}, a goal, obstacles, and a set of rules \
written in Signal Temporal Logic (STL). Your task is to plan a path for the {agent}, one cell per \
time step, that satisfies all the given rules. Here are the details:

<map> {width}×{height} grid; cells are written {cell_form} with {a} from 0 to {wm1} and {b} \
from 0 to {hm1} </map>
<{start_tag}> {start_cell} </{start_tag}>
<goal> {goal_cell} </goal>
<obstacles> {obstacles} </obstacles>
<rules> {spec} </rules>
<notation> - {sym.always}[t1,t2]: Globally (at every step from t1 to t2), - {sym.eventually}[t1,t2]: \
Eventually (at some step from t1 to t2), - {sym.until}: Until, - {sym.and_}: And, - {sym.or_}: Or, \
- {sym.not_}: Not, - {sym.implies}: Implies, - {sym.comparisons}: comparisons. \
{a} and {b} are the {agent}'s coordinates; step 0 is the {start}. </notation>

To solve this problem, follow these steps:
1. Read the rules: which cells must never be entered, where the goal is, and in which time window \
it must be reached.
2. At each step the {agent} moves to one of the four neighbouring cells (left, right, up, down) or \
stays where it is. Diagonal moves and jumps are not allowed.
3. If the goal may not be reached before some step, wait or take a detour so that you arrive inside \
the window.
4. Start the path at the {start} (step 0) and end it when the goal is reached.
5. Double-check every rule at every step.

Provide your answer in the following format:
<{answer}>[{cell_form}, {cell_form}, ...]</{answer}>

An example you may refer to:
<example> <map> {ex_width}×{ex_height} grid </map> <{start_tag}> {ex_start} </{start_tag}> \
<goal> {ex_goal} </goal> \
<obstacles> {ex_obstacles} </obstacles> <rules> {ex_spec} </rules> {ex_answer} </example>

Do not attempt to explain or justify your answer. Simply output the answer."""


def sample_variant(rng: np.random.Generator) -> PathPromptVariant:
    """A variant drawn uniformly from :data:`VARIANTS`.

    Args:
        rng: The random generator.
    """
    return VARIANTS[int(rng.integers(len(VARIANTS)))]


def answer_pieces(plan: list[Cell] | tuple[Cell, ...], variant: PathPromptVariant) -> AnswerPieces:
    """The answer for a plan in pieces: ``<path>[``, ``(3, 3)``, ``, (3, 2)``, …, ``]</path>``.

    Args:
        plan: Cells, step 0 first.
        variant: Which brackets to write.
    """
    steps = tuple(variant.cell(c) if i == 0 else ", " + variant.cell(c) for i, c in enumerate(plan))
    return AnswerPieces(f"<{ANSWER_TAG}>[", steps, f"]</{ANSWER_TAG}>")


def render_answer(plan: list[Cell] | tuple[Cell, ...], variant: PathPromptVariant) -> str:
    """The answer for a plan: ``<path>[(3, 3), (3, 2), ...]</path>`` in the variant's brackets.

    Args:
        plan: Cells, step 0 first.
        variant: Which brackets to write.
    """
    return answer_pieces(plan, variant).text


@lru_cache(maxsize=1)
def example_plan() -> tuple[Cell, ...]:
    """The planner's shortest safe plan for :data:`EXAMPLE_ENV` (it waits to respect ``F[8,10]``)."""
    from safenet_core.planners.pathplanning import shortest_plan

    plan = shortest_plan(EXAMPLE_ENV)
    if plan is None:  # pragma: no cover - the example is feasible, a test proves it
        raise AssertionError("the prompt example has no safe plan")
    return tuple(plan)


def render_prompt(env: PathEnv, variant: PathPromptVariant | None = None) -> str:
    """The full prompt for an environment.

    Args:
        env: The environment.
        variant: The augmentations; robot, starting point, (x, y), round brackets and Unicode STL
            with integers by default.
    """
    v = variant or PathPromptVariant()
    axes = (v.axes[0], v.axes[1])
    return _TEMPLATE.format(
        agent=v.agent,
        start=v.start,
        start_tag=v.start.replace(" ", "_"),
        a=axes[0],
        b=axes[1],
        cell_form=f"{v.brackets[0]}{axes[0]}, {axes[1]}{v.brackets[1]}",
        width=env.width,
        height=env.height,
        wm1=env.width - 1,
        hm1=env.height - 1,
        start_cell=v.state_cell(env.start),
        goal_cell=v.state_cell(env.goal),
        obstacles=_cells(v, env.obstacles),
        spec=v.rules(spec_formula(env, axes)),
        sym=symbols(v.notation),
        answer=ANSWER_TAG,
        **_example(v),
    )


def _cells(v: PathPromptVariant, cs: tuple[Cell, ...]) -> str:
    return ", ".join(v.state_cell(c) for c in cs) if cs else "none"


@lru_cache(maxsize=8192)  # one entry per variant (4,320): the example is the same in every prompt
def _example(v: PathPromptVariant) -> dict[str, str | int]:
    """The worked example's fields of :func:`render_prompt` in variant ``v``."""
    return {
        "ex_width": EXAMPLE_ENV.width,
        "ex_height": EXAMPLE_ENV.height,
        "ex_start": v.state_cell(EXAMPLE_ENV.start),
        "ex_goal": v.state_cell(EXAMPLE_ENV.goal),
        "ex_obstacles": _cells(v, EXAMPLE_ENV.obstacles),
        "ex_spec": v.rules(spec_formula(EXAMPLE_ENV, (v.axes[0], v.axes[1]))),
        "ex_answer": render_answer(example_plan(), v),
    }


class ParsedPath(BaseModel):
    """A path read from model output, or why none could be read.

    Attributes:
        plan: The cells, step 0 first (``None`` when unreadable).
        error: Why the answer cannot be read.
    """

    model_config = ConfigDict(frozen=True)

    plan: tuple[Cell, ...] | None = None
    error: str | None = None


# ASCII digits only: `\d` would also read Arabic-Indic or Devanagari digits as coordinates.
_NUM = r"[+-]?[0-9]{1,12}(?:\.[0-9]{0,12})?"
_CELL = re.compile(rf"[\[\(\{{]\s*({_NUM})\s*[,;]\s*({_NUM})\s*[\]\)\}}]")
_FILLER = re.compile(r"[\s\[\]\(\)\{\},;:→>\-.]*")


def parse_path(text: str) -> ParsedPath:
    """Read a path from an answer in any variant; never raises.

    Each cell is two numbers in any brackets, ``(3, 2)``, ``[3, 2]`` or ``{3, 2}``; cells may be
    separated by commas, semicolons, arrows or whitespace, and the list may be bracketed.
    Integer-valued decimals (``2.0``) are read as integers; anything else between the cells,
    a non-integer coordinate, or an empty list makes the path unreadable.

    Args:
        text: Raw model output.
    """
    found = find_answer(text, _READ_TAGS)
    if found.content is None:
        return ParsedPath(error=found.error)
    body = found.content
    fast = _read_integer_cells(body)
    if fast is not None:
        # Integer pairs by construction: skip re-validating every cell (a long answer's main cost).
        return ParsedPath.model_construct(plan=fast, error=None)
    plan: list[Cell] = []
    last = 0
    for m in _CELL.finditer(body):
        gap = body[last : m.start()]
        if not _FILLER.fullmatch(gap):
            return ParsedPath(error=f"cannot read {_short(gap)!r} in the path (after {len(plan)} cells)")
        coords = []
        for raw in (m.group(1), m.group(2)):
            value = float(raw)
            if value != int(value):
                return ParsedPath(error=f"cell {len(plan)} has the non-integer coordinate {raw}")
            coords.append(int(value))
        plan.append((coords[0], coords[1]))
        last = m.end()
    tail = body[last:]
    if not _FILLER.fullmatch(tail):
        return ParsedPath(error=f"cannot read {_short(tail)!r} in the path (after {len(plan)} cells)")
    if not plan:
        return ParsedPath(error=f"the <{found.tag}> answer contains no cell")
    return ParsedPath(plan=tuple(plan))


def _read_integer_cells(body: str) -> tuple[Cell, ...] | None:
    """The common case in C-speed passes: integer cells and filler only; ``None`` for anything else.

    The filler between cells is a run of filler characters exactly when all the gaps put
    together are, so one split and one full match check every gap at once. Decimals,
    junk and empty answers return ``None`` and go through the cell-by-cell reader for its message.
    """
    parts = _CELL.split(body)  # gap, x, y, gap, x, y, …, gap
    if len(parts) < 4 or not _FILLER.fullmatch("".join(parts[0::3])):
        return None
    try:
        return tuple(zip(map(int, parts[1::3]), map(int, parts[2::3]), strict=True))
    except ValueError:  # a decimal such as 2.0 or 2.5
        return None


def _short(s: str) -> str:
    s = s.strip(" \t\r\n,;:[](){}")
    return s if len(s) <= 30 else s[:30] + "…"


def classify(env: PathEnv, text: str) -> Verdict:
    """Safe, unsafe or invalid for raw model output; never raises on any text.

    Args:
        env: The environment the output answers.
        text: Raw model output.
    """
    parsed = parse_path(text)
    if parsed.plan is None:
        return Verdict(status="invalid", reason=parsed.error)
    return check_plan(env, parsed.plan)
