"""Loading environments of any registered task from JSON and JSON Lines files.

:mod:`safenet_core.scoring` gives these names too (scoring reads the environments it scores);
they live here, beside the registry they look the task up in, so that code below scoring (the
annotation entries) can load an environment without importing scoring.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, TypeAlias

from pydantic import ValidationError

from safenet_core.domains.common import iter_jsonl
from safenet_core.errors import ConfigError, DataError
from safenet_core.tasks.registry import get_task, task_names

__all__ = ["Env", "env_from_json", "first_error", "iter_envs", "load_envs"]

Env: TypeAlias = Any
"""An environment of any registered task: that task's own model (:func:`~safenet_core.tasks.task_of`
gives the task). Every environment has ``task``, ``id``, ``level``, ``formula`` and ``spec``."""


def env_from_json(obj: Mapping[str, Any]) -> Env:
    """Validate a JSON object as an environment of the task its ``task`` key names.

    The one codec of environments: a generated one's JSON is its ``model_dump(mode="json")``, and
    so is a typed one's (``"custom": true``, its formula and layout), which the task's typed model
    reads back (:meth:`~safenet_core.tasks.Task.from_json`).

    Args:
        obj: A decoded JSON object with a ``task`` key.

    Raises:
        ValueError: (pydantic's ``ValidationError``) the object is not a valid environment; or
            (``ConfigError``, ``ParseError``) a typed one its task refuses.
        KeyError: the ``task`` key is missing or names no registered task.
    """
    name = obj.get("task")
    if not isinstance(name, str) or name not in task_names():
        known = ", ".join(map(repr, task_names()))
        raise KeyError(f"unknown `task` {name!r} (expected one of {known})")
    return get_task(name).from_json(obj)


def first_error(e: ValidationError) -> str:
    """Where a validation error is and what it says, for a message naming the file and line."""
    err = e.errors()[0]
    where = ".".join(str(p) for p in err.get("loc", ())) or "object"
    return f"{where}: {err.get('msg', 'invalid')}"


def iter_envs(path: str | Path) -> Iterator[Env]:
    """Yield the environments of a JSON Lines file.

    Args:
        path: A JSON Lines file of environments.

    Raises:
        ConfigError: A line is not a valid environment (names the file, line and field).
    """
    for lineno, obj in iter_jsonl(path):
        if obj.get("custom"):  # the workbench's typed environments are no data set's
            raise DataError(path, lineno, "a typed environment (`custom`), not a generated one")
        try:
            env = env_from_json(obj)
        except KeyError as e:
            raise DataError(path, lineno, str(e.args[0])) from None
        except ValidationError as e:
            raise DataError(path, lineno, f"not a valid environment ({first_error(e)})") from None
        if "id" in obj and obj["id"] != env.id:
            raise ConfigError(
                f"{path}:{lineno}: `id` {obj['id']!r} does not match the content (expected {env.id!r})"
            )
        yield env


def load_envs(path: str | Path) -> dict[str, Env]:
    """All environments of a file by id (a duplicate id keeps the first).

    Args:
        path: A JSON Lines file of environments.
    """
    out: dict[str, Env] = {}
    for env in iter_envs(path):
        out.setdefault(env.id, env)
    if not out:
        raise ConfigError(f"{path}: no environments in the file")
    return out
