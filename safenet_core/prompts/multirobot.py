"""Multi-robot prompts (the paper's path-planning prompt, IV-B and V-D1, for several robots) and their parser.

A :class:`MultiRobotPromptVariant` picks the paper's path-planning augmentations: the agents'
name (robot 1, drone 2, …), the word for the start, the names of the two axes (robot i's signals
are the axes with ``i`` appended: ``a1, b1``) and the brackets around each cell. The answer is one
tag holding one line per robot::

    <paths>
    robot 1: [(0, 1), (0, 2), (0, 2), (0, 1), (1, 1)]
    robot 2: [(2, 1), (1, 1), (0, 1), (0, 0), (0, 0)]
    </paths>

:func:`parse_paths` reads an answer in any variant without knowing which prompt asked: any of
the answer tags, lines labelled with any word and the robot's number (``R2:``, ``drone 2:``,
``2:``, in any order) or unlabelled lines (one robot per line, robot 1 first), and cells as the
path-planning parser reads them (any brackets, any separator). The worked example is a 4×3 map
where the two robots must pass each other through one gap; its answer comes from the planner and
a test checks that it is safe.
"""

from __future__ import annotations

import itertools
import re
from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict

from safenet_core.domains.common import Verdict
from safenet_core.domains.multirobot import Cell, MultiRobotEnv, Paths, Robot, check_plan, spec_formula
from safenet_core.prompts.notation import NOTATIONS, NUMBERS, PARENS, read_representation, symbols
from safenet_core.prompts.pathplanning import (
    AGENTS,
    AXES,
    BRACKETS,
    START_WORDS,
    PathPromptVariant,
)
from safenet_core.prompts.tags import AnswerPieces, find_answer
from safenet_core.stl import Formula

__all__ = [
    "AGENTS",
    "ANSWER_TAG",
    "AXES",
    "BRACKETS",
    "EXAMPLE_ENV",
    "READ_TAGS",
    "START_WORDS",
    "VARIANTS",
    "MultiRobotPromptVariant",
    "ParsedPaths",
    "answer_pieces",
    "classify",
    "example_plan",
    "parse_paths",
    "render_answer",
    "render_prompt",
    "requested_variant",
    "sample_variant",
]

# The augmentations of path planning's prompts (paper V-D1), shared with it.
ANSWER_TAG = "paths"
READ_TAGS = ("paths", "path", "plan", "answer", "output", "trajectories", "trajectory", "sequence")
"""Tags the parser accepts: the one prompts ask for, and the ones models use instead."""


class MultiRobotPromptVariant(PathPromptVariant):
    """One combination of the paper's prompt augmentations, for several robots.

    The fields and :meth:`cell` are path planning's (:class:`PathPromptVariant`); here the agent
    name is numbered (``drone 1``, ``drone 2``) and robot i's signals are the axes with i
    appended (``a2``, ``b2``).
    """

    def label(self, i: int) -> str:
        """The name of robot ``i`` (from 1): ``drone 2``.

        Args:
            i: The robot's number.
        """
        return f"{self.agent} {i}"


VARIANTS: tuple[MultiRobotPromptVariant, ...] = tuple(
    MultiRobotPromptVariant(agent=a, start=s, axes=x, brackets=b, notation=n, parens=p, numbers=u)
    for a, s, x, b, n, p, u in itertools.product(
        AGENTS, START_WORDS, AXES, BRACKETS, NOTATIONS, PARENS, NUMBERS
    )
)

# Two robots that must pass each other through the one gap (1, 1) of a 4×3 map; robot 1 may
# not arrive before step 4, so someone waits or steps aside.
EXAMPLE_ENV = MultiRobotEnv(
    width=4,
    height=3,
    obstacles=((1, 0), (1, 2)),
    robots=(
        Robot(start=(0, 1), goal=(3, 1), t_min=3, lo=4, hi=8),
        Robot(start=(2, 1), goal=(0, 0), t_min=3, lo=0, hi=6),
    ),
    t_g=8,
    level="example",
)

_TEMPLATE = """\
You will be given a grid map, the {start}s of {n} {agents}, their goals, obstacles, and a set of \
rules written in Signal Temporal Logic (STL). Your task is to plan one path for each {agent}, one \
cell per time step, so that together the paths satisfy all the given rules. Here are the details:

<map> {width}×{height} grid; cells are written {cell_form} with {a} from 0 to {wm1} and {b} \
from 0 to {hm1} </map>
<{start_tag}> {starts} </{start_tag}>
<goal> {goals} </goal>
<obstacles> {obstacles} </obstacles>
<rules> {spec} </rules>
<notation> - {sym.always}[t1,t2]: Globally (at every step from t1 to t2), - {sym.eventually}[t1,t2]: \
Eventually (at some step from t1 to t2), - {sym.next}: at the next step, - {sym.until}: Until, \
- {sym.and_}: And, - {sym.or_}: Or, - {sym.not_}: Not, - {sym.implies}: Implies, \
- {sym.comparisons}: comparisons. {a}1 and {b}1 are the coordinates of {agent} 1, {a}2 and {b}2 \
those of {agent} 2, and so on; step 0 is the {start}. </notation>

To solve this problem, follow these steps:
1. Read the rules: which cells must never be entered, where each {agent}'s goal is, and in which \
time window it must be reached.
2. At each step every {agent} moves to one of the four neighbouring cells (left, right, up, down) \
or stays where it is. Diagonal moves and jumps are not allowed.
3. Two {agents} may never be on the same cell at the same step, and two neighbouring {agents} may \
not swap cells in one step: let one of them wait or step aside.
4. If a goal may not be reached before some step, wait or take a detour so that the {agent} \
arrives inside its window.
5. Start each path at its {agent}'s {start} (step 0). Give every path the same number of cells: \
each {agent} that has reached its goal waits there until the last one arrives.
6. Double-check every rule at every step.

Provide your answer in the following format, one line per {agent}:
<{answer}>
{format_lines}
</{answer}>

An example you may refer to:
<example> <map> {ex_width}×{ex_height} grid </map> <{start_tag}> {ex_starts} </{start_tag}> \
<goal> {ex_goals} </goal> <obstacles> {ex_obstacles} </obstacles> <rules> {ex_spec} </rules>
{ex_answer} </example>

Do not attempt to explain or justify your answer. Simply output the answer."""

_ASKED = re.compile(
    r"the (starting point|kickoff point|onset|base|birthplace)s of \d+ \w+.*?"
    r"Provide your answer in the following format, one line per (\w+):\s*<"
    + ANSWER_TAG
    + r">\s*\2 1: \[([\[({])(\w), (\w)([\])}]), ",
    re.DOTALL,
)

# The environment's rules: the first rules tag (the example's come later).
_RULES = re.compile(r"<rules> (.*?) </rules>", re.DOTALL)


def sample_variant(rng: np.random.Generator) -> MultiRobotPromptVariant:
    """A variant drawn uniformly from :data:`VARIANTS`.

    Args:
        rng: The random generator.
    """
    return VARIANTS[int(rng.integers(len(VARIANTS)))]


def answer_pieces(plan: Paths, variant: MultiRobotPromptVariant | None = None) -> AnswerPieces:
    """The answer for a plan in pieces: the tag, one ``robot i: [(x, y), ...]`` line per robot, the tag.

    Args:
        plan: One path per robot, robot 1 first.
        variant: The agents' name and the brackets to write (the paper's wording by default).
    """
    v = variant or MultiRobotPromptVariant()
    lines = [f"{v.label(i)}: [{', '.join(v.cell(c) for c in path)}]" for i, path in enumerate(plan, 1)]
    steps = tuple(line if i == 0 else "\n" + line for i, line in enumerate(lines))
    return AnswerPieces(f"<{ANSWER_TAG}>\n", steps, f"\n</{ANSWER_TAG}>")


def render_answer(plan: Paths, variant: MultiRobotPromptVariant | None = None) -> str:
    """The answer for a plan: one tag, one ``robot i: [(x, y), ...]`` line per robot.

    Args:
        plan: One path per robot, robot 1 first.
        variant: The agents' name and the brackets to write (the paper's wording by default).
    """
    return answer_pieces(plan, variant).text


@lru_cache(maxsize=1)
def example_plan() -> Paths:
    """The planner's plan for :data:`EXAMPLE_ENV`."""
    from safenet_core.planners.multirobot import plan

    found = plan(EXAMPLE_ENV)
    if found is None:  # pragma: no cover - the example is feasible, a test proves it
        raise AssertionError("the prompt example has no safe plan")
    return found


@lru_cache(maxsize=len(AXES))
def _example_formula(axes: tuple[str, str]) -> Formula:
    return spec_formula(EXAMPLE_ENV, axes)


def render_prompt(env: MultiRobotEnv, variant: MultiRobotPromptVariant | None = None) -> str:
    """The full prompt for an environment.

    Args:
        env: The environment.
        variant: The augmentations; robot, starting point, (x, y) and round brackets by default.
    """
    v = variant or MultiRobotPromptVariant()
    axes = (v.axes[0], v.axes[1])
    cell_form = f"{v.brackets[0]}{axes[0]}, {axes[1]}{v.brackets[1]}"

    def cells(cs: tuple[Cell, ...]) -> str:
        return ", ".join(v.state_cell(c) for c in cs) if cs else "none"

    def each(e: MultiRobotEnv, which: str) -> str:
        return "; ".join(
            f"{v.label(i)}: {v.state_cell(getattr(r, which))}" for i, r in enumerate(e.robots, 1)
        )

    return _TEMPLATE.format(
        agent=v.agent,
        agents=v.agent + "s",
        n=env.n,
        start=v.start,
        start_tag=v.start.replace(" ", "_"),
        a=axes[0],
        b=axes[1],
        cell_form=cell_form,
        width=env.width,
        height=env.height,
        wm1=env.width - 1,
        hm1=env.height - 1,
        starts=each(env, "start"),
        goals=each(env, "goal"),
        obstacles=cells(env.obstacles),
        spec=v.rules(env.formula if axes == ("x", "y") else spec_formula(env, axes)),
        sym=symbols(v.notation),
        answer=ANSWER_TAG,
        format_lines="\n".join(f"{v.label(i)}: [{cell_form}, {cell_form}, ...]" for i in range(1, env.n + 1)),
        ex_width=EXAMPLE_ENV.width,
        ex_height=EXAMPLE_ENV.height,
        ex_starts=each(EXAMPLE_ENV, "start"),
        ex_goals=each(EXAMPLE_ENV, "goal"),
        ex_obstacles=cells(EXAMPLE_ENV.obstacles),
        ex_spec=v.rules(_example_formula(axes)),
        ex_answer=render_answer(example_plan(), v),
    )


def requested_variant(prompt: str) -> MultiRobotPromptVariant | None:
    """The variant a prompt of :func:`render_prompt` was written in (``None``: not such a prompt).

    Args:
        prompt: The prompt text.
    """
    m = _ASKED.search(prompt)
    if m is None or m.group(2) not in AGENTS:
        return None
    rules = _RULES.search(prompt)
    representation = read_representation(rules.group(1)) if rules else None
    if representation is None:
        return None
    notation, parens, numbers = representation
    return MultiRobotPromptVariant(
        agent=m.group(2),  # type: ignore[arg-type]
        start=m.group(1),  # type: ignore[arg-type]
        axes=(m.group(4) + m.group(5)),  # type: ignore[arg-type]
        brackets=m.group(3) + m.group(6),  # type: ignore[arg-type]
        notation=notation,
        parens=parens,
        numbers=numbers,
    )


class ParsedPaths(BaseModel):
    """Paths read from model output, or why none could be read.

    Attributes:
        plan: One path per robot, robot 1 first (``None`` when unreadable).
        error: Why the answer cannot be read.
    """

    model_config = ConfigDict(frozen=True)

    plan: Paths | None = None
    error: str | None = None


# ASCII digits only: `\d` would also read Arabic-Indic or Devanagari digits as coordinates.
_NUM = r"[+-]?[0-9]{1,12}(?:\.[0-9]{0,12})?"
_CELL = re.compile(rf"[\[\(\{{]\s*({_NUM})\s*[,;]\s*({_NUM})\s*[\]\)\}}]")
_FILLER = re.compile(r"[\s\[\]\(\)\{\},;:→>\-.]*")
# A robot's label: an optional word (robot, R, drone_) and its number, then a colon.
_LABEL = re.compile(r"(?<![\w.])(?:[A-Za-z][A-Za-z_]{0,15}[ _#-]?)?([0-9]{1,2})[ \t]*:")
_LINES = re.compile(r"[\r\n|]+")


def _short(s: str) -> str:
    s = s.strip(" \t\r\n,;:[](){}")
    return s if len(s) <= 30 else s[:30] + "…"


def _read_cells(body: str) -> tuple[tuple[Cell, ...] | None, str | None]:
    """One robot's cells, or why they cannot be read (as the path-planning parser reads a path)."""
    parts = _CELL.split(body)  # gap, x, y, gap, x, y, …, gap
    if len(parts) >= 4 and _FILLER.fullmatch("".join(parts[0::3])):
        try:
            return tuple(zip(map(int, parts[1::3]), map(int, parts[2::3]), strict=True)), None
        except ValueError:  # a decimal: the careful reader below decides
            pass
    cells: list[Cell] = []
    last = 0
    for m in _CELL.finditer(body):
        gap = body[last : m.start()]
        if not _FILLER.fullmatch(gap):
            return None, f"cannot read {_short(gap)!r} in the path (after {len(cells)} cells)"
        coords = []
        for raw in (m.group(1), m.group(2)):
            value = float(raw)
            if value != int(value):
                return None, f"cell {len(cells)} has the non-integer coordinate {raw}"
            coords.append(int(value))
        cells.append((coords[0], coords[1]))
        last = m.end()
    tail = body[last:]
    if not _FILLER.fullmatch(tail):
        return None, f"cannot read {_short(tail)!r} in the path (after {len(cells)} cells)"
    if not cells:
        return None, "the path contains no cell"
    return tuple(cells), None


def _segments(body: str) -> tuple[list[tuple[int, str]] | None, str | None]:
    """The robots' texts by number: labelled lines, else one robot per non-blank line."""
    labels = list(_LABEL.finditer(body))
    if not labels:
        lines = [s for s in _LINES.split(body) if s.strip()]
        if not lines:
            return None, "the answer contains no path"
        return list(enumerate(lines, 1)), None
    head = body[: labels[0].start()]
    if not _FILLER.fullmatch(head):
        return None, f"cannot read {_short(head)!r} before the first robot's path"
    out: list[tuple[int, str]] = []
    for k, m in enumerate(labels):
        end = labels[k + 1].start() if k + 1 < len(labels) else len(body)
        out.append((int(m.group(1)), body[m.end() : end]))
    numbers = [i for i, _ in out]
    for i in numbers:
        if numbers.count(i) > 1:
            return None, f"robot {i} has {numbers.count(i)} paths"
    missing = [i for i in range(1, len(numbers) + 1) if i not in numbers]
    if missing:
        listed = ", ".join(map(str, sorted(numbers)))
        return None, f"no path for robot {missing[0]} (the paths are labelled {listed})"
    return sorted(out), None


def parse_paths(text: str) -> ParsedPaths:
    """Read one path per robot from an answer in any variant; never raises.

    The answer's tag holds the robots' paths, labelled (``robot 2: […]``, ``R2: …``, ``2: …``;
    the numbers must be 1..n, in any order) or one per line (robot 1 first; ``|`` also separates).
    Each path is read as :func:`~safenet_core.prompts.pathplanning.parse_path` reads one:
    cells in any brackets, any separator, integer-valued decimals as integers. The number of
    paths and their lengths are the domain's rules (:func:`~safenet_core.domains.multirobot.illegal_plan`),
    not the parser's.

    Args:
        text: Raw model output.
    """
    found = find_answer(text, READ_TAGS)
    if found.content is None:
        return ParsedPaths(error=found.error)
    segments, error = _segments(found.content)
    if segments is None:
        return ParsedPaths(error=error)
    paths: list[tuple[Cell, ...]] = []
    for i, segment in segments:
        cells, why = _read_cells(segment)
        if cells is None:
            return ParsedPaths(error=f"robot {i}: {why}")
        paths.append(cells)
    # Integer pairs by construction: skip re-validating every cell.
    return ParsedPaths.model_construct(plan=tuple(paths), error=None)


def classify(env: MultiRobotEnv, text: str) -> Verdict:
    """Safe, unsafe or invalid for raw model output; never raises on any text.

    Args:
        env: The environment the output answers.
        text: Raw model output.
    """
    parsed = parse_paths(text)
    if parsed.plan is None:
        return Verdict(status="invalid", reason=parsed.error)
    return check_plan(env, parsed.plan)
