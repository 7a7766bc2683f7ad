"""The task registry: names, lookups, refusals and the ``safenet.tasks`` entry point."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import safenet_core.tasks.registry as registry
from safenet_core.errors import ConfigError
from safenet_core.tasks import all_levels, get_task, register, task_names, task_of, tasks


def test_built_in_tasks_are_registered_once_each() -> None:
    names = task_names()
    assert names[:2] == ("blockworld", "pathplanning")
    assert len(set(names)) == len(names)
    for name, task in tasks().items():
        assert task.name == name and get_task(name) is task
        env = task.generate(np.random.default_rng(0), task.levels[-1])
        assert task_of(env) is task and env.task == name


def test_levels_are_ordered_easiest_first_each_once() -> None:
    levels = all_levels()
    assert levels[:4] == ("all", "small", "medium", "large") and len(set(levels)) == len(levels)


def test_unknown_names_and_duplicates_are_refused_with_the_choices() -> None:
    with pytest.raises(ConfigError, match=r"unknown task 'chess'.*'blockworld'"):
        get_task("chess")

    class Impostor:
        name = "blockworld"

    with pytest.raises(ConfigError, match="registered already"):
        register(Impostor())  # type: ignore[arg-type]
    assert type(get_task("blockworld")).__name__ == "BlockWorldTask"
    register(get_task("blockworld"))  # the same instance again is a no-op


def test_an_installed_package_registers_through_the_entry_point(monkeypatch: pytest.MonkeyPatch) -> None:
    class Toy:
        name = "toy"

    toy = Toy()

    class EntryPoint:
        name = "toy"

        def load(self) -> Any:
            return toy

    monkeypatch.setattr(registry, "_LOADED_ENTRY_POINTS", False)
    monkeypatch.setattr(registry, "_TASKS", dict(registry._TASKS))
    import importlib.metadata

    monkeypatch.setattr(
        importlib.metadata,
        "entry_points",
        lambda group: [EntryPoint()] if group == "safenet.tasks" else [],
    )
    assert get_task("toy") is toy and "toy" in task_names()


def test_a_task_registered_for_a_test_is_gone_after_it() -> None:
    from safenet_core.tasks import registered, unregister

    class Toy:
        name = "toy_for_a_while"

    toy = Toy()
    before = task_names()
    with registered(toy) as got:  # type: ignore[arg-type]
        assert got is toy and get_task("toy_for_a_while") is toy
        assert task_names() == (*before, "toy_for_a_while")
        with pytest.raises(ConfigError, match="registered already"), registered(toy):  # type: ignore[arg-type]
            pass
    assert task_names() == before
    with pytest.raises(ConfigError, match=r"unknown task 'toy_for_a_while'"):
        get_task("toy_for_a_while")
    register(toy)  # type: ignore[arg-type]
    assert unregister("toy_for_a_while") is toy and task_names() == before
    with pytest.raises(ConfigError, match="no task named"):
        unregister("toy_for_a_while")
