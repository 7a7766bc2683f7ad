"""The task registry itself: register a task, look one up by name or by environment.

:mod:`safenet_core.tasks` registers the built-in tasks here on import and gives these names; the
registry sits apart from them so that the code the tasks use (:mod:`safenet_core.tasks.entries`,
:mod:`safenet_core.tasks.envs`) can look tasks up without importing the tasks themselves.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from typing import Any

from safenet_core.errors import ConfigError, NotFoundError
from safenet_core.tasks.base import Task

__all__ = [
    "AnyTask",
    "all_levels",
    "get_task",
    "register",
    "registered",
    "tag_names",
    "task_names",
    "task_of",
    "tasks",
    "unregister",
]

AnyTask = Task[Any, Any, Any]

_TASKS: dict[str, AnyTask] = {}
_LOADED_ENTRY_POINTS = False


def register(task: AnyTask) -> AnyTask:
    """Add a task to the registry (its :attr:`~Task.name` must be new); returns it.

    Raises:
        ConfigError: A task of that name is registered already.
    """
    if task.name in _TASKS and _TASKS[task.name] is not task:
        raise ConfigError(f"a task named {task.name!r} is registered already")
    _TASKS[task.name] = task
    return task


def unregister(name: str) -> AnyTask:
    """Remove a task from the registry (a test's own task, once the test is done); returns it.

    Raises:
        ConfigError: No task of that name is registered.
    """
    if name not in _TASKS:
        raise NotFoundError(f"no task named {name!r} is registered")
    return _TASKS.pop(name)


@contextmanager
def registered(task: AnyTask) -> Iterator[AnyTask]:
    """Register a task for the length of a ``with`` block (a test's own domain), then remove it.

    Raises:
        ConfigError: A task of that name is registered already.
    """
    if task.name in _TASKS:
        raise ConfigError(f"a task named {task.name!r} is registered already")
    register(task)
    try:
        yield task
    finally:
        _TASKS.pop(task.name, None)


def _load_entry_points() -> None:
    global _LOADED_ENTRY_POINTS
    if _LOADED_ENTRY_POINTS:
        return
    _LOADED_ENTRY_POINTS = True
    from importlib.metadata import entry_points

    for ep in entry_points(group="safenet.tasks"):
        register(ep.load())


def tasks() -> Mapping[str, AnyTask]:
    """Every registered task by name, in registration order (built-in tasks first)."""
    _load_entry_points()
    return dict(_TASKS)


def task_names() -> tuple[str, ...]:
    """The names of every registered task."""
    return tuple(tasks())


def get_task(name: str) -> AnyTask:
    """The task of a name.

    Raises:
        ConfigError: No task has that name (the message lists the names that exist).
    """
    _load_entry_points()
    found = _TASKS.get(name)  # no copy: every entry's check looks its task up
    if found is None:
        raise NotFoundError(f"unknown task {name!r} (expected one of {', '.join(map(repr, task_names()))})")
    return found


def task_of(env: Any) -> AnyTask:
    """The task an environment belongs to (by its ``task`` field).

    Raises:
        ConfigError: The environment names no registered task.
    """
    return get_task(str(getattr(env, "task", None)))


def all_levels() -> tuple[str, ...]:
    """Every test level of every task, each once, in the tasks' difficulty order."""
    out: dict[str, None] = {}
    for t in tasks().values():
        out.update(dict.fromkeys(t.levels))
    return tuple(out)


def tag_names(among: Iterable[AnyTask] | None = None) -> tuple[str, ...]:
    """Every tag of every registered task, each once: what the task tokenizer makes one token.

    Each task's :attr:`~safenet_core.tasks.Task.prompt_tags` in registration order, then each
    one's :meth:`~safenet_core.tasks.Task.compact_tags` (sorted): the order of the vocabulary's
    ids, which for block world and path planning is the tokenizer's order from before the tags
    were the tasks' (so its ids did not move).

    Args:
        among: These tasks instead of the registered ones.
    """
    chosen = list(tasks().values() if among is None else among)
    out: dict[str, None] = {}
    for t in chosen:
        out.update(dict.fromkeys(t.prompt_tags))
    for t in chosen:
        out.update(dict.fromkeys(sorted(t.compact_tags())))
    return tuple(out)
