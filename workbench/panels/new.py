"""The New tab: generate an environment of a task and level, or type one (a layout and STL).

Its widgets, once prefixed ``n_``, are named for what they set: ``task``, ``level``, ``seed``,
``layout``, ``formula``. The task and level choices come from the task registry.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from safenet_core.annotation.entries import typed_entry
from safenet_core.errors import SafenetError
from safenet_core.tasks import get_task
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

__all__ = ["NewPanel", "build_new_panel", "check_typed", "level_for", "show_levels"]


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
    """

    task: GuiDropdownHandle[Any]  # a task name from the registry
    level: GuiDropdownHandle[str]
    seed: GuiNumberHandle[int]
    random_button: GuiButtonHandle
    layout: GuiTextHandle
    formula: GuiTextHandle
    status: GuiHtmlHandle
    typed_button: GuiButtonHandle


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
        layout = gui.add_text("Bag or map", initial_value="A B C D E F", multiline=True)
        formula = gui.add_text(
            "STL formula",
            initial_value="(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)",
            multiline=True,
        )
        status = gui.add_html("")
        typed_button = gui.add_button("Open typed")
    return NewPanel(task, level, seed, random_button, layout, formula, status, typed_button)


def show_levels(panel: NewPanel) -> None:
    """Offer the chosen task's levels only (the level kept if that task has it, else its default)."""
    levels = get_task(str(panel.task.value)).new_levels
    if tuple(panel.level.options) != levels:
        keep = str(panel.level.value)
        panel.level.options = levels
        panel.level.value = keep if keep in levels else levels[0]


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
