"""The Review tab: accept or reject the records of other annotators, one at a time.

Its widgets, once prefixed ``rv_``, are ``info``, ``check``, ``rules`` and ``reason``.
Reviewing only reads: the record is drawn in a scene of its own, and the reviewer's draft
changes only through *Copy into my draft* (whose save is recorded as copied).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from workbench.views import review_keys_html

if TYPE_CHECKING:
    from viser import GuiApi, GuiButtonHandle, GuiHtmlHandle, GuiTabHandle, GuiTextHandle

__all__ = ["ReviewPanel", "build_review_panel"]


@dataclass
class ReviewPanel:
    """The Review tab's widgets.

    Attributes:
        info: The record under review (and its environment's flags), or how many are left.
        check: The record's verdict: class, rule counts, the rules it violates.
        rules: Every rule of its environment and its state on the record.
        next_button: Open the next record to review (the scene shows its trajectory).
        reason: Why a record is rejected (required to reject).
        accept_button: Accept the record.
        reject_button: Reject it.
        copy_button: Copy its trajectory into the reviewer's own draft to edit (saved as copied).
        keys_help: The tab's keys.
    """

    info: GuiHtmlHandle
    check: GuiHtmlHandle
    rules: GuiHtmlHandle
    next_button: GuiButtonHandle
    reason: GuiTextHandle
    accept_button: GuiButtonHandle
    reject_button: GuiButtonHandle
    copy_button: GuiButtonHandle
    keys_help: GuiHtmlHandle


def build_review_panel(gui: GuiApi, tab: GuiTabHandle) -> ReviewPanel:
    """Create the Review tab's widgets (no callbacks: the app connects them).

    Args:
        gui: The tab's ``client.gui``.
        tab: The tab to fill.
    """
    with tab:
        info = gui.add_html("")
        check = gui.add_html("")
        next_button = gui.add_button("Next to review")
        reason = gui.add_text("Reason (to reject)", initial_value="")
        accept_button = gui.add_button("Accept", color="green")
        reject_button = gui.add_button("Reject", color="red")
        copy_button = gui.add_button(
            "Copy into my draft",
            hint="edit a copy in Annotate; its save is recorded as copied, never as a second opinion",
        )
        keys_help = gui.add_html(review_keys_html())
        rules = gui.add_html("")
    return ReviewPanel(
        info, check, rules, next_button, reason, accept_button, reject_button, copy_button, keys_help
    )
