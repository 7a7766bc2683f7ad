"""The task registry: every robot-planning domain, one :class:`~safenet_core.tasks.base.Task` each.

Shared code looks a task up by name (:func:`get_task`) or by environment (:func:`task_of`) and
calls it; it never asks which task it holds. The built-in tasks are registered below; a user's
own task is registered with :func:`register` (or, installed as a package, through the
``safenet.tasks`` entry-point group, each entry naming a ``Task`` instance), after which every
command, the dataset builders, scoring and the workbench take it. The README's "Add your own
task" walks through the multi-robot domain as the example.
"""

from __future__ import annotations

from safenet_core.tasks.base import Parsed, Scene, SceneAgent, SceneKind, Task
from safenet_core.tasks.blockworld import BLOCKWORLD
from safenet_core.tasks.multirobot import MULTIROBOT
from safenet_core.tasks.pathplanning import PATHPLANNING
from safenet_core.tasks.registry import all_levels, get_task, register, task_names, task_of, tasks

__all__ = [
    "Parsed",
    "Scene",
    "SceneAgent",
    "SceneKind",
    "Task",
    "all_levels",
    "get_task",
    "register",
    "task_names",
    "task_of",
    "tasks",
]

register(BLOCKWORLD)
register(PATHPLANNING)
register(MULTIROBOT)
