"""The Annotate tab: pick an environment, build its plan step by step, check it live, save it.

Its widgets, once prefixed ``f_`` (filters), ``c_`` (correct a model's plan), ``fl_`` (flag) and
``b_`` (buttons), are named for what they are: ``task_filter``, ``plan_source``,
``flag_comment``, ``submit_button``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from safenet_core.errors import ConfigError
from workbench.controller import Filters
from workbench.scenes import drawer_for
from workbench.views import camera_keys_guard_html, constraints_html, verdict_html

if TYPE_CHECKING:
    from viser import (
        GuiApi,
        GuiButtonHandle,
        GuiCheckboxHandle,
        GuiDropdownHandle,
        GuiHtmlHandle,
        GuiTabHandle,
        GuiTextHandle,
    )

    from safenet_core.tasks import Scene
    from workbench.controller import AnnotationController

__all__ = [
    "ANY",
    "NO_PLANS",
    "AnnotatePanel",
    "build_annotate_panel",
    "chosen_env",
    "chosen_source",
    "filter_values",
    "filters_of",
    "show_check",
    "show_save_buttons",
]

ANY = "(all)"
"""The filter value that lets every environment through."""
NO_PLANS = "(no plan files loaded)"
"""The plan-source choice when no plan file is loaded."""


@dataclass
class AnnotatePanel:
    """The Annotate tab's widgets.

    Attributes:
        header: The open environment's title, STL, flags and guide.
        task_filter: Show environments of one task (or all).
        level_filter: Show environments of one level (or all).
        annotated_filter: Show annotated environments, the others, or all.
        environments: The environments the filters let through (one label each).
        previous_button: Open the previous environment of the list.
        next_button: Open the next one.
        verdict: The live class of the plan so far.
        undo_button: Undo the last step.
        redo_button: Redo it.
        reset_button: Start the plan again.
        wait_button: Wait one step (grid scenes only).
        suggest_button: Take the planner's safe plan.
        submit_button: Save a finished safe plan as golden.
        negative_button: Save a finished unsafe plan as a negative.
        advance: Open the next unannotated environment after saving.
        skip_button: Leave this environment for later.
        plan_source: The plan source whose answer *load_plan_button* loads for correction.
        load_plan_button: Start from that source's plan.
        worst_first: Order the list by that source's verdict, invalid first.
        flag_comment: What is wrong with the environment.
        flag_button: Flag it with the comment.
        retract_button: Withdraw this annotator's record here.
        keys_help: The keys that edit the plan.
        keys_guard: Keeps those keys from moving viser's camera (an invisible element).
        constraints: Every rule and its state.
        progress: Annotated environments per task and the agreement here.
        expert: Show robustness, rewards and each rule's STL.
        annotator: Who annotates in this tab.
        env_ids: The environment id of each option of *environments* (as last shown).
    """

    header: GuiHtmlHandle
    task_filter: GuiDropdownHandle[Any]  # a task name from the registry, or ANY
    level_filter: GuiDropdownHandle[str]
    annotated_filter: GuiDropdownHandle[str]
    environments: GuiDropdownHandle[str]
    previous_button: GuiButtonHandle
    next_button: GuiButtonHandle
    verdict: GuiHtmlHandle
    undo_button: GuiButtonHandle
    redo_button: GuiButtonHandle
    reset_button: GuiButtonHandle
    wait_button: GuiButtonHandle
    suggest_button: GuiButtonHandle
    submit_button: GuiButtonHandle
    negative_button: GuiButtonHandle
    advance: GuiCheckboxHandle
    skip_button: GuiButtonHandle
    plan_source: GuiDropdownHandle[str]
    load_plan_button: GuiButtonHandle
    worst_first: GuiCheckboxHandle
    flag_comment: GuiTextHandle
    flag_button: GuiButtonHandle
    retract_button: GuiButtonHandle
    keys_help: GuiHtmlHandle
    keys_guard: GuiHtmlHandle
    constraints: GuiHtmlHandle
    progress: GuiHtmlHandle
    expert: GuiCheckboxHandle
    annotator: GuiTextHandle
    env_ids: dict[str, str] = field(default_factory=dict)


def build_annotate_panel(
    gui: GuiApi,
    tab: GuiTabHandle,
    *,
    tasks: Sequence[str],
    levels: Sequence[str],
    sources: Sequence[str],
    annotator: str,
) -> AnnotatePanel:
    """Create the Annotate tab's widgets (no callbacks: the app connects them).

    Args:
        gui: The tab's ``client.gui``.
        tab: The tab to fill.
        tasks: Task names for the Task filter.
        levels: Levels for the Level filter.
        sources: Plan sources for the correction folder (none: a placeholder).
        annotator: The initial annotator name.
    """
    with tab:
        header = gui.add_html("")
        # The verdict and every rule come first, where the eye is: at 1366×768 a 9-block world's
        # 7 rules sat below the fold, under the environment list and a column of (often
        # disabled) buttons.
        verdict = gui.add_html("")
        constraints = gui.add_html("")
        with gui.add_folder("Environments", expand_by_default=True):
            task_filter = gui.add_dropdown("Task", (ANY, *tasks), initial_value=ANY)
            level_filter = gui.add_dropdown("Level", (ANY, *levels), initial_value=ANY)
            annotated_filter = gui.add_dropdown("Annotated", (ANY, "yes", "no"), initial_value=ANY)
            environments = gui.add_dropdown("Environment", ("",), initial_value="")
            previous_button = gui.add_button("Previous")
            next_button = gui.add_button("Next")
        undo_button = gui.add_button("Undo")
        redo_button = gui.add_button("Redo")
        reset_button = gui.add_button("Reset")
        wait_button = gui.add_button("Wait")
        suggest_button = gui.add_button("Suggest")
        submit_button = gui.add_button("Submit golden", color="green")
        negative_button = gui.add_button("Save negative", color="red")
        advance = gui.add_checkbox(
            "Next after saving", initial_value=True, hint="open the next unannotated environment"
        )
        skip_button = gui.add_button("Skip", hint="leave it for later (the draft is kept)")
        with gui.add_folder("Correct a model's plan", expand_by_default=False):
            choices = tuple(sources) or (NO_PLANS,)
            plan_source = gui.add_dropdown("Plan source", choices, initial_value=choices[0])
            load_plan_button = gui.add_button("Load its plan", hint="start from the model's answer")
            worst_first = gui.add_checkbox(
                "Its worst plans first", initial_value=False, hint="invalid, then unsafe, then safe"
            )
        with gui.add_folder("Flag this environment", expand_by_default=False):
            flag_comment = gui.add_text("Comment", initial_value="", hint="what is wrong or unclear here")
            flag_button = gui.add_button("Flag with comment")
        retract_button = gui.add_button("Retract my record here", hint="withdraw your saved record")
        keys_help = gui.add_html("")
        keys_guard = gui.add_html(camera_keys_guard_html())
        progress = gui.add_html("")
        expert = gui.add_checkbox(
            "Expert view", initial_value=False, hint="show robustness ρ, rewards and the STL of each rule"
        )
        who = gui.add_text("Annotator", initial_value=annotator)
    return AnnotatePanel(
        header=header,
        task_filter=task_filter,
        level_filter=level_filter,
        annotated_filter=annotated_filter,
        environments=environments,
        previous_button=previous_button,
        next_button=next_button,
        verdict=verdict,
        undo_button=undo_button,
        redo_button=redo_button,
        reset_button=reset_button,
        wait_button=wait_button,
        suggest_button=suggest_button,
        submit_button=submit_button,
        negative_button=negative_button,
        advance=advance,
        skip_button=skip_button,
        plan_source=plan_source,
        load_plan_button=load_plan_button,
        worst_first=worst_first,
        flag_comment=flag_comment,
        flag_button=flag_button,
        retract_button=retract_button,
        keys_help=keys_help,
        keys_guard=keys_guard,
        constraints=constraints,
        progress=progress,
        expert=expert,
        annotator=who,
    )


def filters_of(panel: AnnotatePanel) -> Filters:
    """The filters the panel's dropdowns choose (the correction source's order when asked)."""
    task = None if panel.task_filter.value == ANY else panel.task_filter.value
    level = None if panel.level_filter.value == ANY else panel.level_filter.value
    done = None if panel.annotated_filter.value == ANY else panel.annotated_filter.value == "yes"
    source = panel.plan_source.value
    worst = source if panel.worst_first.value and source != NO_PLANS else None
    return Filters(task=task, level=level, annotated=done, worst_first=worst)


def filter_values(panel: AnnotatePanel, filters: Filters) -> dict[str, object]:
    """The dropdown and checkbox values that show ``filters`` (a reloaded tab resumes its
    annotator's filters: the Task filter must not read "(all)" over a list of one task).

    Args:
        panel: The panel (a level or plan source it does not offer shows as "(all)" / off).
        filters: The controller's filters.

    Returns:
        Widget attribute name to the value to show.
    """
    level = filters.level if filters.level in panel.level_filter.options else ANY
    done = ANY if filters.annotated is None else "yes" if filters.annotated else "no"
    out: dict[str, object] = {
        "task_filter": filters.task or ANY,
        "level_filter": level,
        "annotated_filter": done,
        "worst_first": False,
    }
    if filters.worst_first is not None and filters.worst_first in panel.plan_source.options:
        out["plan_source"] = filters.worst_first
        out["worst_first"] = True
    return out


def chosen_source(panel: AnnotatePanel) -> str:
    """The plan source to correct.

    Raises:
        ConfigError: No plan file is loaded.
    """
    source = panel.plan_source.value
    if source == NO_PLANS:
        raise ConfigError("no plan file is loaded: start the workbench with --plans FILE or import one")
    return source


def chosen_env(panel: AnnotatePanel) -> str | None:
    """The id of the environment picked in the list (``None``: an option no longer listed)."""
    return panel.env_ids.get(str(panel.environments.value))


def show_check(panel: AnnotatePanel, ctl: AnnotationController, scene: Scene) -> None:
    """Show the controller's live check: verdict, rules and which edit, save and retract buttons apply.

    Args:
        panel: The panel.
        ctl: The tab's annotation controller.
        scene: The open environment's scene (waiting is a move on a grid only).
    """
    v = ctl.view
    expert = bool(panel.expert.value)
    panel.verdict.content = verdict_html(
        v, t=ctl.t, saved=ctl.saved_as(), expert=expert, rejection=ctl.rejection()
    )
    panel.constraints.content = constraints_html(v, expert=expert)
    panel.undo_button.disabled = not ctl.can_undo
    panel.redo_button.disabled = not ctl.can_redo
    panel.wait_button.disabled = not drawer_for(scene).can_wait
    # Retract only where this annotator has a record to withdraw (it asks again before it acts).
    panel.retract_button.disabled = not ctl.session.find(ctl.entry.id, ctl.annotator)
    show_save_buttons(panel, ctl)


def show_save_buttons(panel: AnnotatePanel, ctl: AnnotationController) -> None:
    """Enable Submit for a finished safe plan and Save negative for a finished unsafe one, unsaved.

    Args:
        panel: The panel.
        ctl: The tab's annotation controller.
    """
    saved = ctl.saved_as()
    v = ctl.view
    panel.submit_button.disabled = saved is not None or not (v.complete and v.status == "safe")
    panel.negative_button.disabled = saved is not None or not (v.complete and v.status == "unsafe")
