"""A typed environment (a layout and a formula the user typed) is an environment of its task.

It is the task's typed model (level ``typed``, its own formula and content-hash id), its JSON is
its ``model_dump(mode="json")`` and the one loader (:func:`~safenet_core.tasks.envs.env_from_json`)
reads it back; the task's hooks take it as they take a generated one.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.domains import blockworld as bw
from safenet_core.domains import multirobot as mr
from safenet_core.domains import pathplanning as pp
from safenet_core.errors import ConfigError
from safenet_core.tasks import get_task, task_of
from safenet_core.tasks.entries import entry_from_env, entry_from_json, typed_entry
from safenet_core.tasks.envs import env_from_json, iter_envs

# The ids and JSON that sessions have written since typed environments exist: they must not move.
EXAMPLE_IDS = {
    "blockworld": "bwx-f5d888b8807d5d8c",
    "pathplanning": "ppx-e774539f1a6a417c",
    "multirobot": "mrx-a3069555b7ed35fa",
}
TYPES = {
    "blockworld": bw.TypedBlockWorldEnv,
    "pathplanning": pp.TypedPathEnv,
    "multirobot": mr.TypedMultiRobotEnv,
}


@pytest.mark.parametrize("name", sorted(EXAMPLE_IDS))
def test_the_typed_example_is_an_env_of_its_task_and_reads_back(name: str) -> None:
    task = get_task(name)
    env = task.typed_env(*task.typed_example)
    assert isinstance(env, TYPES[name]) and task.typed_type is TYPES[name]
    assert task_of(env) is task and env.task == name and env.level == "typed" and env.custom
    assert env.id == EXAMPLE_IDS[name] and env.spec
    obj = json.loads(json.dumps(env.model_dump(mode="json")))
    assert list(obj)[:4] == ["task", "custom", "formula", "id"] and obj["custom"] is True
    assert env_from_json(obj) == env
    entry = entry_from_env(env)
    assert entry.to_json() == obj and entry_from_json(obj) == entry == typed_entry(name, *task.typed_example)
    assert (entry.id, entry.task, entry.level, entry.formula) == (env.id, name, "typed", env.formula)
    assert entry.typed == obj["formula"] and entry.scene == task.scene(env)


def test_a_typed_bag_writes_the_json_sessions_hold() -> None:
    env = bw.typed_env("F E D C B A", "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)")
    assert env.model_dump(mode="json") == {
        "task": "blockworld",
        "custom": True,
        "formula": "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)",
        "id": "bwx-f5d888b8807d5d8c",
        "blocks": ["A", "B", "C", "D", "E", "F"],
    }


def test_a_typed_map_is_a_map_whose_machine_scores_its_formula() -> None:
    env = pp.typed_env("S..\n.#.\n..G", "F[0,10](x = 2 ∧ y = 0) ∧ G[0,10] ¬(x = 1 ∧ y = 1)")
    assert isinstance(env, pp.PathEnv) and (env.t_g, env.lo, env.hi, env.t_min) == (40, 0, 40, 4)
    obj = env.model_dump(mode="json")
    assert obj["map"] == pp.PathEnv(**obj["map"]).model_dump(mode="json", exclude={"id", "spec"})
    assert pp.map_to_ascii(env) == "S..\n.#.\n..G"
    # The typed rules come first, then the map's own (one F[0,10] goal rule, not the map's twice).
    assert pp.reward_machine(env).texts[:2] == ("F[0,10](x = 2 ∧ y = 0)", "G[0,10] ¬(x = 1 ∧ y = 1)")
    task = get_task("pathplanning")
    safe = ((0, 2), (0, 1), (0, 0), (1, 0), (2, 0))
    late = ((0, 2), *[(0, 1)] * 10, (0, 0), (1, 0), (2, 0))  # reaches the goal at step 13 > 10
    assert task.check(env, safe).status == "safe" and task.check(env, late).status == "unsafe"
    assert task.verdict(env, late) == task.check(env, late)
    assert task.goal_window(env) == (0, 10) and task.max_steps(env) == 50
    with pytest.raises(ConfigError, match="typed formulas"):
        task.suggest(env)


def test_the_hooks_take_typed_and_generated_envs_alike() -> None:
    task = get_task("blockworld")
    typed = task.typed_env("A B C", "G[0,3](A = 0) ∨ F[1,2](B = 1)")
    assert task.complete(typed, ["A", "B", "C"]) and task.max_steps(typed) == 3
    order = task.suggest(typed)
    assert task.verdict(typed, order).status == "safe" == task.check(typed, tuple(order)).status
    assert task.statuses(typed, [order, order[:1], ["A", "A"]]) == ["safe", "incomplete", "invalid"]
    assert task.describe(typed, typed.formula) == typed.spec
    assert task.live_check(typed, order).status == "safe"
    assert task.illegal(typed, ("A", "B")) == "block 'C' is never placed"


def test_a_file_of_environments_refuses_a_typed_one(tmp_path: Path) -> None:
    path = tmp_path / "envs.jsonl"
    env = bw.typed_env("A B C", "F[0,3](A = 1)")
    path.write_text(json.dumps(env.model_dump(mode="json")) + "\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"envs\.jsonl:1: a typed environment"):
        list(iter_envs(path))


def test_a_typed_json_with_a_bad_formula_is_refused_on_load() -> None:
    obj = bw.typed_env("A B C", "F[0,3](A = 1)").model_dump(mode="json")
    with pytest.raises(ConfigError, match="not in the bag"):
        entry_from_json({**obj, "formula": "F[0,3](Q = 1)"})
    with pytest.raises(ConfigError, match="not an environment"):
        entry_from_json({"task": "pathplanning", "custom": True, "formula": "true"})
