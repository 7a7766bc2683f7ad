"""The New tab: generate an environment of a task and level, or type one (a layout and STL).

Its widgets, once prefixed ``n_``, are named for what they set: ``task``, ``level``, ``seed``,
``layout``, ``formula``. The task and level choices come from the task registry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from safenet_core.errors import SafenetError
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import typed_entry
from workbench.scene import scene_of
from workbench.views import typed_error_html, typed_status_html

if TYPE_CHECKING:
    from viser import (
        GuiApi,
        GuiButtonHandle,
        GuiDropdownHandle,
        GuiHtmlHandle,
        GuiNumberHandle,
        GuiTabHandle,
        GuiTextHandle,
    )

    from safenet_core.tasks import Task

__all__ = ["NewPanel", "build_new_panel", "check_typed", "level_for", "show_levels", "typed_for"]


@dataclass
class NewPanel:
    """The New tab's widgets.

    Attributes:
        task: The task of the environment to make.
        level: Its level (the chosen task's levels only, see :func:`show_levels`).
        seed: The generator's seed.
        random_button: Generate an environment and open it.
        layout: A typed bag (``A B C``) or map (rows of ``. # S G``).
        formula: A typed STL specification.
        status: Whether the typed layout and formula parse (with the caret under an error).
        typed_button: Open the typed environment.
        typed_task: The task whose layout and formula the fields hold.
        typed: Per task left, the layout and formula typed for it (a task switch brings back
            that task's, or its :attr:`~safenet_core.tasks.Task.typed_example`: a map never
            stays in the field of a bag).
    """

    task: GuiDropdownHandle[Any]  # a task name from the registry
    level: GuiDropdownHandle[str]
    seed: GuiNumberHandle[int]
    random_button: GuiButtonHandle
    layout: GuiTextHandle
    formula: GuiTextHandle
    status: GuiHtmlHandle
    typed_button: GuiButtonHandle
    typed_task: str = ""
    typed: dict[str, tuple[str, str]] = field(default_factory=dict)


def build_new_panel(gui: GuiApi, tab: GuiTabHandle, *, tasks: Sequence[Task[Any, Any, Any]]) -> NewPanel:
    """Create the New tab's widgets (no callbacks: the app connects them).

    Args:
        gui: The tab's ``client.gui``.
        tab: The tab to fill.
        tasks: The registered tasks: their names and every task's New levels, in order.
    """
    names = tuple(t.name for t in tasks)
    levels = tasks[0].new_levels  # the first task's; show_levels() follows the Task choice
    with tab:
        task = gui.add_dropdown("Task", names, initial_value=names[0])
        level = gui.add_dropdown("Level / blocks", levels, initial_value=levels[0])
        seed = gui.add_number("Seed", initial_value=0, min=0, step=1)
        random_button = gui.add_button("New random")
        example_layout, example_formula = tasks[0].typed_example
        layout = gui.add_text("Bag or map", initial_value=example_layout, multiline=True)
        formula = gui.add_text("STL formula", initial_value=example_formula, multiline=True)
        status = gui.add_html("")
        typed_button = gui.add_button("Open typed")
    return NewPanel(
        task, level, seed, random_button, layout, formula, status, typed_button, typed_task=names[0]
    )


def typed_for(panel: NewPanel) -> tuple[str, str]:
    """The task chosen in the panel changed: keep the fields' text for the task they held and
    return the layout and formula to show for the chosen one (its own, or its example)."""
    task = str(panel.task.value)
    if panel.typed_task:
        panel.typed[panel.typed_task] = (str(panel.layout.value), str(panel.formula.value))
    panel.typed_task = task
    return panel.typed.get(task, get_task(task).typed_example)


def show_levels(panel: NewPanel) -> None:
    """Offer the chosen task's levels only (the level kept if that task has it, else its default)."""
    levels = get_task(str(panel.task.value)).new_levels
    if tuple(panel.level.options) != levels:
        keep = str(panel.level.value)
        panel.level.options = levels
        # viser 1.1 defines the value setter apart from its getter: mypy takes it as read-only.
        panel.level.value = keep if keep in levels else levels[0]  # type: ignore[misc]


def level_for(panel: NewPanel) -> str:
    """The chosen level if the chosen task has it, else that task's default level."""
    levels = get_task(str(panel.task.value)).new_levels
    level = str(panel.level.value)
    return level if level in levels else levels[0]


def check_typed(panel: NewPanel) -> None:
    """Show whether the typed layout and formula parse, as the user types."""
    try:
        entry = typed_entry(str(panel.task.value), str(panel.layout.value), str(panel.formula.value))
    except SafenetError as err:
        panel.status.content = typed_error_html(err)
        return
    panel.status.content = typed_status_html(entry, scene_of(entry))
