"""The Replay tab: two plan sources side by side on one time axis, played, stepped, saved.

Its widgets, once prefixed ``r_``, are named for what they choose: ``left``, ``right`` (the two
sources), ``time``, ``speed``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from workbench.replay import PLANNER

if TYPE_CHECKING:
    from viser import GuiApi, GuiButtonHandle, GuiDropdownHandle, GuiHtmlHandle, GuiSliderHandle, GuiTabHandle

__all__ = ["ReplayPanel", "build_replay_panel"]


@dataclass
class ReplayPanel:
    """The Replay tab's widgets.

    Attributes:
        left: The left side's plan source.
        right: The right side's plan source.
        time: The step shown.
        speed: Steps per second while playing.
        play_button: Play or pause (its label says which).
        step_button: One step forward (pauses).
        disagreement_button: Open the next environment where the two sources' classes differ.
        html_button: Download the replay as a standalone HTML file.
        figure_pdf_button: Download the publication figure of the two plans (vector PDF).
        figure_png_button: Download the publication figure of the two plans (300-dpi PNG).
        info: Which mark is which source, with each verdict.
    """

    left: GuiDropdownHandle[str]
    right: GuiDropdownHandle[str]
    time: GuiSliderHandle[int]
    speed: GuiSliderHandle[float]
    play_button: GuiButtonHandle
    step_button: GuiButtonHandle
    disagreement_button: GuiButtonHandle
    html_button: GuiButtonHandle
    figure_pdf_button: GuiButtonHandle
    figure_png_button: GuiButtonHandle
    info: GuiHtmlHandle


def build_replay_panel(gui: GuiApi, tab: GuiTabHandle) -> ReplayPanel:
    """Create the Replay tab's widgets (no callbacks: the app connects them).

    Args:
        gui: The tab's ``client.gui``.
        tab: The tab to fill.
    """
    with tab:
        left = gui.add_dropdown("Left", (PLANNER,), initial_value=PLANNER)
        right = gui.add_dropdown("Right", (PLANNER,), initial_value=PLANNER)
        time = gui.add_slider("Time", min=0, max=1, step=1, initial_value=0)
        speed = gui.add_slider("Speed (steps/s)", min=0.5, max=10.0, step=0.5, initial_value=2.0)
        play_button = gui.add_button("Play")
        step_button = gui.add_button("Step")
        disagreement_button = gui.add_button("Next disagreement")
        html_button = gui.add_button("Save replay as HTML")
        figure_pdf_button = gui.add_button(
            "Save figure (PDF)", hint="both whole plans, verdicts and violated rules, as a vector figure"
        )
        figure_png_button = gui.add_button("Save figure (PNG)", hint="the same figure at 300 dpi")
        info = gui.add_html("")
    return ReplayPanel(
        left,
        right,
        time,
        speed,
        play_button,
        step_button,
        disagreement_button,
        html_button,
        figure_pdf_button,
        figure_png_button,
        info,
    )
