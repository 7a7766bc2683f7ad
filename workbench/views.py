"""Pure views (no viser): the HTML every panel shows, the team summary and its plot.

Each function takes plain values (an entry, its :class:`~safenet_core.tasks.Scene`, a check, a
record) and returns a string; the panels only put it on screen. Everything shown is escaped:
text from models, uploads and annotators never reaches the page as markup.
"""

from __future__ import annotations

import heapq
import html
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from safenet_core.annotation.sessions import save_curves
from workbench.scenes import drawer_for

if TYPE_CHECKING:
    from safenet_core.annotation.sessions import Agreement, Record, Session
    from safenet_core.tasks import Scene
    from safenet_core.tasks.entries import EnvEntry, LiveCheck
    from workbench.replay import ReplaySide

__all__ = [
    "SCENE_TABS",
    "augment_error_html",
    "augment_status_html",
    "camera_keys_guard_html",
    "constraints_html",
    "env_label",
    "guide_html",
    "header_html",
    "keys_help_html",
    "progress_html",
    "records_plot_svg",
    "replay_info_html",
    "replay_waiting_html",
    "review_check_html",
    "review_html",
    "review_keys_html",
    "reviewed_html",
    "session_html",
    "summary_html",
    "tab_scene_label",
    "typed_error_html",
    "typed_status_html",
    "verdict_html",
]

_PALETTE = ("#2855e6", "#d93025", "#1e8e3e", "#b06000", "#7b1fa2", "#00838f", "#5d4037", "#c2185b")
_STATE_ICON = {"satisfied": "✔", "violated": "✘", "open": "…"}
_STATE_COLOR = {"satisfied": "#1e8e3e", "violated": "#d93025", "open": "#888"}
_CLASS_COLOR = {"safe": "#1e8e3e", "unsafe": "#d93025", "invalid": "#b06000", "incomplete": "#555"}


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _fmt(x: float | None) -> str:
    if x is None:
        return "–"
    if x in (float("inf"), float("-inf")):
        return "∞" if x > 0 else "-∞"
    return f"{x:.2f}"


# -- the Annotate tab ------------------------------------------------------------------------------


def env_label(
    entry: EnvEntry,
    scene: Scene,
    done: frozenset[str] | set[str],
    flagged: frozenset[str] | set[str] = frozenset(),
    rejected: frozenset[str] | set[str] = frozenset(),
    plan_class: str | None = None,
) -> str:
    """One line of the Environment list: marks (✘ your record rejected, ✓ annotated, ⚑ flagged),
    the class of the plan being corrected (in *Its worst plans first* order), task, level, size, id.

    Args:
        entry: The environment.
        scene: What it draws (its size: blocks, or the map and its robots).
        done: Ids of annotated environments.
        flagged: Ids of flagged environments.
        rejected: Ids of environments where a reviewer rejected this annotator's record.
        plan_class: The correction source's class here (``invalid``, ``unsafe``, ``safe``,
            ``no plan``), shown first in brackets; ``None``: not ordered by a source.
    """
    mark = (
        ("✘ " if entry.id in rejected else "")
        + ("✓ " if entry.id in done else "")
        + ("⚑ " if entry.id in flagged else "")
        + (f"[{plan_class}] " if plan_class is not None else "")
    )
    what = drawer_for(scene).size_text(scene)
    return f"{mark}{entry.task} · {entry.level} · {what} · {entry.id}"


def guide_html(scene: Scene) -> str:
    """Short instructions and the colour legend for what the scene shows.

    Args:
        scene: The open environment's scene.
    """
    text = drawer_for(scene).guide_html(scene)
    return f'<div id="guide" style="font-size:0.8em;color:#444">{text}</div>'


def flags_html(flags: Sequence[Record]) -> str:
    """The last five flags raised on an environment (nothing when none).

    Args:
        flags: Its flag records, oldest first.
    """
    if not flags:
        return ""
    items = "".join(f"<li><b>{_e(f.annotator)}</b>: {_e(f.note)}</li>" for f in flags[-5:])
    return f'<div id="flags" style="font-size:0.85em;color:#b06000">⚑ flagged:<ul>{items}</ul></div>'


def header_html(entry: EnvEntry, scene: Scene, flags: Sequence[Record]) -> str:
    """The title of the open environment: task, level, id, its STL, its flags and the guide.

    Args:
        entry: The environment.
        scene: What it draws.
        flags: Its flag records, oldest first.
    """
    n = len(entry.machine.constraints)
    return (
        f'<div id="env-title"><b>{_e(entry.task)}</b> · {_e(entry.level)} · '
        f"<code>{_e(entry.id)}</code></div>"
        f'<details style="font-size:0.85em"><summary>STL specification ({n} sub-constraints)</summary>'
        f"{_e(entry.spec)}</details>{flags_html(flags)}{guide_html(scene)}"
    )


# viser's page moves its camera with the arrow keys and W A S D Q E (a listener on `document`),
# and those are the workbench's keys too (moves, block letters): an arrow moved the robot *and*
# turned the view. viser's command hotkeys listen on <html>, one step earlier on the way up, so
# a listener there that stops these keys from going further keeps the hotkeys and leaves the
# camera alone (text fields keep them: the camera ignores those anyway). The mouse still moves
# the camera; Alt+V puts it back. GUI HTML runs no <script>, hence the image's onerror, once.
_CAMERA_KEYS_JS = (
    "if(!window.__safenetCameraKeys){window.__safenetCameraKeys=1;"
    "const c=new Set(['KeyW','KeyA','KeyS','KeyD','KeyQ','KeyE',"
    "'ArrowUp','ArrowDown','ArrowLeft','ArrowRight']);"
    "document.documentElement.addEventListener('keydown',function(e){const t=e.target;"
    "if(c.has(e.code)&amp;&amp;!(t&amp;&amp;(t.isContentEditable||"
    "/^(INPUT|TEXTAREA|SELECT)$/.test(t.tagName||''))))e.stopPropagation();});}"
)


# Two more page-side helpers, installed the same way:
# - A letter that is no block of the bag has no command (52 letters would flood viser's command
#   palette), so the page itself says so, in the keys line (#key-feedback), from the bag listed
#   in #keys-help's data-bag. A placed block's letter is a command: the server says why.
# - A filter dropdown (a Mantine select) keeps the focus after a choice, and the next arrow key
#   re-opened it: once an option is chosen (click, or Enter in the list) the focus leaves it.
_PAGE_KEYS_JS = (
    "if(!window.__safenetPageKeys){window.__safenetPageKeys=1;"
    "const typing=function(t){return t&amp;&amp;(t.isContentEditable||"
    "/^(INPUT|TEXTAREA|SELECT)$/.test(t.tagName||''));};"
    "document.documentElement.addEventListener('keydown',function(e){"
    "if(e.ctrlKey||e.altKey||e.metaKey||typing(e.target)||!/^[A-Za-z]$/.test(e.key))return;"
    "const h=document.querySelector('#keys-help[data-bag]');if(!h)return;"
    "const bag=h.dataset.bag.split(' ');if(bag.includes(e.key))return;"
    "const f=h.querySelector('#key-feedback');if(f)f.textContent=' · there is no block '"
    "+String.fromCharCode(39)+e.key+String.fromCharCode(39)+' in the bag ('+bag.join(', ')+')';"
    "},true);"
    "const done=function(){setTimeout(function(){const a=document.activeElement;"
    "if(a&amp;&amp;a.tagName==='INPUT'&amp;&amp;(a.readOnly||a.getAttribute('aria-haspopup')))a.blur();},0);};"
    "document.addEventListener('click',function(e){if(e.target.closest&amp;&amp;"
    "e.target.closest('[role=option]'))done();},true);"
    "document.addEventListener('keydown',function(e){const t=e.target;if(e.key==='Enter'&amp;&amp;t"
    "&amp;&amp;t.tagName==='INPUT'&amp;&amp;t.getAttribute('aria-expanded')==='true')done();},true);}"
)


SCENE_TABS = ("Annotate", "Replay", "Review")
"""The tabs that each have a scene of their own (the others leave the scene as it is)."""


def tab_scene_label(tab: str) -> str:
    """The label of the button the page presses when ``tab`` is chosen (it finds the button by it).

    Args:
        tab: One of :data:`SCENE_TABS`.
    """
    return f"Scene of the {tab} tab"


# viser 1.1 reports no tab switches, and the scene must show what the active tab is about (the
# Replay tab showed the annotation scene under the last replay's legend; Annotate after a replay
# kept the replay, and cell clicks fell on it). The page watches the tabs' aria-selected and,
# when Annotate, Replay or Review is chosen (a click, or the keyboard), presses that tab's
# button (panels.Panels.tab_scenes), which it keeps hidden; the server then shows that scene.
_TAB_SCENES_JS = (
    "if(!window.__safenetTabs){window.__safenetTabs=1;"
    f"const names={list(SCENE_TABS)!r};const found={{}};"
    f"const labels={ {t: tab_scene_label(t) for t in SCENE_TABS}!r};"
    "const label=function(n){return labels[n];};"
    "const find=function(n){const b=found[n];if(b&amp;&amp;b.isConnected)return b;"
    "const got=Array.from(document.querySelectorAll('button')).find(function(x){"
    "return x.textContent===label(n);});if(got){found[n]=got;got.parentElement.style.display='none';}"
    "return got;};"
    "const hide=function(){names.forEach(find);};"
    "new MutationObserver(function(ms){let tab=null;let added=false;"
    "for(const m of ms){if(m.type==='childList'){added=true;continue;}const t=m.target;"
    "if(t.getAttribute('role')==='tab'&amp;&amp;t.getAttribute('aria-selected')==='true')tab=t.textContent;}"
    "if(added)hide();if(tab&amp;&amp;names.includes(tab)){const b=find(tab);if(b)b.click();}"
    "}).observe(document.body,{subtree:true,childList:true,attributes:true,"
    "attributeFilter:['aria-selected']});hide();}"
)


# viser's page says "File uploaded successfully." once the bytes are sent, whatever the server
# then does with them: beside a refusal it read as if the file were imported. The server cannot
# stop that notice (viser 1.1 has no hook), so the page hides it once the upload is done; the
# workbench's own answer ("Imported: …" or a red "Not done: …") is the one notice left.
_UPLOAD_DONE = "File uploaded successfully."
_UPLOADS_JS = (
    "if(!window.__safenetUploads){window.__safenetUploads=1;"
    "const st=document.createElement('style');"
    "st.textContent='[data-safenet-upload-done]{display:none !important}';"
    "document.head.appendChild(st);"
    f"const done={_UPLOAD_DONE!r};"
    "const hide=function(){document.querySelectorAll('[role=alert]').forEach(function(n){"
    "if(!n.hasAttribute('data-safenet-upload-done')&amp;&amp;n.textContent.indexOf(done)&gt;=0)"
    "n.setAttribute('data-safenet-upload-done','');});};"
    "new MutationObserver(hide).observe(document.body,{subtree:true,childList:true,characterData:true});"
    "hide();}"
)


def camera_keys_guard_html() -> str:
    """An invisible element that keeps the annotating keys from moving viser's camera, says when
    a letter is no block of the bag, takes the focus out of a dropdown after a choice, tells
    the server which tab is chosen, and hides viser's "File uploaded successfully." (see above)."""
    return (
        f'<img alt="" src="data:," style="display:none" onerror="{_CAMERA_KEYS_JS}">'
        f'<img alt="" src="data:," style="display:none" onerror="{_PAGE_KEYS_JS}">'
        f'<img alt="" src="data:," style="display:none" onerror="{_TAB_SCENES_JS}">'
        f'<img alt="" src="data:," style="display:none" onerror="{_UPLOADS_JS}">'
    )


def keys_help_html(scene: Scene) -> str:
    """The keys that edit this scene's plan, and the keys every environment has.

    Args:
        scene: The open environment's scene.
    """
    here, bag = drawer_for(scene).keys_help(scene)
    return (
        f'<div id="keys-help"{bag} style="font-size:0.8em;color:#555">Keys: {here} · Enter submits · '
        "Shift+Enter saves a negative · Backspace or Ctrl+Z undoes · Ctrl+Y redoes · "
        "Alt+Backspace resets · Alt+G suggests · Alt+N next · Alt+P previous · Alt+S skip · "
        "Alt+Shift+F flags (type the comment first) · Alt+Shift+R retracts (press twice) · "
        "Alt+V resets the view (keys never move the camera; the mouse does)"
        '<span id="key-feedback" style="color:#d93025"></span></div>'
    )


def verdict_html(
    v: LiveCheck,
    *,
    t: int,
    saved: Record | None,
    expert: bool,
    rejection: tuple[Record, Record] | None = None,
) -> str:
    """The class of the trajectory so far, its step, rule counts and why (or that it is saved,
    or that a reviewer rejected the annotator's record here, and why).

    Args:
        v: The live check.
        t: The current step.
        saved: The record this trajectory is saved as, if any.
        expert: Also show the reward (it swings while a plan is unfinished: experts only).
        rejection: The annotator's rejected record here and the review that rejects it.
    """
    c = v.counts
    color = _CLASS_COLOR[v.status]
    reason = f"<br>{_e(v.reason)}" if v.reason else ""
    if v.status == "incomplete" and c["violated"]:
        reason += (
            f'<br><b style="color:{_CLASS_COLOR["unsafe"]}">can no longer be golden</b>: '
            f"{c['violated']} rule(s) violated for good (finish it to save a negative)"
        )
    if rejection is not None:
        record, review = rejection
        which = "this" if saved is not None and saved.record_id == record.record_id else "your"
        reason += (
            f'<br><b style="color:{_CLASS_COLOR["unsafe"]}">✘ {which} {_e(record.kind)} '
            f"(record <code>{_e(record.record_id[:8])}</code>) was rejected</b> by <b>{_e(review.annotator)}"
            f"</b>: {_e(review.note)}<br>it does not count as annotated: edit it and save again, "
            "or retract it"
        )
    elif saved is not None:
        reason += f"<br>✔ saved as {_e(saved.kind)} (record <code>{_e(saved.record_id[:8])}</code>)"
    reward = f" · reward {_fmt(v.reward)}" if expert else ""
    return (
        f'<div id="verdict" style="font-size:1.1em">Class: <b style="color:{color}">{_e(v.status)}</b>'
        f" · step {t}{reward}<br>"
        f"{c['satisfied']} satisfied, {c['violated']} violated, {c['open']} open{reason}</div>"
    )


def constraints_html(v: LiveCheck, *, expert: bool, html_id: str = "rules") -> str:
    """Every rule, violated first, with its state (and for experts its STL and robustness).

    Args:
        v: The live check.
        expert: Also show each rule's STL and robustness ρ.
        html_id: The table's id (each tab that shows rules has its own).
    """
    rows = []
    for c in sorted(v.constraints, key=lambda c: ("violated", "open", "satisfied").index(c.state)):
        stl = f"<br><code style='font-size:0.8em'>{_e(c.stl)}</code>" if expert and c.stl != c.words else ""
        rho = f"<br>ρ = {_e(_fmt(c.robustness))}" if expert else ""
        color = _STATE_COLOR[c.state]
        rows.append(
            f'<tr><td style="color:{color};white-space:nowrap">{_STATE_ICON[c.state]}</td>'
            f"<td>{_e(c.words)}{stl}<br><span style='color:{color}'>{_e(c.where)}</span>{rho}</td></tr>"
        )
    return f'<table id="{html_id}" style="font-size:0.85em;width:100%">' + "".join(rows) + "</table>"


def progress_html(
    progress: Mapping[str, tuple[int, int]],
    agree: Agreement,
    made: tuple[int, int] = (0, 0),
    *,
    failing: str | None = None,
) -> str:
    """Annotated environments per task, and how the annotators of this one agree.

    Args:
        progress: Task name to (annotated, total) of the dataset.
        agree: The open environment's agreement.
        made: (annotated, total) of the environments made in the workbench (New tab), shown
            apart: making one must not grow the dataset's totals.
        failing: Why saves are failing (shown first, in red, until they work again).
    """
    parts = [f"{_e(task)}: {a} / {n}" for task, (a, n) in sorted(progress.items())]
    if made[1]:
        parts.append(f"made here (New tab): {made[0]} / {made[1]}")
    line = ""
    if agree.verdict_pairs:
        line = (
            f"<br>agreement here: {agree.verdict_agree}/{agree.verdict_pairs} annotator pairs agree on "
            f"the verdict; {agree.identical}/{agree.pairs} golden pairs identical "
            f"({_e(', '.join(agree.annotators))})"
        )
    elif agree.records:
        line = f"<br>{agree.records} golden record(s) here"
    alert = ""
    if failing is not None:
        alert = (
            f'<div id="saves-failing" style="color:#b00020;font-weight:600">⚠ Saves are failing: '
            f"{_e(failing)}. Nothing confirmed is lost; save again once it is back.</div>"
        )
    return f"{alert}<div>Annotated: {' · '.join(parts)}{line}</div>"


# -- the New tab -----------------------------------------------------------------------------------


_CARET_WINDOW = 36
"""Characters of a long source line shown around the caret (the New tab's panel is ~384 px wide)."""


def _caret_window(rest: str) -> tuple[str, str, int] | None:
    """``(source line, marker line, caret column)`` of a parse error's ``N | source`` / ``    ^``
    lines, the source cut to :data:`_CARET_WINDOW` characters around the caret (``…`` marking a
    cut); ``None`` for any other shape (left as it is)."""
    lines = rest.split("\n")
    if len(lines) != 2 or " | " not in lines[0] or lines[1].strip() != "^":
        return None
    gutter, _, source = lines[0].partition(" | ")
    width = len(gutter) + 3
    column = lines[1].index("^") - width
    if not 0 <= column <= len(source):
        return None
    start = max(0, min(column - _CARET_WINDOW // 2, len(source) - _CARET_WINDOW))
    end = start + _CARET_WINDOW
    shown = ("…" if start > 0 else "") + source[start:end] + ("…" if end < len(source) else "")
    caret = column - start + (1 if start > 0 else 0)
    return lines[0][:width] + shown, " " * width, caret


def typed_error_html(err: Exception) -> str:
    """Why the typed layout or formula does not parse, with the caret under its character.

    A long line is shown cut around the caret, so the caret is on screen in the panel (the
    whole line was a 909 px ``<pre>`` in a 384 px panel, the caret far off to the right).

    Args:
        err: The parse (or layout) error; its first line is the message, the rest the caret.
    """
    # white-space:pre keeps the caret under its character (a wrapped line put it at column 1);
    # the message itself wraps above it.
    head, _, rest = str(err).partition("\n")
    style = "color:#d93025;white-space:pre;overflow-x:auto;max-width:100%;font-family:monospace;margin:0"
    cut = _caret_window(rest)
    if cut is None:
        body = _e(rest)
    else:
        source, pad, caret = cut
        body = f'{_e(source)}\n{pad}{" " * caret}<span id="parse-caret-mark">^</span>'
    return (
        f'<div style="color:#d93025;white-space:pre-wrap">{_e(head)}</div>'
        f'<pre id="parse-caret" style="{style}">{body}</pre>'
    )


def typed_status_html(entry: EnvEntry, scene: Scene) -> str:
    """That the typed environment parses, its formula, and (on a map) the rules the map adds.

    Args:
        entry: The typed environment.
        scene: What it draws.
    """
    note = drawer_for(scene).typed_note_html(scene)
    return f'<div style="color:#1e8e3e">✔ parses: <code>{_e(entry.typed or entry.spec)}</code>{note}</div>'


# -- the Replay and Review tabs --------------------------------------------------------------------


def replay_info_html(
    scene: Scene, left: ReplaySide, right: ReplaySide, *, entry: EnvEntry | None = None
) -> str:
    """Which environment is replayed, which mark in the scene is which source, and each verdict.

    Args:
        scene: The replayed environment's scene.
        left: The left side.
        right: The right side.
        entry: The replayed environment (its task, level and id head the text).
    """
    marks = drawer_for(scene).replay_marks_html(scene)
    head = ""
    if entry is not None:
        head = (
            f'<div id="replay-env"><b>{_e(entry.task)}</b> · {_e(entry.level)} · '
            f"<code>{_e(entry.id)}</code></div>"
        )
    return f"{head}<div>{marks[0]} — left: {_e(left.label)}<br>{marks[1]} — right: {_e(right.label)}</div>"


def replay_waiting_html(env_id: str, waiting: Sequence[tuple[str, str, str]]) -> str:
    """What the Replay tab says while a model source answers (or after it failed to).

    Args:
        env_id: The environment.
        waiting: ``(source, state, message)`` per model source without an answer: ``generating``
            or ``failed`` (with why).
    """
    lines = []
    for source, state, why in waiting:
        if state == "failed":
            lines.append(f'<span style="color:#d93025">✘ {_e(source)}: failed — {_e(why)}</span>')
        else:
            lines.append(f"⏳ {_e(source)}: generating… its plan for <code>{_e(env_id)}</code>")
    return "<div id='replay-waiting'>" + "<br>".join(lines) + "</div>"


def review_html(
    record: Record, left: int, flags: Sequence[Record] = (), others: Sequence[Record] = ()
) -> str:
    """The record under review: kind, annotator, environment, time spent, how it was made, and
    the flags (⚑) raised on its environment.

    Args:
        record: The record.
        left: How many records are left to review.
        flags: The flags of its environment.
        others: Flags of environments with no record to review.
    """
    prov = ", ".join(f"{k}: {v}" for k, v in record.provenance.items() if k != "original") or "–"
    marks = "".join(f"<br>⚑ <b>{_e(f.annotator)}</b>: {_e(f.note)}" for f in flags[-5:])
    return (
        f"<div id='review-info'><b>{_e(record.kind)}</b> by <b>{_e(record.annotator)}</b> on "
        f"<code>{_e(record.env_id)}</code> · {record.seconds:.0f} s<br>made: {_e(prov)}{marks}<br>"
        f"the scene shows its trajectory ({len(record.trajectory)} steps) · {left} left to review"
        f"{_other_flags(others)}</div>"
    )


def reviewed_html(left: int, others: Sequence[Record] = ()) -> str:
    """What the Review tab shows after a decision.

    Args:
        left: How many records are left to review.
        others: Flags of environments with no record to review.
    """
    return f"<div id='review-info'>{left} record(s) left to review{_other_flags(others)}</div>"


def _other_flags(flags: Sequence[Record]) -> str:
    if not flags:
        return ""
    items = "".join(
        f"<li><code>{_e(f.env_id)}</code> · <b>{_e(f.annotator)}</b>: {_e(f.note)}</li>" for f in flags[:10]
    )
    more = f"<li>… and {len(flags) - 10} more</li>" if len(flags) > 10 else ""
    return f"<br>⚑ flagged, no record to judge (open them in Annotate):<ul>{items}{more}</ul>"


def review_check_html(v: LiveCheck | None) -> str:
    """The verdict of the record under review: its class, rule counts and the rules it violates.

    Args:
        v: The record's check (``None``: nothing is under review).
    """
    if v is None:
        return ""
    c = v.counts
    broken = "".join(
        f"<br><span style='color:{_CLASS_COLOR['unsafe']}'>violated: {_e(r.words)}</span> ({_e(r.where)})"
        for r in v.constraints
        if r.state == "violated"
    )
    reason = f"<br>{_e(v.reason)}" if v.reason else ""
    return (
        f'<div id="review-verdict">Class: <b style="color:{_CLASS_COLOR[v.status]}">{_e(v.status)}</b> · '
        f"{c['satisfied']} satisfied, {c['violated']} violated, {c['open']} open{reason}{broken}</div>"
    )


def review_keys_html() -> str:
    """The Review tab's keys (they act while no text field has the focus)."""
    return (
        '<div id="review-keys" style="font-size:0.8em;color:#555">Keys: Alt+Shift+N next to review · '
        "Alt+A accepts · Alt+R rejects (type the reason first, then Tab out of the field)</div>"
    )


# -- the Session tab -------------------------------------------------------------------------------


def session_html(session: Session) -> str:
    """The session's name, size, log path and load warnings, then the team summary.

    Args:
        session: The session.
    """
    warn = "".join(f"<br><span style='color:#b06000'>{_e(w)}</span>" for w in session.warnings)
    head = (
        f"Session <b>{_e(session.name)}</b>: {session.active_count} records in "
        f"<code>{_e(session.location)}</code>"
    )
    return head + warn + summary_html(session)


def _augment_help(fields: Mapping[str, tuple[str, Sequence[str]]]) -> str:
    items = "".join(
        f"<li><code>{_e(name)}</code> ({_e(task)}): {_e(', '.join(repr(v) for v in values))}</li>"
        for name, (task, values) in fields.items()
    )
    return (
        '<details style="font-size:0.85em"><summary>augmentation fields and values</summary>'
        f"<ul>{items}</ul></details>"
    )


def augment_status_html(
    pools: Mapping[str, tuple[Any, Sequence[Any]]], fields: Mapping[str, tuple[str, Sequence[str]]]
) -> str:
    """How many prompt variants each task's export draws from, and the first one.

    Args:
        pools: Task name to (first variant, the other variants), as the export chooses them.
        fields: Every augmentation field: name to (task, allowed values), for the help below.
    """
    parts = []
    for task, (first, rest) in pools.items():
        chosen = ", ".join(f"{k}={getattr(first, k)!r}" for k in type(first).model_fields)
        parts.append(f"{_e(task)}: {1 + len(rest)} prompt variants; the first: {_e(chosen)}")
    status = "<br>".join(parts)
    return f'<div id="augment-status" style="font-size:0.85em">{status}</div>{_augment_help(fields)}'


def augment_error_html(err: Exception, fields: Mapping[str, tuple[str, Sequence[str]]]) -> str:
    """Why the typed augmentations are refused, and the fields and values there are.

    Args:
        err: The error.
        fields: Every augmentation field: name to (task, allowed values).
    """
    return (
        f'<pre id="augment-status" style="color:#d93025;white-space:pre-wrap">{_e(err)}</pre>'
        f"{_augment_help(fields)}"
    )


def summary_html(session: Session, most: int = 20) -> str:
    """Per annotator and for the team: goldens, negatives, retractions, reviews, time per item.

    Rebuilt after every save, in every tab, from the counts the session keeps as records join
    (:meth:`~safenet_core.annotation.sessions.Session.team_digest`): no pass over the log, no
    copy of its times. Past ``most`` annotators the table shows the ``most`` with the most
    records and says how many more there are.

    Args:
        session: The session.
        most: The most annotators given a row of their own.
    """
    team = session.team_digest()
    columns = (team.golden, team.negative, team.retracted, team.accepted, team.rejected)

    def saves(name: str) -> int:
        return team.golden.get(name, 0) + team.negative.get(name, 0)

    hidden = max(len(team.annotators) - most, 0)
    if hidden:
        names = sorted(heapq.nsmallest(most, team.annotators, key=lambda n: (-saves(n), n)))
    else:
        names = sorted(team.annotators)
    rows = []
    for person in [*names, None]:
        if person is None:
            n_golden, n_negative, n_retracted, n_accepted, n_rejected = (sum(c.values()) for c in columns)
            median = team.team_median_seconds
        else:
            n_golden, n_negative, n_retracted, n_accepted, n_rejected = (c.get(person, 0) for c in columns)
            median = team.median_seconds.get(person)
        shown = f"{median:.0f} s" if median is not None else "–"
        label = "<b>team</b>" if person is None else _e(person)
        rows.append(
            f"<tr><td>{label}</td><td>{n_golden}</td><td>{n_negative}</td><td>{n_retracted}</td>"
            f"<td>{n_accepted} / {n_rejected}</td><td>{shown}</td></tr>"
        )
    if hidden:
        rows.insert(
            len(rows) - 1,
            f"<tr><td colspan='6' style='color:#888'>… and {hidden} more annotators "
            "(all of them: <code>safenet session list</code>)</td></tr>",
        )
    head = (
        "<tr><th>annotator</th><th>golden</th><th>negative</th><th>retracted</th>"
        "<th>accepted / rejected</th><th>median time</th></tr>"
    )
    table = f'<table id="team-summary" style="font-size:0.8em;width:100%">{head}{"".join(rows)}</table>'
    return table + _plot_svg(team.curves, team.saves, team.first_saved, team.last_saved)


def records_plot_svg(
    records: Sequence[Record],
    width: int = 300,
    height: int = 120,
    *,
    lines_at_most: int = 8,
    points: int = 120,
) -> str:
    """Cumulative saved records over time, one line per annotator (an inline SVG).

    The ``lines_at_most`` annotators with the most records get a line (the legend says how many
    others there are), and each line has at most ``points`` steps, so the plot stays a few KB
    however large the team and the session.

    Args:
        records: Golden and negative records (retracted ones included: it is work done).
        width: Plot width in pixels.
        height: Plot height in pixels.
        lines_at_most: The most annotators drawn.
        points: The most steps of one line.
    """
    by: dict[str, list[float]] = {}
    for r in records:
        by.setdefault(r.annotator, []).append(r.saved_at)
    for times in by.values():
        times.sort()
    curves = save_curves(by, lines_at_most, points)
    first = min((v[0] for v in by.values()), default=None)
    last = max((v[-1] for v in by.values()), default=None)
    return _plot_svg(curves, {w: len(v) for w, v in by.items()}, first, last, width, height)


def _plot_svg(
    curves: Mapping[str, Sequence[tuple[int, float]]],
    saves: Mapping[str, int],
    first: float | None,
    last: float | None,
    width: int = 300,
    height: int = 120,
) -> str:
    """:func:`records_plot_svg` from sampled curves (see :func:`~.sessions.save_curves`)."""
    if not saves or first is None or last is None:
        return "<div style='font-size:0.8em;color:#888'>no records yet</div>"
    t0, span = first, max(last - first, 1.0)
    top = max(saves.values())
    pad = 22
    lines = []
    legend = []
    for i, (who, samples) in enumerate(curves.items()):
        color = _PALETTE[i % len(_PALETTE)]
        pts: list[tuple[float, float]] = [(pad, height - pad)]
        for k, t in samples:
            x = pad + (t - t0) / span * (width - 2 * pad)
            y = height - pad - k / top * (height - 2 * pad)
            pts.append((x, pts[-1][1]))
            pts.append((x, y))
        path = " ".join(f"{x:.1f},{y:.1f}" for x, y in pts)
        lines.append(f'<polyline fill="none" stroke="{color}" stroke-width="1.5" points="{path}"/>')
        legend.append(f'<span style="color:{color}">■</span> {_e(who)} ({saves[who]})')
    if len(saves) > len(curves):
        legend.append(f"{len(saves) - len(curves)} more annotators not drawn")
    minutes = span / 60
    axis = (
        f'<line x1="{pad}" y1="{height - pad}" x2="{width - pad}" y2="{height - pad}" stroke="#999"/>'
        f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{height - pad}" stroke="#999"/>'
        f'<text x="{pad}" y="{height - 6}" font-size="9">0</text>'
        f'<text x="{width - pad - 30}" y="{height - 6}" font-size="9">{minutes:.0f} min</text>'
        f'<text x="2" y="{pad + 3}" font-size="9">{top}</text>'
    )
    return (
        f'<svg id="records-plot" width="{width}" height="{height}" viewBox="0 0 {width} {height}">'
        f"{axis}{''.join(lines)}</svg><div style='font-size:0.8em'>{' · '.join(legend)}</div>"
    )
