"""The task registry: every robot-planning domain, one :class:`~safenet_core.tasks.base.Task` each.

Shared code looks a task up by name (:func:`get_task`) or by environment (:func:`task_of`) and
calls it; it never asks which task it holds. The built-in tasks are registered below; a user's
own task is registered with :func:`register` (:func:`registered` for the length of a test), or,
installed as a package, through the ``safenet.tasks`` entry-point group, each entry naming a
``Task`` instance; after that every command, the dataset builder, scoring and the workbench take
it. A task derives from :class:`TaskBase`; the README's "Add your own task" says what it needs.
"""

from __future__ import annotations

from safenet_core.tasks.base import Parsed, Scene, SceneAgent, SceneKind, Task, TaskBase
from safenet_core.tasks.blockworld import BLOCKWORLD
from safenet_core.tasks.multirobot import MULTIROBOT
from safenet_core.tasks.pathplanning import PATHPLANNING
from safenet_core.tasks.registry import (
    all_levels,
    get_task,
    register,
    registered,
    tag_names,
    task_names,
    task_of,
    tasks,
    unregister,
)

__all__ = [
    "Parsed",
    "Scene",
    "SceneAgent",
    "SceneKind",
    "Task",
    "TaskBase",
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

register(BLOCKWORLD)
register(PATHPLANNING)
register(MULTIROBOT)
