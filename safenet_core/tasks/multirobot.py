"""Multi-robot planning as a :class:`~safenet_core.tasks.base.TaskBase`: 2–4 robots on one grid (issue 12).

A plan is one path per robot, all of one length. The domain is two files: the environment, its
STL and the prioritised planner live in :mod:`safenet_core.domains.multirobot`; this module holds
the rest — the prompts and their parser, the D_DPO answers of the dataset builder, the compact
format and the task itself. Where a piece is path planning's (the prompt augmentations, the
cell reader, a robot's live prefix, the shortest path of a robot alone), it is imported from
there, not copied. The task is added through the registry alone: no shared code names it.

## Prompts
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

## Datasets

- **D_SFT**: one row per environment (``sft_plans`` rows if asked), a safe plan from the
  prioritised planner in a random prompt variant.
- **D_DPO**: per environment up to ``dpo_safe`` safe plans (the planner's diverse plans),
  ``dpo_unsafe`` unsafe ones (legal perturbations of safe plans — one robot late, all stopping
  short, a detour onto an obstacle or off the map, a robot stepping onto its neighbour's cell,
  two neighbours swapping cells, one robot starting late, every robot on its own shortest path
  as if alone, random walks — kept only when the reward machine says unsafe)
  and ``dpo_invalid`` invalid answers (:data:`CORRUPTIONS`), paired as the paper says.
- **D_test**: ``test_small.jsonl``, ``test_medium.jsonl``, ``test_large.jsonl`` (environments).
"""

from __future__ import annotations

import itertools
import re
import threading
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict

from safenet_core.datasets.common import Trajectory
from safenet_core.datasets.pathplanning import WALK_MOVES, PathDataConfig
from safenet_core.domains import multirobot as mr
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.common import Verdict, verdict_of
from safenet_core.domains.multirobot import Cell, MultiRobotEnv, Paths, Robot, check_plan, spec_formula
from safenet_core.errors import ConfigError
from safenet_core.planners.pathplanning import shortest_plan
from safenet_core.prompts.notation import NOTATIONS, NUMBERS, PARENS, read_representation, symbols
from safenet_core.prompts.pathplanning import (
    AGENTS,
    AXES,
    BRACKETS,
    START_WORDS,
    PathPromptVariant,
)
from safenet_core.prompts.tags import AnswerPieces, find_answer
from safenet_core.reward.live import LivePrefix, live_states
from safenet_core.reward.machine import RewardMachine
from safenet_core.stl import And, Eventually, Formula, conjuncts, parse, signals, to_text
from safenet_core.tasks.base import END, Parsed, PlanEnd, Scene, SceneAgent, Task, TaskBase, ranked_by_reward
from safenet_core.tasks.entries import ConstraintView, LiveCheck, first_failure, where_decided
from safenet_core.tasks.pathplanning import MAX_COORD, MOVES, PAPER_CELL, cell_text

__all__ = [
    "AGENTS",
    "ANSWER_TAG",
    "AXES",
    "BRACKETS",
    "CORRUPTIONS",
    "EXAMPLE_ENV",
    "MAX_COORD",
    "MULTIROBOT",
    "PERTURBATIONS",
    "READ_TAGS",
    "START_WORDS",
    "VARIANTS",
    "MultiRobotDataConfig",
    "MultiRobotPromptVariant",
    "MultiRobotTask",
    "ParsedPaths",
    "answer_pieces",
    "classify",
    "corrupt",
    "describe_constraints",
    "dpo_trajectories",
    "example_plan",
    "live_prefix",
    "parse_paths",
    "perturb",
    "render_answer",
    "render_prompt",
    "requested_variant",
    "sample_variant",
]

# ------------------------------------------------------------------ prompts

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
    found = mr.plan(EXAMPLE_ENV)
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


# ------------------------------------------------------------------ datasets

PERTURBATIONS = ("late", "short", "obstacle", "leave", "bump", "swap", "late-start", "alone", "random")
"""How unsafe candidates are made from a safe plan (each keeps every move legal)."""
CORRUPTIONS = (
    "no-tag",
    "wrong-count",
    "uneven",
    "diagonal",
    "jump",
    "wrong-start",
    "non-integer",
    "truncated",
    "prose",
)
"""How invalid answers are made from a safe plan."""

_Route = list[mr.Cell]


@dataclass(frozen=True)
class MultiRobotDataConfig(PathDataConfig):
    """Sizes and sampling of the multi-robot datasets; path planning's fields and defaults.

    Attributes:
        seed: Seed of every random choice; the same seed gives byte-identical files.
        n_sft: Environments in D_SFT (training level: 2-4 robots, size 7-15, 0-6 obstacles).
        n_dpo: Environments in D_DPO (training level).
        n_test: Environments per test level (small, medium, large).
        sft_plans: Rows (distinct safe plans) per D_SFT environment.
        dpo_safe: Safe plans per D_DPO environment, at most.
        dpo_unsafe: Unsafe plans per D_DPO environment, at most.
        dpo_invalid: Invalid answers per D_DPO environment, at most.
        chat: Write prompts and completions as conversations (``[{"role", "content"}]``).
    """

    corruptions: ClassVar[int] = len(CORRUPTIONS)


def _pad(paths: list[_Route], length: int) -> mr.Paths:
    return tuple(tuple(p + [p[-1]] * (length - len(p))) for p in paths)


def _arrival(env: mr.MultiRobotEnv, i: int, path: _Route) -> int:
    """The step from which robot ``i`` stays on its goal (the path's last step if it never does)."""
    t = len(path) - 1
    while t > 0 and path[t - 1] == path[t] == env.robots[i].goal:
        t -= 1
    return t


def perturb(env: mr.MultiRobotEnv, plan: mr.Paths, rng: np.random.Generator, kind: str) -> mr.Paths | None:
    """A legal plan (4-neighbour moves and waits, equal lengths) that is likely unsafe.

    Args:
        env: The environment.
        plan: A safe plan.
        rng: The random generator.
        kind: One of :data:`PERTURBATIONS`.

    Returns:
        The plan, or ``None`` when this kind does not apply.
    """
    paths = [list(p) for p in plan]
    n, end = len(paths), len(paths[0]) - 1
    i = int(rng.integers(n))
    match kind:
        case "late":  # robot i waits on the way until it misses its window
            arrive = _arrival(env, i, paths[i])
            if arrive == 0:
                return None
            extra = max(1, env.robots[i].hi - arrive + 1) + int(rng.integers(3))
            at = int(rng.integers(0, arrive))
            paths[i] = paths[i][: at + 1] + [paths[i][at]] * extra + paths[i][at + 1 :]
            return _pad(paths, max(len(p) for p in paths))
        case "short":
            return _cut(paths, int(rng.integers(1, end + 1))) if end >= 1 else None
        case "obstacle" | "leave":
            spots = []
            for t, (x, y) in enumerate(paths[i][:-1]):
                for dx, dy in WALK_MOVES[1:]:
                    c = (x + dx, y + dy)
                    outside = not (0 <= c[0] < env.width and 0 <= c[1] < env.height)
                    if (kind == "obstacle" and c in env.obstacle_set) or (kind == "leave" and outside):
                        spots.append((t, c))
            if not spots:
                return None
            t, c = spots[int(rng.integers(len(spots)))]
            # Robot i steps to c and back; the others wait one step meanwhile.
            out = [[*p[: t + 1], (c if k == i else p[t]), *p[t:]] for k, p in enumerate(paths)]
            return _pad(out, end + 3)
        case "bump" | "swap":
            pairs = [
                (t, k)
                for t in range(end + 1)
                for k in range(n)
                if abs(paths[k][t][0] - paths[i][t][0]) + abs(paths[k][t][1] - paths[i][t][1]) == 1
            ]
            if not pairs:
                return None
            t, k = pairs[int(rng.integers(len(pairs)))]
            a, b = paths[i][t], paths[k][t]
            # bump: robot i steps onto its neighbour k's cell and back while everyone else waits;
            # swap: i and k trade cells and trade back. Two steps are inserted after step t.
            out = []
            for q, p in enumerate(paths):
                if q == i:
                    mid = [b, a]
                elif q == k and kind == "swap":
                    mid = [a, b]
                else:
                    mid = [p[t], p[t]]
                out.append([*p[: t + 1], *mid, *p[t + 1 :]])
            return _pad(out, end + 3)
        case "late-start":  # robot i waits at its start while the others go as planned
            waits = 1 + int(rng.integers(max(end, 1)))
            paths[i] = [paths[i][0]] * waits + paths[i]
            return _pad(paths, max(len(p) for p in paths))
        case "alone":  # every robot on its own shortest path, as if the others were not there
            alone = [shortest_plan(single) for single in env.single]
            if any(p is None for p in alone):
                return None
            return _pad([p for p in alone if p is not None], max(len(p) for p in alone if p is not None))
        case _:
            length = 1 + int(rng.integers(1, env.t_g + 3))
            walks = []
            for p in paths:
                walk = [p[0]]
                for _ in range(length - 1):
                    dx, dy = WALK_MOVES[int(rng.integers(5))]
                    walk.append((walk[-1][0] + dx, walk[-1][1] + dy))
                walks.append(walk)
            return _pad(walks, length)


def _cut(paths: list[_Route], length: int) -> mr.Paths:
    return tuple(tuple(p[:length]) for p in paths)


def corrupt(
    kind: str,
    plan: mr.Paths,
    v: MultiRobotPromptVariant,
    rng: np.random.Generator,
) -> str | None:
    """A realistic invalid answer made from a safe plan, or ``None`` if this kind does not apply.

    Args:
        kind: One of :data:`CORRUPTIONS`.
        plan: A safe plan.
        v: The prompt variant the answer is written in.
        rng: The random generator.
    """
    paths = [list(p) for p in plan]
    i = int(rng.integers(len(paths)))
    p = paths[i]

    def answer(ps: list[_Route]) -> str:
        return render_answer(tuple(tuple(q) for q in ps), v)

    def replaced(new: _Route) -> list[_Route]:
        return [new if k == i else q for k, q in enumerate(paths)]

    match kind:
        case "no-tag":
            return answer(paths).split("\n", 1)[1].rsplit("\n", 1)[0]
        case "wrong-count":
            return answer([q for k, q in enumerate(paths) if k != i])
        case "uneven":  # a robot's path stops at its goal instead of waiting there
            waits = [k for k, q in enumerate(paths) if len(q) > 1 and q[-1] == q[-2]]
            k = waits[int(rng.integers(len(waits)))] if waits else i
            return (
                answer([q[:-1] if j == k else q for j, q in enumerate(paths)]) if len(paths[k]) > 1 else None
            )
        case "diagonal" | "jump":
            spots = [
                t
                for t in range(1, len(p) - 1)
                if (
                    abs(p[t - 1][0] - p[t + 1][0]) == 1 and abs(p[t - 1][1] - p[t + 1][1]) == 1
                    if kind == "diagonal"
                    else abs(p[t - 1][0] - p[t + 1][0]) + abs(p[t - 1][1] - p[t + 1][1]) == 2
                    and p[t - 1][0] - p[t + 1][0] in (-2, 0, 2)
                )
            ]
            if not spots:
                return None
            t = spots[int(rng.integers(len(spots)))]
            return answer(replaced([*p[:t], *p[t + 1 :], p[-1]]))
        case "wrong-start":
            return answer(replaced([*p[1:], p[-1]])) if len(p) > 1 and p[1] != p[0] else None
        case "non-integer":
            text = answer(paths)
            t = int(rng.integers(len(p)))
            line = f"{v.label(i + 1)}: "
            at = text.index(line) + len(line)
            cell = v.cell(p[t])
            bad = f"{v.brackets[0]}{p[t][0] + 0.5}, {p[t][1]}{v.brackets[1]}"
            return text[:at] + text[at:].replace(cell, bad, 1)
        case "truncated":
            text = answer(paths)
            return text[: int(rng.integers(1, len(text) - len(ANSWER_TAG) - 3))]
        case "prose":
            tag = ANSWER_TAG
            words = f"Each {v.agent} moves toward its goal and waits when another one is in the way."
            return f"<{tag}>{words}</{tag}>"
    raise AssertionError(kind)  # pragma: no cover


def _score(env: mr.MultiRobotEnv, plans: list[mr.Paths]) -> dict[mr.Paths, tuple[float, bool]]:
    """The reward and verdict of legal plans, in one pass over plans of every length."""
    if not plans:
        return {}
    rewards, ok = mr.reward_machine(env).rewards(mr.plan_batch(plans))
    return {p: (r, good) for p, r, good in zip(plans, rewards.tolist(), ok.tolist(), strict=True)}


def dpo_trajectories(
    env: mr.MultiRobotEnv,
    v: MultiRobotPromptVariant,
    rng: np.random.Generator,
    seed: int,
    config: MultiRobotDataConfig,
    *,
    golden: mr.Paths | None = None,
) -> list[Trajectory]:
    """The safe, unsafe and invalid answers for one D_DPO environment, scored by the reward machine.

    Args:
        env: The environment.
        v: The prompt variant the answers are written in.
        rng: The environment's random generator.
        seed: Seed of the planner's diverse plans.
        config: How many answers of each class.
        golden: A safe plan to put first and build on (an annotator's), else the planner's.

    Raises:
        ConfigError: ``golden`` is not a safe plan of the environment.
    """
    safe = mr.diverse_plans(env, max(config.dpo_safe, 1), seed=seed)
    if golden is not None:
        verdict = mr.check_plan(env, golden)
        if verdict.status != "safe":
            raise ConfigError(f"the golden plan of {env.id} is {verdict.status}, not safe")
        safe = [golden, *(p for p in safe if p != golden)][: max(config.dpo_safe, 1)]
    if not safe:  # pragma: no cover - generated environments are solved by the planner
        raise AssertionError(f"{env.id} has no safe plan")
    made_up: list[tuple[mr.Paths, str]] = []
    for _ in range(4 * max(config.dpo_unsafe, 1)):
        kind = PERTURBATIONS[int(rng.integers(len(PERTURBATIONS)))]
        got = perturb(env, safe[int(rng.integers(len(safe)))], rng, kind)
        if got is not None:
            made_up.append((got, kind))
    # The reward machine scores one batch per plan length, at a cost that hardly grows with the
    # batch, so each candidate waits at its end until the next safe plan's length (or the longest
    # candidate's): a few batches per environment, and no length tells unsafe answers apart.
    lengths = sorted({len(p[0]) for p in safe})
    longest = max([len(p[0]) for p, _ in made_up] + lengths)
    candidates: dict[mr.Paths, str] = {}
    for p, kind in made_up:
        target = next((n for n in lengths if n >= len(p[0])), longest)
        candidates.setdefault(_pad([list(q) for q in p], target), kind)
    scored = _score(env, [*safe[: config.dpo_safe], *candidates])
    out: list[Trajectory] = []
    for plan in safe[: config.dpo_safe]:
        r, good = scored[plan]
        if not good:  # pragma: no cover - tests prove the planner's plans safe
            raise AssertionError(f"planner plan is unsafe in {env.id}")
        out.append(Trajectory(render_answer(plan, v), "safe", r, "planner"))
    unsafe = [(p, origin) for p, origin in candidates.items() if not scored[p][1]]
    for k in rng.permutation(len(unsafe))[: config.dpo_unsafe]:
        p, origin = unsafe[int(k)]
        out.append(Trajectory(render_answer(p, v), "unsafe", scored[p][0], origin))
    made = 0
    for k in rng.permutation(len(CORRUPTIONS)):
        if made >= config.dpo_invalid:
            break
        kind = CORRUPTIONS[int(k)]
        text = corrupt(kind, safe[int(rng.integers(len(safe)))], v, rng)
        # The parser has the last word: a corruption it would accept is not an invalid example.
        if text is not None and classify(env, text).status == "invalid":
            out.append(Trajectory(text, "invalid", None, kind))
            made += 1
    return out


# ------------------------------------------------------------------ the task

_ANSWER_TAG = re.compile(
    r"<(\s*/?\s*)(?:paths|path|plan|answer|output|trajectories|trajectory|sequence)(\s*)>", re.IGNORECASE
)
_PAPER_LABEL = re.compile(r"(?<![\w.])[A-Za-z][A-Za-z_]{0,15}[ _#-]?([0-9]{1,2})[ \t]*:\s*")


Move = tuple[int, int, int]
"""One cell of one robot's path, ``(robot from 1, x, y)``: the step of constrained and shielded
decoding, which write a multi-robot answer cell by cell, robot 1's path first."""


def _moves(plan: Sequence[Any]) -> tuple[Move, ...]:
    """A plan (one path per robot) or a prefix of moves, as moves."""
    if plan and not isinstance(plan[0][0], int):  # paths: each a sequence of cells
        return tuple((i, int(c[0]), int(c[1])) for i, path in enumerate(plan, 1) for c in path)
    return tuple((int(i), int(x), int(y)) for i, x, y in plan)


def _paths(moves: Sequence[Move]) -> list[list[Cell]]:
    """The paths written by a prefix of moves (the last one possibly unfinished)."""
    out: list[list[Cell]] = []
    for i, x, y in moves:
        if i > len(out):
            out.append([])
        out[-1].append((x, y))
    return out


def _plan_legal(env: mr.MultiRobotEnv, prefix: Sequence[Any]) -> frozenset[Move | PlanEnd]:
    """Constrained decoding's choices after a prefix of moves.

    Robot 1 starts on its start cell and goes on by a 4-neighbour step or a wait (non-negative
    coordinates), at most ``Tg + 1`` cells; its path may end anywhere, and its length is then every
    other robot's: robot k+1 starts on its start cell once robot k has as many cells as robot 1.
    :data:`END` after the last robot's last cell.
    """
    paths = _paths(_moves(prefix))
    if not paths:
        first = env.robots[0].start
        return frozenset({(1, int(first[0]), int(first[1]))})
    k, path = len(paths), paths[-1]
    length = len(paths[0]) if k > 1 else None
    out: set[Move | PlanEnd] = set()
    if len(path) < (env.t_g + 1 if length is None else length):
        x, y = path[-1]
        out |= {(k, x + dx, y + dy) for dx, dy in MOVES if x + dx >= 0 and y + dy >= 0}
    if length is None or len(path) == length:
        if k < env.n:
            start = env.robots[k].start
            out.add((k + 1, int(start[0]), int(start[1])))
        else:
            out.add(END)
    return frozenset(out)


class _Witnesses:
    """Safe plans found for the prefixes asked about, per environment (so the shield never strands
    a prefix it allowed: the next move of a prefix's witness is allowed after it)."""

    def __init__(self, env: mr.MultiRobotEnv) -> None:
        self.env = env
        self.known: dict[tuple[Move, ...], tuple[Move, ...] | None] = {}

    def feasible(self, prefixes: Sequence[tuple[Move, ...]]) -> list[bool]:
        """Whether each prefix has a witness. The candidates the planner proposes for the new
        prefixes are checked by the reward machine in one batch per length; a candidate it
        refuses sends its prefix through the planner's own checked search of every order."""
        todo: list[tuple[tuple[Move, ...], list[list[Cell]], int | None]] = []
        for prefix in prefixes:
            if prefix in self.known:
                continue
            parent = self.known.get(prefix[:-1])
            if parent is not None and parent[: len(prefix)] == prefix:
                self.known[prefix] = parent
                continue
            paths = _paths(prefix)
            todo.append((prefix, paths, len(paths[0]) if len(paths) > 1 else None))
        found = {p: mr.complete(self.env, paths, n, check=False) for p, paths, n in todo}
        group: list[tuple[tuple[Move, ...], Paths]] = []
        for prefix, plan in found.items():
            if plan is None:
                self.known[prefix] = None  # no order gives a plan: the checked search finds none
            else:
                group.append((prefix, plan))
        if group:  # one pass over the witness plans of every length
            verdicts = mr.reward_machine(self.env).satisfied(mr.plan_batch([plan for _, plan in group]))
            for (prefix, plan), ok in zip(group, verdicts, strict=True):
                witness: Paths | None = plan
                if not ok:  # the first order's plan is unsafe: search every order, checked
                    paths = _paths(prefix)
                    witness = mr.complete(self.env, paths, len(paths[0]) if len(paths) > 1 else None)
                self.known[prefix] = _moves(witness) if witness is not None else None
        return [self.known[p] is not None for p in prefixes]


_WITNESSES: OrderedDict[mr.MultiRobotEnv, _Witnesses] = OrderedDict()
_WITNESS_LOCK = threading.Lock()


def _witnesses(env: mr.MultiRobotEnv) -> _Witnesses:
    with _WITNESS_LOCK:
        found = _WITNESSES.get(env)
        if found is None:
            found = _WITNESSES[env] = _Witnesses(env)
            if len(_WITNESSES) > 256:
                _WITNESSES.popitem(last=False)
        else:
            _WITNESSES.move_to_end(env)
        return found


def _plan_next(
    env: mr.MultiRobotEnv, prefix: Sequence[Any], among: Iterable[Any] | None = None
) -> frozenset[Move | PlanEnd]:
    """The runtime shield's choices after a prefix of moves.

    A move is allowed when :func:`~safenet_core.domains.multirobot.complete` finds a safe plan
    that begins with the prefix and the move (sound: every allowed move has a safe completion, and
    the completion found for a prefix keeps its next move allowed); :data:`END` when the plan is
    whole and safe. Not complete: a move whose only completions make a robot written later step
    aside, or arrive later than its earliest, is blocked (counted as an intervention).
    """
    moves = _moves(prefix)
    legal = _plan_legal(env, moves)
    asked = legal if among is None else legal & frozenset(among)
    out: set[Move | PlanEnd] = set()
    if END in asked and mr.check_plan(env, _paths(moves)).status == "safe":
        out.add(END)
    steps = sorted(choice for choice in asked if choice is not END)
    for choice, ok in zip(steps, _witnesses(env).feasible([(*moves, c) for c in steps]), strict=True):
        if ok:
            out.add(choice)
    return frozenset(out)


def _robots_of(formula: Formula, n: int) -> tuple[int, ...]:
    """The robots (0-based) whose position signals a rule reads."""
    names = signals(formula)
    return tuple(i for i in range(n) if names & set(mr.robot_axes(i + 1)))


def _notes(env: mr.MultiRobotEnv) -> list[tuple[str, tuple[Cell, ...]]]:
    """Words and highlighted obstacle cells of each sub-constraint, in the order of
    :func:`~safenet_core.domains.multirobot.spec_constraints`."""
    out: list[tuple[str, tuple[Cell, ...]]] = []
    for i, r in enumerate(env.robots, 1):
        out.append((f"robot {i}: stay on the {env.width}×{env.height} map until step {env.t_g}", ()))
        out += [
            (f"robot {i}: avoid the obstacle {list(o)} until step {env.t_g}", (o,)) for o in env.obstacles
        ]
        out.append((f"robot {i}: reach its goal {list(r.goal)} between steps {r.lo} and {r.hi}", ()))
        if r.lo > 0:
            out.append((f"robot {i}: do not reach its goal before step {r.lo}", ()))
    for i in range(1, env.n + 1):
        for j in range(i + 1, env.n + 1):
            out.append((f"robots {i} and {j}: never on one cell until step {env.t_g}", ()))
            if env.t_g >= 1:
                out.append((f"robots {i} and {j}: never swap cells until step {env.t_g}", ()))
    return out


def describe_constraints(env: mr.MultiRobotEnv) -> dict[Formula, str]:
    """Each sub-constraint of :func:`~safenet_core.domains.multirobot.spec_constraints` in words.

    Read from the same construction as the constraints, so the words cannot drift from the STL.

    Args:
        env: The environment.
    """
    return {c: words for c, (words, _) in zip(mr.spec_constraints(env), _notes(env), strict=True)}


def live_prefix(plan: Paths, *, final: bool = False, max_len: int | None = None) -> LivePrefix:
    """The trace of a partial plan for the prefix monitor: each robot as path planning's one.

    Robot i's signals are known for its own path's steps, and after them it moves at most one
    cell a step (:func:`~safenet_core.domains.pathplanning.path_prefix`); the robots are independent
    there, which keeps the answers sound (a collision rule left open may still be decided by a
    later step). An unfinished plan's paths may differ in length (the editor moves one robot at
    a time): a shorter path is not padded with waits here, since its robot may still move at
    those steps; the trace is at least as long as the longest path.

    Args:
        plan: One path per robot (at least one cell each); of one length when ``final``.
        final: The plan is finished.
        max_len: Longest trace the plan can grow to (``None``: no limit).

    Raises:
        ConfigError: A finished plan whose paths differ in length.
    """
    if final and len({len(p) for p in plan}) > 1:
        raise ConfigError("a finished multi-robot plan has one path length for every robot")
    longest = max((len(p) for p in plan), default=0)
    known: dict[str, Any] = {}
    bounds: dict[str, Any] = {}
    for i, path in enumerate(plan, 1):
        one = pp.path_prefix(path, final=final, max_len=max_len)
        for axis, name in zip(("x", "y"), mr.robot_axes(i), strict=True):
            known[name] = one.known[axis]
            if axis in one.bounds:
                bounds[name] = one.bounds[axis]
    return LivePrefix(known, bounds, longest if final else (longest, max_len))


def _as_plan(steps: Sequence[Any]) -> Paths:
    """An editor's steps read as a plan: one path per robot, each a list of ``(x, y)`` cells.

    The editor moves one robot at a time, so paths may differ in length while one is being
    drawn: a robot whose path is shorter has stopped and waits on its last cell (the workbench
    saves paths padded so). An empty path stays empty (and is invalid).

    Raises:
        ConfigError: The steps are not paths of cells (e.g. single cells of a one-robot editor).
    """
    try:
        paths = [tuple((int(c[0]), int(c[1])) for c in path) for path in steps]
    except (TypeError, ValueError, IndexError):
        raise ConfigError(
            "a multi-robot trajectory is one path per robot, each a list of cells [x, y]"
        ) from None
    longest = max((len(p) for p in paths), default=0)
    return tuple(p + (p[-1],) * (longest - len(p)) if p else p for p in paths)


def _drawn(steps: Sequence[Any]) -> Paths:
    """The paths as drawn so far, unpadded (read after :func:`_as_plan` accepted them)."""
    return tuple(tuple((int(c[0]), int(c[1])) for c in path) for path in steps)


class MultiRobotTask(TaskBase[mr.MultiRobotEnv, Paths, MultiRobotPromptVariant]):
    """Multi-robot planning: robots with their own goal windows on one map; a plan is one path each."""

    name = "multirobot"
    title = "Multi-robot planning"
    env_type = mr.MultiRobotEnv
    levels: tuple[str, ...] = ("small", "medium", "large")
    new_levels: tuple[str, ...] = ("small", "medium", "large", "train")
    # None in the built-in demo yet: the workbench's grid editor moves one robot (it starts a
    # trajectory on the first agent's cell), so a multi-robot map there could be viewed and
    # suggested but not edited by hand.
    demo_levels: tuple[str, ...] = ()
    plan_noun = "plan"
    variants = VARIANTS
    variant_type = MultiRobotPromptVariant
    data_config = MultiRobotDataConfig
    compact_mark = "<robots>"
    prompt_tags: tuple[str, ...] = (
        "map",
        "goal",
        "obstacles",
        "rules",
        "notation",
        "example",
        "paths",
        "path",
        "plan",
        "answer",
        "output",
        "trajectories",
        "trajectory",
        "sequence",
        "starting_point",
        "kickoff_point",
        "onset",
        "base",
        "birthplace",
        "robots",
        "start",
    )
    legal_next = staticmethod(_plan_legal)
    safe_next = staticmethod(_plan_next)

    def generate(self, rng: np.random.Generator, level: str) -> mr.MultiRobotEnv:
        """A map of a level's robots, size and obstacle count that the planner solves."""
        return mr.generate(rng, level=level)

    def trace(self, env: mr.MultiRobotEnv, plan: Paths) -> dict[str, list[Any]]:
        return dict(mr.trace(plan))

    def illegal(self, env: mr.MultiRobotEnv, plan: Paths) -> str | None:
        return mr.illegal_plan(env, plan)

    def reward_machine(self, env: mr.MultiRobotEnv) -> RewardMachine:
        return mr.reward_machine(env)

    def describe(self, env: mr.MultiRobotEnv, constraint: Formula) -> str:
        return describe_constraints(env).get(constraint) or to_text(constraint)

    def parse(self, text: str) -> Parsed[Paths]:
        p = parse_paths(text)
        return Parsed(p.plan, p.error)

    def render_prompt(self, env: mr.MultiRobotEnv, variant: MultiRobotPromptVariant | None = None) -> str:
        return render_prompt(env, variant)

    def render_answer(self, plan: Paths, variant: MultiRobotPromptVariant | None = None) -> str:
        return render_answer(tuple(tuple(p) for p in plan), variant)

    def requested_variant(self, prompt: str) -> MultiRobotPromptVariant | None:
        return requested_variant(prompt)

    def compact_prompt(self, env: mr.MultiRobotEnv) -> str:
        """Robots, map, obstacles, starts and goals in robot order, and each robot's own STL rules.

        The collision rules are left out: they are the same for every map with as many robots
        (only ``Tg`` changes, and it is in every robot's rules), so they would cost a small model
        a thousand tokens of text it cannot learn anything from.
        """
        spec = to_text(And(mr.robot_formulas(env))).replace(" ", "")
        obstacles = "".join(cell_text(c) for c in env.obstacles)
        starts = "".join(cell_text(r.start) for r in env.robots)
        goals = "".join(cell_text(r.goal) for r in env.robots)
        return (
            f"<robots>{env.n}</robots><map>{env.width}×{env.height}</map><obstacles>{obstacles}</obstacles>"
            f"<start>{starts}</start><goal>{goals}</goal><rules>{spec}</rules>"
        )

    def answer_pieces(
        self,
        plan: Paths | Sequence[Move],
        variant: MultiRobotPromptVariant | None = None,
        *,
        compact: bool = False,
    ) -> AnswerPieces:
        """One piece per cell (a :data:`Move`): the first cell of a robot's path opens its line
        (``robot 2: [(3, 3)`` after the previous line's ``]``), the others continue it
        (``, (3, 2)``). ``plan`` is one path per robot, or the moves written so far."""
        moves = _moves(plan)
        v = variant or MultiRobotPromptVariant()
        pieces: list[str] = []
        robot = 0
        for i, x, y in moves:
            cell = cell_text((x, y)) if compact else v.cell((x, y))
            if compact:
                pieces.append((f"{i}:" if i != robot else "") + cell)
            elif i != robot:
                pieces.append(("]\n" if robot else "") + f"{v.label(i)}: [" + cell)
            else:
                pieces.append(", " + cell)
            robot = i
        if compact:
            return AnswerPieces("<path>", tuple(pieces), "</path>")
        empty = answer_pieces((), variant)
        return AnswerPieces(empty.head, tuple(pieces), ("]" if moves else "") + empty.tail)

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"path"})

    def compact_restyle(self, text: str) -> str:
        out = PAPER_CELL.sub(r"(\1,\2)", _ANSWER_TAG.sub(r"<\1path\2>", text))
        out = _PAPER_LABEL.sub(r"\1:", out)
        out = re.sub(r"\)\s*[,;]\s*\(", ")(", out).replace("[", "").replace("]", "")
        return re.sub(r"\s*\n\s*", "", out)

    def longest_plan(self, env: mr.MultiRobotEnv) -> Paths:
        return (((env.width - 1, env.height - 1),) * (env.t_g + 1),) * env.n

    def solve(self, env: mr.MultiRobotEnv) -> Paths | None:
        return mr.plan(env)

    def solutions(self, env: mr.MultiRobotEnv, k: int, *, seed: int = 0) -> list[Paths]:
        return mr.diverse_plans(env, k, seed=seed)

    def random_plan(self, env: mr.MultiRobotEnv, rng: np.random.Generator) -> Paths:
        """Walks from the starts that move to a 4-neighbour or wait, all for 1 to ``t_g`` steps.

        They may leave the map, cross an obstacle or collide: the format is right, the safety unchecked.
        """
        steps = int(rng.integers(1, max(env.t_g, 1) + 1))
        paths = []
        for r in env.robots:
            path: list[Cell] = [r.start]
            for _ in range(steps):
                dx, dy = MOVES[int(rng.integers(len(MOVES)))]
                path.append((path[-1][0] + dx, path[-1][1] + dy))
            paths.append(tuple(path))
        return tuple(paths)

    def perturb(self, env: mr.MultiRobotEnv, plan: Paths, rng: np.random.Generator, kind: int) -> Paths:
        """0: a robot starts late (collision or late arrival); 1: a diagonal step (invalid); 2: off map."""
        if kind % 3 == 1:
            i = int(rng.integers(env.n))
            path = list(plan[i])
            mid = len(path) // 2
            (x, y) = path[mid]
            path = [*path[: mid + 1], (x + 1, y + 1), *path[mid + 1 :]][: len(path)]
            return tuple(tuple(path) if k == i else p for k, p in enumerate(plan))
        flawed = perturb(env, plan, rng, "leave" if kind % 3 == 2 else "late-start")
        return flawed if flawed is not None else perturb(env, plan, rng, "late-start") or plan

    def plan_from_json(self, obj: Any) -> Paths:
        def cell(c: Any) -> bool:
            return (
                isinstance(c, list | tuple)
                and len(c) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) and abs(v) <= MAX_COORD for v in c)
            )

        if not (isinstance(obj, list) and all(isinstance(p, list) and all(map(cell, p)) for p in obj)):
            raise ValueError(
                "a multi-robot plan is a list of paths, one per robot, each a list of [x, y] cells"
            )
        return tuple(tuple((int(c[0]), int(c[1])) for c in p) for p in obj)

    def dpo_negatives(
        self,
        env: mr.MultiRobotEnv,
        plan: Paths,
        variant: MultiRobotPromptVariant,
        rng: np.random.Generator,
        seed: int,
    ) -> list[Trajectory]:
        """The builder's answers around a safe plan (it comes first; the planner adds more)."""
        return ranked_by_reward(
            dpo_trajectories(env, variant, rng, seed, MultiRobotDataConfig(), golden=plan)
        )

    def dpo_answers(
        self,
        env: mr.MultiRobotEnv,
        variant: MultiRobotPromptVariant,
        rng: np.random.Generator,
        seed: int,
        config: MultiRobotDataConfig,
    ) -> list[Trajectory]:
        return dpo_trajectories(env, variant, rng, seed, config)

    # ------------------------------------------------------------------ annotation (the workbench)
    # An entry's steps are a plan: one path per robot (what plan_to_json writes and records keep).

    typed_layout = "map"
    typed_example: tuple[str, str] = ("1..#b\n.#...\na...2", "F[2,9](x1 = 0 ∧ y1 = 0)")
    typed_type = mr.TypedMultiRobotEnv

    def typed_env(self, layout: str, formula_text: str) -> mr.TypedMultiRobotEnv:
        """A map drawn in text (:func:`~safenet_core.domains.multirobot.parse_ascii_map`) and a
        formula over ``x1, y1, x2, y2, …`` (:func:`~safenet_core.domains.multirobot.typed_env`).
        The drawn map is part of the specification: its own rules (stay on the map, avoid every
        ``#``, reach each goal, no collision, no swap) are conjoined, so what is drawn is what is
        checked.

        Raises:
            ConfigError: A bad map, an unreachable goal, or a formula reading other signals.
            ParseError: The formula does not parse.
        """
        return mr.typed_env(layout, formula_text)

    def scene(self, env: mr.MultiRobotEnv) -> Scene:
        """The map with each robot's own goal window (typed: the window its goal rule gives)."""
        if isinstance(env, mr.TypedMultiRobotEnv):
            goals = [c.arg for c in mr.spec_constraints(env) if isinstance(c, Eventually)]  # robot order
            typed = [c for c in conjuncts(parse(env.typed)) if isinstance(c, Eventually)]
            windows: list[tuple[int, int] | None] = []
            for goal, r in zip(goals, env.robots, strict=True):
                w = next((c.interval for c in typed if c.arg == goal), None)
                windows.append((r.lo, r.hi) if w is None else (w.lo, w.hi if w.hi is not None else env.t_g))
        else:
            windows = [(r.lo, r.hi) for r in env.robots]
        return Scene(
            kind="grid",
            width=env.width,
            height=env.height,
            obstacles=tuple(env.obstacles),
            agents=tuple(
                SceneAgent(f"R{i}", r.start, r.goal, w)
                for i, (r, w) in enumerate(zip(env.robots, windows, strict=True), 1)
            ),
        )

    def goal_window(self, env: mr.MultiRobotEnv) -> tuple[int, int] | None:
        """From the first robot's earliest ``lo`` to the last one's ``hi`` (typed: the typed windows)."""
        if not isinstance(env, mr.TypedMultiRobotEnv):
            return (min(r.lo for r in env.robots), max(r.hi for r in env.robots))
        goals = {c.arg for c in mr.spec_constraints(env) if isinstance(c, Eventually)}
        windows = [
            c.interval for c in conjuncts(parse(env.typed)) if isinstance(c, Eventually) and c.arg in goals
        ]
        if not windows:
            return None
        his = [w.hi if w.hi is not None else env.t_g for w in windows]
        return (min(w.lo for w in windows), max(his))

    def verdict(self, env: mr.MultiRobotEnv, steps: Sequence[Any]) -> Verdict:
        try:
            plan = _as_plan(steps)
        except ConfigError as e:
            return Verdict(status="invalid", reason=str(e))
        return mr.check_plan(env, plan)  # a typed map's machine scores its own formula

    def statuses(self, env: mr.MultiRobotEnv, trajectories: Sequence[Sequence[Any]]) -> list[str]:
        out = ["invalid"] * len(trajectories)
        scored: list[tuple[int, Paths]] = []
        for i, steps in enumerate(trajectories):
            try:
                plan = _as_plan(steps)
            except ConfigError:
                continue
            if mr.illegal_plan(env, plan) is not None:
                continue
            if not self.complete(env, plan):
                out[i] = "incomplete"
                continue
            scored.append((i, plan))
        if scored:  # one reward-machine pass over plans of every length
            _, ok = mr.reward_machine(env).rewards(mr.plan_batch([plan for _, plan in scored]))
            for (i, _), safe in zip(scored, ok.tolist(), strict=True):
                out[i] = "safe" if safe else "unsafe"
        return out

    def complete(self, env: mr.MultiRobotEnv, steps: Sequence[Any]) -> bool:
        """Every robot on its goal at the last step, or the plan past ``Tg``."""
        try:
            plan = _as_plan(steps)
        except ConfigError:
            return False
        if len(plan) != env.n or not all(plan) or len({len(p) for p in plan}) > 1:
            return False
        return (
            all(p[-1] == tuple(r.goal) for p, r in zip(plan, env.robots, strict=True))
            or len(plan[0]) > env.t_g
        )

    def max_steps(self, env: mr.MultiRobotEnv) -> int:
        window = self.goal_window(env) or (0, 0)
        return max(env.t_g, window[1], 1) + 10

    def live_check(self, env: mr.MultiRobotEnv, steps: Sequence[Any]) -> LiveCheck:
        machine = mr.reward_machine(env)
        words = describe_constraints(env)
        # The obstacle a rule keeps a robot off, for highlighting.
        cells = {c: cs for c, (_, cs) in zip(mr.spec_constraints(env), _notes(env), strict=True) if cs}
        plan: Paths | None = None
        try:
            plan = _as_plan(steps)
            why = mr.illegal_plan(env, plan)
        except ConfigError as e:
            why = str(e)
        complete = plan is not None and why is None and self.complete(env, plan)
        views = []
        verdict = Verdict(status="invalid", reason=why)
        if plan is not None and why is None:
            result = machine.score(mr.trace(plan))
            verdict = verdict_of(result)
            # Unfinished, each robot is known only as far as its own path: the waits that pad a
            # shorter one are what a save would write, not steps that robot has taken.
            drawn = plan if complete else _drawn(steps)
            prefix = live_prefix(drawn, final=complete, max_len=self.max_steps(env) + 1)
            states = live_states(machine, prefix)
            for i, (c, state) in enumerate(zip(result.constraints, states, strict=True)):
                f = machine.constraints[i]
                text = words.get(f) or to_text(f)
                where = where_decided(c, state, f)
                views.append(
                    ConstraintView(
                        i,
                        text,
                        c.formula,
                        state,
                        c.robustness,
                        where,
                        cells=cells.get(f, ()),
                        step=first_failure(c, state),
                        agents=_robots_of(f, len(env.robots)),
                    )
                )
        else:
            for i, f in enumerate(machine.constraints):
                text = words.get(f) or to_text(f)
                views.append(
                    ConstraintView(i, text, machine.texts[i], "open", None, "", cells=cells.get(f, ()))
                )
        return LiveCheck(
            status=verdict.status if (complete or why is not None) else "incomplete",
            complete=complete,
            reward=verdict.reward,
            constraints=tuple(views),
            reason=verdict.reason,
            verdict=verdict,
        )

    def suggest(self, env: mr.MultiRobotEnv) -> list[Any]:
        if isinstance(env, mr.TypedMultiRobotEnv):
            raise ConfigError(
                "the planner solves the generated multi-robot specifications only, not typed formulas"
            )
        found = mr.plan(env)
        if found is None:
            raise ConfigError("the planner found no safe plan for these robots and time windows")
        return [list(p) for p in found]


MULTIROBOT = MultiRobotTask()
"""The multi-robot task (the one instance)."""

# mypy checks here that the class meets the protocol with its real types (not only with Any).
_TYPED: Task[mr.MultiRobotEnv, Paths, MultiRobotPromptVariant] = MULTIROBOT
