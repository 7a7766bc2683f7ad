"""The workbench's panels: one module per tab, each a dataclass of widget handles and its builder.

A builder (``build_<tab>_panel(gui, tab, ...) -> <Tab>Panel``) only creates widgets; the app
connects each one to a single call into a controller (:class:`workbench.app.ClientApp`). The
few functions beside each builder read a panel's inputs or show a view in it. Tests drive a tab
through these handles (``tab.panels.annotate.submit_button``) instead of private methods.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from workbench.panels.annotate import AnnotatePanel, build_annotate_panel
from workbench.panels.new import NewPanel, build_new_panel
from workbench.panels.replay import ReplayPanel, build_replay_panel
from workbench.panels.review import ReviewPanel, build_review_panel
from workbench.panels.session import SessionPanel, build_session_panel
from workbench.views import SCENE_TABS, tab_scene_label

if TYPE_CHECKING:
    from viser import GuiApi, GuiButtonHandle

    from safenet_core.tasks import Task

__all__ = [
    "SCENE_TABS",
    "AnnotatePanel",
    "NewPanel",
    "Panels",
    "ReplayPanel",
    "ReviewPanel",
    "SessionPanel",
    "build_annotate_panel",
    "build_new_panel",
    "build_panels",
    "build_replay_panel",
    "build_review_panel",
    "build_session_panel",
]


@dataclass(frozen=True)
class Panels:
    """Every tab of one browser tab's control panel, in the order they are shown.

    Attributes:
        annotate: Pick an environment, edit and check its plan, save it.
        new: Generate an environment, or type one.
        replay: Two plan sources side by side on one time axis.
        review: Accept or reject other annotators' records.
        session: The team summary, export, the raw log and imports.
        tab_scenes: Per tab of :data:`SCENE_TABS`, a button the page presses (and hides) when
            that tab is chosen: viser reports no tab switches, and the scene must show what the
            active tab is about.
    """

    annotate: AnnotatePanel
    new: NewPanel
    replay: ReplayPanel
    review: ReviewPanel
    session: SessionPanel
    tab_scenes: dict[str, GuiButtonHandle]


def build_panels(
    gui: GuiApi,
    *,
    tasks: Sequence[Task[Any, Any, Any]],
    levels: Sequence[str],
    sources: Sequence[str],
    annotator: str,
) -> Panels:
    """Build the five tabs.

    Args:
        gui: The tab's ``client.gui``.
        tasks: The registered tasks (:func:`safenet_core.tasks.tasks`), in order.
        levels: The catalog's levels (the Level filter).
        sources: The loaded plan files' sources (the correction folder).
        annotator: The annotator name the tab starts with.
    """
    tabs = gui.add_tab_group()
    names = [t.name for t in tasks]
    panels = Panels(
        annotate=build_annotate_panel(
            gui, tabs.add_tab("Annotate"), tasks=names, levels=levels, sources=sources, annotator=annotator
        ),
        new=build_new_panel(gui, tabs.add_tab("New"), tasks=tasks),
        replay=build_replay_panel(gui, tabs.add_tab("Replay")),
        review=build_review_panel(gui, tabs.add_tab("Review")),
        session=build_session_panel(gui, tabs.add_tab("Session")),
        tab_scenes={},
    )
    # Below the tabs, hidden by the page (views.camera_keys_guard_html), which presses them.
    for tab in SCENE_TABS:
        panels.tab_scenes[tab] = gui.add_button(tab_scene_label(tab))
    return panels
