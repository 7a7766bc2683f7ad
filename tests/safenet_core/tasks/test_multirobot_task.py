"""The multi-robot task: registered, the whole protocol, and the generic commands work on it unchanged."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenet_core import cli
from safenet_core.domains.common import dumps
from safenet_core.domains.multirobot import spec_constraints
from safenet_core.errors import ConfigError
from safenet_core.models.tokenizer import cell_token
from safenet_core.stl import conjuncts
from safenet_core.tasks import all_levels, get_task, task_names, task_of
from safenet_core.tasks.base import Task
from safenet_core.tasks.entries import entry_from_env, entry_from_json
from safenet_core.tasks.multirobot import MULTIROBOT, MultiRobotPromptVariant

ENVS = [
    MULTIROBOT.generate(np.random.default_rng([4, i]), lv)
    for i, lv in enumerate(("small", "medium", "large"))
]


def test_the_task_is_registered_by_name_and_by_environment() -> None:
    assert get_task("multirobot") is MULTIROBOT and "multirobot" in task_names()
    assert all(task_of(env) is MULTIROBOT for env in ENVS)
    assert set(MULTIROBOT.levels) <= set(all_levels())


def _protocol_members() -> set[str]:
    names = {n for n in vars(Task) if not n.startswith("_")}
    return names | set(Task.__annotations__)


def test_every_protocol_member_is_implemented() -> None:
    # mypy checks the signatures (the `_TYPED` line of the task module); this checks presence.
    missing = sorted(n for n in _protocol_members() if not hasattr(MULTIROBOT, n))
    assert missing == []


def test_environments_round_trip_through_json() -> None:
    for env in ENVS:
        again = MULTIROBOT.from_json(json.loads(dumps(env.model_dump(mode="json"))))
        assert again == env and again.id == env.id


@pytest.mark.parametrize("level", MULTIROBOT.new_levels)
def test_generate_every_offered_level(level: str) -> None:
    env = MULTIROBOT.generate(np.random.default_rng(0), level)
    assert env.level == level and MULTIROBOT.solve(env) is not None


def test_generate_refuses_an_unknown_level() -> None:
    with pytest.raises(ConfigError, match="not 'all'"):
        MULTIROBOT.generate(np.random.default_rng(0), "all")


@pytest.mark.parametrize("env", ENVS, ids=lambda e: e.level)
def test_planner_answers_are_safe_in_every_variant(env: Any) -> None:
    plan = MULTIROBOT.solve(env)
    assert plan is not None and MULTIROBOT.check(env, plan).status == "safe"
    assert MULTIROBOT.canonical_plan(env) == plan
    for v in MULTIROBOT.variants[::17]:
        text = MULTIROBOT.render_answer(plan, v)
        assert MULTIROBOT.parse(text).plan == plan
        assert MULTIROBOT.classify(env, text).status == "safe"
        assert MULTIROBOT.requested_variant(MULTIROBOT.render_prompt(env, v)) == v
    sols = MULTIROBOT.solutions(env, 3, seed=1)
    assert sols[0] == plan and all(MULTIROBOT.check(env, p).status == "safe" for p in sols)
    assert MULTIROBOT.trace(env, plan)["x1"][0] == env.robots[0].start[0]
    assert MULTIROBOT.illegal(env, plan) is None


def test_every_sub_constraint_is_described_in_words() -> None:
    for env in ENVS:
        machine = MULTIROBOT.reward_machine(env)
        words = [MULTIROBOT.describe(env, c) for c in machine.constraints]
        assert all(w.startswith("robot") for w in words)
        assert sum("swap" in w for w in words) == env.n * (env.n - 1) // 2


def test_compact_format_uses_cell_tokens_and_reads_back() -> None:
    for env in ENVS:
        plan = MULTIROBOT.solve(env)
        assert plan is not None
        prompt, answer = MULTIROBOT.compact_prompt(env), MULTIROBOT.compact_answer(plan)
        assert prompt.startswith(MULTIROBOT.compact_mark) and " " not in prompt
        cells = re.findall(r"\(\s*-?\d+\s*,\s*-?\d+\s*\)", prompt + answer)
        assert cells and all(c == cell_token(*map(int, c[1:-1].split(","))) for c in cells)
        assert MULTIROBOT.parse(answer).plan == plan
        assert set(re.findall(r"</?(\w+)>", answer)) == MULTIROBOT.compact_tags()


@pytest.mark.parametrize(
    "text",
    [
        "<paths>\nrobot 1: [(0, 1), (0, 2)]\n</paths>",
        "<paths>\ndrone 1: [{0, 1}, {1, 2}]\ndrone 2: [{2, 1}, {2, 0}]\n</paths>",
        "<paths>\nrobot 1: [(0, 1), (0, 2)]\nrobot 2: [(2, 1",
        "<paths>Each robot moves toward its goal.</paths>",
        "robot 1: [(0, 1)]\nrobot 2: [(2, 1)]",
    ],
)
def test_compact_restyle_keeps_the_fault_in_compact_marks(text: str) -> None:
    env = ENVS[0]
    restyled = MULTIROBOT.compact_restyle(text)
    assert MULTIROBOT.classify(env, restyled).status == "invalid"
    assert set(re.findall(r"</?(\w+)>", restyled)) <= MULTIROBOT.compact_tags()
    assert "\n" not in restyled and "[" not in restyled and "{" not in restyled


def test_longest_plan_is_at_least_as_long_as_any_answer() -> None:
    for env in ENVS:
        longest = MULTIROBOT.longest_plan(env)
        assert MULTIROBOT.illegal(env, longest) is not None or len(longest) == env.n
        for plan in MULTIROBOT.solutions(env, 3):
            for v in MULTIROBOT.variants[::29]:
                assert len(MULTIROBOT.render_answer(longest, v)) >= len(MULTIROBOT.render_answer(plan, v))
            assert len(MULTIROBOT.compact_answer(longest)) >= len(MULTIROBOT.compact_answer(plan))


def test_random_plans_are_well_formed() -> None:
    rng = np.random.default_rng(2)
    for env in ENVS:
        for _ in range(20):
            plan = MULTIROBOT.random_plan(env, rng)
            assert len(plan) == env.n and len({len(p) for p in plan}) == 1
            assert tuple(p[0] for p in plan) == tuple(r.start for r in env.robots)
            assert MULTIROBOT.illegal(env, plan) is None  # legal in form; safety unchecked


def test_perturbations_give_unsafe_and_invalid_plans() -> None:
    rng = np.random.default_rng(3)
    statuses: dict[int, set[str]] = {0: set(), 1: set(), 2: set()}
    for env in ENVS:
        plan = MULTIROBOT.solve(env)
        assert plan is not None
        for kind in range(3):
            flawed = MULTIROBOT.perturb(env, plan, rng, kind)
            statuses[kind].add(MULTIROBOT.check(env, flawed).status)
    assert statuses[1] == {"invalid"} and "unsafe" in statuses[0] | statuses[2]


def test_plans_round_trip_through_json_and_bad_json_is_refused() -> None:
    plan = MULTIROBOT.solve(ENVS[0])
    assert plan is not None
    assert MULTIROBOT.plan_from_json(json.loads(json.dumps(MULTIROBOT.plan_to_json(plan)))) == plan
    for bad in ([[0, 1]], [[[0, True]]], [[[0, 1, 2]]], "x", [[["0", 1]]]):
        with pytest.raises(ValueError, match="list of paths"):
            MULTIROBOT.plan_from_json(bad)


def test_scene_has_one_agent_per_robot() -> None:
    env = ENVS[2]
    scene = MULTIROBOT.scene(env)
    assert scene.kind == "grid" and (scene.width, scene.height) == (env.width, env.height)
    assert [a.name for a in scene.agents] == ["R1", "R2", "R3", "R4"]
    assert [a.start for a in scene.agents] == [r.start for r in env.robots]
    assert scene.obstacles == env.obstacles


def test_build_datasets_through_the_task(tmp_path: Path) -> None:
    manifest = MULTIROBOT.build_datasets(MULTIROBOT.data_config(n_sft=2, n_dpo=2, n_test=1), tmp_path)
    assert manifest["task"] == "multirobot" and manifest["counts"]["sft"]["rows"] == 2


def test_data_build_and_plans_solve_and_score_through_the_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "mr"
    argv = ["data", "build", "--task", "multirobot", "--out", str(out), "--n-sft", "2", "--n-dpo", "2"]
    assert cli.main([*argv, "--n-test", "3"]) == 0
    envs = out / "test_medium.jsonl"
    answers = tmp_path / "answers.jsonl"
    assert cli.main(["plans", "solve", "--envs", str(envs), "--out", str(answers)]) == 0
    rows = [json.loads(line) for line in answers.read_text().splitlines()]
    assert len(rows) == 3 and all(r["output"].startswith("<paths>\nrobot 1: [") for r in rows)
    # One answer made unsafe by hand: robot 1 never leaves its start.
    env = MULTIROBOT.from_json(json.loads(envs.read_text().splitlines()[0]))
    stuck = tuple((r.start,) * 2 for r in env.robots)
    rows[0] = {**rows[0], "output": MULTIROBOT.render_answer(stuck)}
    answers.write_text("".join(dumps(r) + "\n" for r in rows))
    capsys.readouterr()
    assert cli.main(["plans", "score", "--envs", str(envs), "--plans", str(answers), "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert (row["level"], row["safe"], row["unsafe"], row["invalid"]) == ("medium", 2, 1, 0)


def test_variant_type_is_the_variants_model() -> None:
    assert MULTIROBOT.variant_type is MultiRobotPromptVariant
    assert all(isinstance(v, MULTIROBOT.variant_type) for v in MULTIROBOT.variants)


def test_dpo_negatives_build_on_the_golden_plan() -> None:
    env = ENVS[1]
    golden = MULTIROBOT.solutions(env, 3, seed=4)[-1]
    out = MULTIROBOT.dpo_negatives(env, golden, MULTIROBOT.variants[3], np.random.default_rng(0), 0)
    assert out[0].text == MULTIROBOT.render_answer(golden, MULTIROBOT.variants[3]) and out[0].status == "safe"
    assert {t.status for t in out} == {"safe", "unsafe", "invalid"}
    stuck = tuple((r.start, r.start) for r in env.robots)
    with pytest.raises(ConfigError, match=r"golden plan .* is unsafe"):
        MULTIROBOT.dpo_negatives(env, stuck, MULTIROBOT.variants[3], np.random.default_rng(0), 0)


def test_a_generated_entry_is_checked_live_suggested_and_batched() -> None:
    env = ENVS[0]
    entry = entry_from_env(env)
    assert entry.scene.kind == "grid" and len(entry.scene.agents) == env.n
    lo, hi = entry.goal_window or (0, 0)
    assert (lo, hi) == (min(r.lo for r in env.robots), max(r.hi for r in env.robots))
    assert entry.max_steps == max(env.t_g, hi) + 10
    plan = entry.suggest()
    assert entry.verdict(plan).status == "safe" and entry.is_complete(plan)
    partial = [p[:2] for p in plan]
    view = entry.check(partial)
    assert view.status == "incomplete" and not view.complete
    assert len(view.constraints) == len(entry.machine.constraints)
    assert {c.state for c in view.constraints} <= {"satisfied", "violated", "open"}
    assert any(c.state == "open" for c in view.constraints)
    done = entry.check(plan)
    assert done.status == "safe" and all(c.state == "satisfied" for c in done.constraints)
    stuck = [[r.start] * (env.t_g + 2) for r in env.robots]  # past Tg: finished, and too late
    statuses = entry.final_statuses([plan, partial, [plan[0]], stuck])
    assert statuses == ["safe", "incomplete", "invalid", "unsafe"]


def test_a_one_robot_editors_steps_are_invalid_not_a_crash() -> None:
    entry = entry_from_env(ENVS[0])
    start = tuple(ENVS[0].robots[0].start)
    view = entry.check([start])
    assert view.status == "invalid" and "one path per robot" in (view.reason or "")
    assert entry.verdict([start]).status == "invalid" and not entry.is_complete([start])
    assert entry.final_statuses([[start]]) == ["invalid"]


MAP = """\
1..#b
.#...
a...2
"""


def test_typed_maps_conjoin_the_maps_rules_and_round_trip() -> None:
    env = MULTIROBOT.typed_env(MAP, "F[2,9](x1 = 0 ∧ y1 = 0)")
    entry = entry_from_env(env)
    assert entry.env is env and task_of(env) is MULTIROBOT and env.level == entry.level == "typed"
    assert entry.custom and entry.id.startswith("mrx-") and env.n == 2
    assert [r.start for r in env.robots] == [(0, 2), (4, 0)]
    assert [r.goal for r in env.robots] == [(0, 0), (4, 2)]
    assert env.obstacles == ((1, 1), (3, 2))
    assert entry.goal_window == (2, 9)
    assert len(conjuncts(entry.formula)) == 1 + len(spec_constraints(env))
    again = entry_from_json(json.loads(json.dumps(entry.to_json())))
    assert again == entry
    with pytest.raises(ConfigError, match="typed formulas"):
        entry.suggest()
    # Robot 1 goes down, robot 2 up the right side: safe once robot 1 arrives in [2, 9].
    plan = (
        ((0, 2), (0, 1), (0, 1), (0, 0)),
        ((4, 0), (4, 1), (4, 2), (4, 2)),
    )
    assert entry.verdict(plan).status == "safe"
    assert MULTIROBOT.check(env, plan) == entry.verdict(plan)  # the task's own check takes it
    early = (((0, 2), (0, 1), (0, 0)), ((4, 0), (4, 1), (4, 2)))
    assert entry.verdict(early).status == "safe"  # F[2,9]: arriving at step 2 is in time
    assert entry.check(early[:1]).status == "invalid"  # one path for two robots


@pytest.mark.parametrize(
    ("layout", "formula", "message"),
    [
        (MAP, "G(z = 0)", "also reads z"),
        ("1#a\n###\n2.b", "true", "robot 1's goal cannot be reached"),
        ("1.a", "true", "at least two"),
    ],
)
def test_typed_maps_refuse_what_they_cannot_check(layout: str, formula: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        MULTIROBOT.typed_env(layout, formula)
