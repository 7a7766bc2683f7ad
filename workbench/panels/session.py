"""The Session tab: the team summary, the export (with prompt augmentations), the log, imports.

Its widgets, once prefixed ``s_`` (the session) and ``x_`` (the export), are ``summary``,
``export_variants``, ``export_augment`` and ``augment_status``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING

from safenet_core.annotation.export import AUGMENT_FIELDS, Augment, parse_augment, variant_pool
from safenet_core.errors import SafenetError
from safenet_core.tasks import task_names
from workbench.views import augment_error_html, augment_status_html, session_html

if TYPE_CHECKING:
    from viser import (
        GuiApi,
        GuiButtonHandle,
        GuiHtmlHandle,
        GuiNumberHandle,
        GuiTabHandle,
        GuiTextHandle,
        GuiUploadButtonHandle,
    )

    from safenet_core.annotation.sessions import Session

__all__ = ["SessionPanel", "augment_of", "build_session_panel", "check_augment", "show_summary"]


@dataclass
class SessionPanel:
    """The Session tab's widgets.

    Attributes:
        summary: The session, its load warnings and the team summary.
        export_variants: Prompt variants per SFT row of the export.
        export_augment: The prompt augmentations, one ``FIELD=VALUE[,VALUE...]`` a line.
        augment_status: What those choose, or why they are refused, as the user types.
        export_button: Download the export (a zip of SFT/DPO rows per task).
        log_button: Download the raw log.
        upload: Import a file (plans, environments, a log).
        summary_for: The log length the summary was built for (it is rebuilt when the log grows).
    """

    summary: GuiHtmlHandle
    export_variants: GuiNumberHandle[int]
    export_augment: GuiTextHandle
    augment_status: GuiHtmlHandle
    export_button: GuiButtonHandle
    log_button: GuiButtonHandle
    upload: GuiUploadButtonHandle
    summary_for: int = -1


def build_session_panel(gui: GuiApi, tab: GuiTabHandle) -> SessionPanel:
    """Create the Session tab's widgets (no callbacks: the app connects them).

    Args:
        gui: The tab's ``client.gui``.
        tab: The tab to fill.
    """
    with tab:
        summary = gui.add_html("")
        variants = gui.add_number("Prompt variants (SFT)", initial_value=1, min=1, max=20, step=1)
        augment = gui.add_text(
            "Prompt augmentations",
            initial_value="",
            multiline=True,
            hint="one FIELD=VALUE[,VALUE...] a line, e.g. collection=bag,sack; empty: all",
        )
        status = gui.add_html("")
        export_button = gui.add_button("Download export")
        log_button = gui.add_button("Download raw log")
        upload = gui.add_upload_button("Import file", mime_type="*/*")
    return SessionPanel(summary, variants, augment, status, export_button, log_button, upload)


def augment_of(panel: SessionPanel) -> Augment:
    """The augmentations typed in the panel (blank lines ignored).

    Raises:
        ConfigError: A line names no field or a value the field does not have.
    """
    lines = str(panel.export_augment.value).replace("\r", "").split("\n")
    return parse_augment((line for line in lines if line.strip()), label="the augmentation line")


def check_augment(panel: SessionPanel) -> None:
    """Show what the typed augmentations choose for each task, or the error, as the user types."""
    try:
        augment = augment_of(panel)
    except SafenetError as err:
        panel.augment_status.content = augment_error_html(err, AUGMENT_FIELDS)
        return
    with_fields = {task for task, _ in AUGMENT_FIELDS.values()}  # tasks whose prompts can be augmented
    pools = {task: variant_pool(task, augment) for task in task_names() if task in with_fields}
    panel.augment_status.content = augment_status_html(pools, AUGMENT_FIELDS)


def show_summary(panel: SessionPanel, session: Session) -> None:
    """Show the session summary, rebuilt only when the log grew (an edit stays O(1) in records).

    Args:
        panel: The panel.
        session: The session.
    """
    n = session.log_length
    if panel.summary_for != n:
        cached = _SUMMARIES.get(session)
        if cached is None or cached[0] != n:  # built once per log length, shared by every tab
            cached = (n, session_html(session))
            _SUMMARIES[session] = cached
        panel.summary.content = cached[1]
        panel.summary_for = n


# The last summary built for each open session: after a save every tab shows the same HTML.
_SUMMARIES: weakref.WeakKeyDictionary[Session, tuple[int, str]] = weakref.WeakKeyDictionary()
