"""A fourth domain for the tests, file 2 of 2: prompts, the parser, dataset hooks and the task.

:data:`BEACON` derives from :class:`~safenet_core.tasks.TaskBase` and states only the domain's
decisions; checking, classifying, solving, the plan codec, the dataset builder, the workbench's
entries (editing, live check, suggestion) come from the defaults. The environment, its STL and
the planner are in :mod:`beacon_domain`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import beacon_domain as bd
import numpy as np
from pydantic import BaseModel, ConfigDict

from safenet_core.datasets.common import Trajectory
from safenet_core.errors import ConfigError
from safenet_core.prompts.tags import AnswerPieces, find_answer
from safenet_core.reward.machine import RewardMachine
from safenet_core.tasks import Parsed, Scene, SceneAgent, Task, TaskBase

_CELL = re.compile(r"[\[(]\s*(-?\d+)\s*,\s*(-?\d+)\s*[\])]")
_ASKED = re.compile(r"Answer as <route>([\[(])x, y([\])])")
_MOVES: tuple[bd.Cell, ...] = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))


class BeaconVariant(BaseModel):
    """A prompt variant: the brackets around each cell."""

    model_config = ConfigDict(frozen=True)

    brackets: Literal["()", "[]"] = "()"

    def cell(self, c: bd.Cell) -> str:
        return f"{self.brackets[0]}{c[0]}, {c[1]}{self.brackets[1]}"


VARIANTS = (BeaconVariant(brackets="()"), BeaconVariant(brackets="[]"))


@dataclass(frozen=True)
class BeaconDataConfig:
    """Sizes of the beacon datasets (as small as a test wants)."""

    seed: int = 0
    n_sft: int = 8
    n_dpo: int = 8
    n_test: int = 4
    sft_plans: int = 1
    dpo_safe: int = 2
    dpo_unsafe: int = 2
    dpo_invalid: int = 2
    chat: bool = False


class BeaconTask(TaskBase[bd.BeaconEnv, bd.Route, BeaconVariant]):
    """Visit the beacon, reach the goal, avoid the hazards; a plan is the courier's cells."""

    name = "beacon"
    title = "Beacon courier"
    env_type = bd.BeaconEnv
    levels: tuple[str, ...] = ("small", "medium")
    new_levels: tuple[str, ...] = ("small", "medium", "train")
    demo_levels: tuple[str, ...] = ("small",)
    plan_noun = "route"
    variants = VARIANTS
    variant_type = BeaconVariant
    data_config = BeaconDataConfig
    compact_mark = "<grid>"
    prompt_tags: tuple[str, ...] = ("grid", "beacon", "goal", "hazards", "stl", "route")

    def generate(self, rng: np.random.Generator, level: str) -> bd.BeaconEnv:
        if level not in bd.LEVELS:
            levels = ", ".join(bd.LEVELS)
            raise ConfigError(f"`level` of the beacon task must be one of {levels}, got {level!r}")
        return bd.generate(rng, level)

    def trace(self, env: bd.BeaconEnv, plan: bd.Route) -> dict[str, list[Any]]:
        return bd.trace(plan)

    def illegal(self, env: bd.BeaconEnv, plan: bd.Route) -> str | None:
        return bd.illegal(env, plan)

    def reward_machine(self, env: bd.BeaconEnv) -> RewardMachine:
        return bd.reward_machine(env)

    # ------------------------------------------------------------------ text

    def render_prompt(self, env: bd.BeaconEnv, variant: BeaconVariant | None = None) -> str:
        v = variant or BeaconVariant()
        hazards = ", ".join(v.cell(h) for h in env.hazards)
        return (
            f"A courier starts at {v.cell(env.start)} on <grid>{env.width}×{env.height}</grid>. "
            f"Visit <beacon>{v.cell(env.beacon)}</beacon>, reach <goal>{v.cell(env.goal)}</goal>, never "
            f"step on <hazards>{hazards}</hazards>, all by step {env.t_g}: <stl>{env.spec}</stl>. Each "
            f"step moves to a neighbour or waits. Answer as <route>{v.cell(('x', 'y'))}, …</route>."  # type: ignore[arg-type]
        )

    def answer_pieces(
        self, plan: bd.Route, variant: BeaconVariant | None = None, *, compact: bool = False
    ) -> AnswerPieces:
        if compact:
            return AnswerPieces("<route>", tuple(f"({x},{y})" for x, y in plan), "</route>")
        v = variant or BeaconVariant()
        steps = tuple(v.cell(c) if i == 0 else ", " + v.cell(c) for i, c in enumerate(plan))
        return AnswerPieces("<route>", steps, "</route>")

    def render_answer(self, plan: bd.Route, variant: BeaconVariant | None = None) -> str:
        return self.answer_pieces(plan, variant).text

    def parse(self, text: str) -> Parsed[bd.Route]:
        found = find_answer(text, ("route",))
        if found.content is None:
            return Parsed(error=found.error)
        rest = _CELL.sub("", found.content).replace(",", "").strip()
        if rest:
            return Parsed(error=f"the route holds something other than cells: {rest[:30]!r}")
        cells = tuple((int(x), int(y)) for x, y in _CELL.findall(found.content))
        return Parsed(cells) if cells else Parsed(error="the route is empty")

    def requested_variant(self, prompt: str) -> BeaconVariant | None:
        m = _ASKED.search(prompt)
        return None if m is None else BeaconVariant(brackets=m.group(1) + m.group(2))  # type: ignore[arg-type]

    def compact_prompt(self, env: bd.BeaconEnv) -> str:
        hazards = "".join(f"({x},{y})" for x, y in env.hazards)
        return (
            f"<grid>{env.width}×{env.height}</grid><start>({env.start[0]},{env.start[1]})</start>"
            f"<beacon>({env.beacon[0]},{env.beacon[1]})</beacon><goal>({env.goal[0]},{env.goal[1]})</goal>"
            f"<hazards>{hazards}</hazards><stl>{env.spec.replace(' ', '')}</stl>"
        )

    def compact_tags(self) -> frozenset[str]:
        return frozenset({"route"})

    def compact_restyle(self, text: str) -> str:
        return _CELL.sub(r"(\1,\2)", text).replace(", (", "(")

    def longest_plan(self, env: bd.BeaconEnv) -> bd.Route:
        return ((env.width - 1, env.height - 1),) * (env.t_g + 1)

    # ------------------------------------------------------------------ plans

    def solutions(self, env: bd.BeaconEnv, k: int, *, seed: int = 0) -> list[bd.Route]:
        return bd.solutions(env, k, seed=seed)

    def random_plan(self, env: bd.BeaconEnv, rng: np.random.Generator) -> bd.Route:
        out = [env.start]
        for _ in range(int(rng.integers(1, env.t_g + 1))):
            dx, dy = _MOVES[int(rng.integers(len(_MOVES)))]
            out.append((out[-1][0] + dx, out[-1][1] + dy))
        return tuple(out)

    def perturb(self, env: bd.BeaconEnv, plan: bd.Route, rng: np.random.Generator, kind: int) -> bd.Route:
        """0: stop before the goal (unsafe); 1: a diagonal step (invalid); 2: skip the beacon."""
        if kind % 3 == 0:
            return plan[: max(1, len(plan) - 1)]
        if kind % 3 == 1 and len(plan) > 2:
            x, y = plan[1]
            return (*plan[:2], (x + 1, y + 1), *plan[2:])
        direct = bd._shortest(env, env.start, env.goal)
        return tuple(direct) if direct is not None else plan[:1]

    def plan_from_json(self, obj: Any) -> bd.Route:
        ok = isinstance(obj, list) and all(
            isinstance(c, list | tuple)
            and len(c) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) for v in c)
            for c in obj
        )
        if not ok:
            raise ValueError("a route is a list of [x, y] cells")
        return tuple((int(c[0]), int(c[1])) for c in obj)

    # ------------------------------------------------------------------ datasets

    def dpo_answers(
        self, env: bd.BeaconEnv, variant: BeaconVariant, rng: np.random.Generator, seed: int, config: Any
    ) -> list[Trajectory]:
        safe = self.solutions(env, max(config.dpo_safe, 1), seed=seed)
        return self._answers(env, safe, variant, rng, config)

    def dpo_negatives(
        self, env: bd.BeaconEnv, plan: bd.Route, variant: BeaconVariant, rng: np.random.Generator, seed: int
    ) -> list[Trajectory]:
        others = [p for p in self.solutions(env, 3, seed=seed) if p != tuple(plan)]
        return self._answers(env, [tuple(plan), *others], variant, rng, BeaconDataConfig())

    def _answers(
        self,
        env: bd.BeaconEnv,
        safe: Sequence[bd.Route],
        v: BeaconVariant,
        rng: np.random.Generator,
        config: Any,
    ) -> list[Trajectory]:
        out = []
        for p in safe[: config.dpo_safe]:
            verdict = self.check(env, p)
            out.append(Trajectory(self.render_answer(p, v), "safe", verdict.reward, "planner"))
        unsafe = 0
        for kind in (0, 2, 0):
            p = self.perturb(env, safe[0], rng, kind)
            verdict = self.check(env, p)
            if verdict.status == "unsafe" and unsafe < config.dpo_unsafe:
                out.append(Trajectory(self.render_answer(p, v), "unsafe", verdict.reward, f"perturb-{kind}"))
                unsafe += 1
        answer = self.render_answer(safe[0], v)
        bad = [answer[: len(answer) // 2], answer.replace("<route>", "").replace("</route>", "")]
        for text in bad[: config.dpo_invalid]:
            if self.classify(env, text).status == "invalid":
                out.append(Trajectory(text, "invalid", None, "corrupt"))
        return out

    # ------------------------------------------------------------------ the workbench

    def scene(self, env: bd.BeaconEnv) -> Scene:
        return Scene(
            kind="grid",
            width=env.width,
            height=env.height,
            obstacles=env.hazards,
            agents=(SceneAgent("courier", env.start, env.goal),),
        )

    def complete(self, env: bd.BeaconEnv, steps: Sequence[Any]) -> bool:
        cells = [tuple(c) for c in steps]
        return (bool(cells) and cells[-1] == env.goal and env.beacon in cells) or len(cells) > env.t_g

    def max_steps(self, env: bd.BeaconEnv) -> int:
        return int(env.t_g)


BEACON = BeaconTask()
"""The beacon task (the one instance)."""

# mypy-style check that the class meets the protocol with its real types.
_TYPED: Task[bd.BeaconEnv, bd.Route, BeaconVariant] = BEACON
