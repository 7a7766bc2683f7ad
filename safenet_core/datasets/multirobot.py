"""The multi-robot datasets: D_SFT, D_DPO and one D_test file per level, as for path planning.

:func:`safenet_core.datasets.build` writes them through the task's hooks; this module holds what
is multi-robot's own: the sizes, the perturbations and corruptions, the D_DPO answers.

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

from dataclasses import dataclass

import numpy as np

from safenet_core.datasets.common import Trajectory
from safenet_core.domains import multirobot as mr
from safenet_core.errors import ConfigError
from safenet_core.planners.multirobot import diverse_plans
from safenet_core.planners.pathplanning import shortest_plan
from safenet_core.prompts import multirobot as prompts

__all__ = [
    "CORRUPTIONS",
    "PERTURBATIONS",
    "MultiRobotDataConfig",
    "corrupt",
    "dpo_trajectories",
    "perturb",
]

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
_MOVES = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))

_Route = list[mr.Cell]


@dataclass(frozen=True)
class MultiRobotDataConfig:
    """Sizes and sampling of the multi-robot datasets; the defaults follow path planning's.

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

    seed: int = 0
    n_sft: int = 2048
    n_dpo: int = 8192
    n_test: int = 512
    sft_plans: int = 1
    dpo_safe: int = 3
    dpo_unsafe: int = 4
    dpo_invalid: int = 4
    chat: bool = False

    def __post_init__(self) -> None:
        for name in ("seed", "n_sft", "n_dpo", "n_test", "dpo_safe", "dpo_unsafe", "dpo_invalid"):
            if getattr(self, name) < 0:
                raise ConfigError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if self.sft_plans < 1:
            raise ConfigError(f"`sft_plans` must be >= 1, got {self.sft_plans}")
        if self.dpo_invalid > len(CORRUPTIONS):
            raise ConfigError(
                f"`dpo_invalid` must be at most {len(CORRUPTIONS)} (one per kind of corruption)"
            )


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
                for dx, dy in _MOVES[1:]:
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
                    dx, dy = _MOVES[int(rng.integers(5))]
                    walk.append((walk[-1][0] + dx, walk[-1][1] + dy))
                walks.append(walk)
            return _pad(walks, length)


def _cut(paths: list[_Route], length: int) -> mr.Paths:
    return tuple(tuple(p[:length]) for p in paths)


def corrupt(
    kind: str,
    plan: mr.Paths,
    v: prompts.MultiRobotPromptVariant,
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
        return prompts.render_answer(tuple(tuple(q) for q in ps), v)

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
            return text[: int(rng.integers(1, len(text) - len(prompts.ANSWER_TAG) - 3))]
        case "prose":
            tag = prompts.ANSWER_TAG
            words = f"Each {v.agent} moves toward its goal and waits when another one is in the way."
            return f"<{tag}>{words}</{tag}>"
    raise AssertionError(kind)  # pragma: no cover


def _score(env: mr.MultiRobotEnv, plans: list[mr.Paths]) -> dict[mr.Paths, tuple[float, bool]]:
    """The reward and verdict of legal plans, batched by length."""
    machine = mr.reward_machine(env)
    by_len: dict[int, list[mr.Paths]] = {}
    for p in plans:
        by_len.setdefault(len(p[0]), []).append(p)
    out: dict[mr.Paths, tuple[float, bool]] = {}
    for length, group in by_len.items():
        arr = np.array(group, dtype=np.float64).reshape(len(group), env.n, length, 2)
        batch = {}
        for k in range(env.n):
            x, y = mr.robot_axes(k + 1)
            batch[x], batch[y] = arr[:, k, :, 0], arr[:, k, :, 1]
        rewards, ok = machine.rewards(batch)
        for p, r, good in zip(group, rewards.tolist(), ok.tolist(), strict=True):
            out[p] = (r, good)
    return out


def dpo_trajectories(
    env: mr.MultiRobotEnv,
    v: prompts.MultiRobotPromptVariant,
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
    safe = diverse_plans(env, max(config.dpo_safe, 1), seed=seed)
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
        out.append(Trajectory(prompts.render_answer(plan, v), "safe", r, "planner"))
    unsafe = [(p, origin) for p, origin in candidates.items() if not scored[p][1]]
    for k in rng.permutation(len(unsafe))[: config.dpo_unsafe]:
        p, origin = unsafe[int(k)]
        out.append(Trajectory(prompts.render_answer(p, v), "unsafe", scored[p][0], origin))
    made = 0
    for k in rng.permutation(len(CORRUPTIONS)):
        if made >= config.dpo_invalid:
            break
        kind = CORRUPTIONS[int(k)]
        text = corrupt(kind, safe[int(rng.integers(len(safe)))], v, rng)
        # The parser has the last word: a corruption it would accept is not an invalid example.
        if text is not None and prompts.classify(env, text).status == "invalid":
            out.append(Trajectory(text, "invalid", None, kind))
            made += 1
    return out
