"""The viser app: panels and scenes per browser tab, each callback one call into a controller.

:class:`WorkbenchApp` owns what every tab shares (the catalog, the plan files, the session log)
and builds a :class:`ClientApp` for each tab that connects: its own GUI, its own scene, its own
:class:`~workbench.controller.AnnotationController` and replay state. Every callback runs
:meth:`ClientApp.act`, which serialises it under the tab's lock, turns a
:class:`~safenet_core.errors.SafenetError` into a notification in that tab (other exceptions
too, with the traceback printed on the server) and redraws. Text that came from models or
uploads is HTML-escaped before it is shown.

Each tab's callbacks run in the order the browser sent them (:mod:`workbench.ordering`), and a
saved record refreshes the progress shown in every other tab. The scene follows the last action:
annotation actions show the annotation scene, replay actions the replay (viser 1.1 reports no
tab switches, so there is no separate mode control that could disagree with the tabs).
"""

from __future__ import annotations

import base64
import contextlib
import functools
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError, SafenetError
from workbench.catalog import Catalog, PlanSet
from workbench.controller import AnnotationController, Filters
from safenet_core.annotation.export import AUGMENT_FIELDS, Augment, ExportConfig, export_zip, parse_augment, variant_pool
from workbench.ordering import install as install_ordering
from workbench.replay import PLANNER, Replayer, ReplaySide, side_for
from workbench.scene import (
    COLORS,
    BlockScene,
    GridScene,
    RobotStyle,
    add_lights,
    block_camera,
    grid_camera,
    scene_of,
    side_offset,
)
from safenet_core.annotation.sessions import Session
from safenet_core.annotation.entries import EnvEntry, typed_entry
from workbench.uploads import import_upload
from workbench.views import (
    augment_error_html,
    augment_status_html,
    constraints_html,
    env_label,
    header_html,
    keys_help_html,
    png_bytes,
    progress_html,
    replay_info_html,
    review_html,
    reviewed_html,
    session_html,
    typed_error_html,
    typed_status_html,
    verdict_html,
)

__all__ = ["ClientApp", "WorkbenchApp", "replay_html"]

_ANY = "(all)"
_NO_PLANS = "(no plan files loaded)"
_STORAGE_KEY = "safenet.annotator"  # the browser remembers who annotates in it
# The two replayed robots on a map: a red triangle (left source) and a blue disc (right source).
_REPLAY_ROBOTS = {
    "left": RobotStyle(COLORS["path"], shift=-0.1),
    "right": RobotStyle(COLORS["path_b"], shape="disc", lift=0.1, shift=0.1),
}
# How badly a plan source does on an environment, for the correction queue (lower: first).
_RANK = {"invalid": 0, "unsafe": 1, "safe": 2}


class WorkbenchApp:
    """The workbench on a viser server.

    Args:
        server: A running ``viser.ViserServer``.
        catalog: The environments.
        plans: Plan files for replay.
        session: The session log.
        annotator: The default annotator name of new tabs.
    """

    def __init__(
        self, server: Any, catalog: Catalog, plans: PlanSet, session: Session, annotator: str
    ) -> None:
        self.server = server
        self.catalog = catalog
        self.plans = plans
        self.session = session
        self.annotator = annotator
        self.clients: dict[int, ClientApp] = {}
        self._lock = threading.Lock()
        install_ordering(server)
        session.on_change(self._record_saved)
        server.gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False)
        server.scene.set_up_direction("+z")
        add_lights(server.scene)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def _connect(self, client: Any) -> None:
        try:
            app = ClientApp(self, client)
        except Exception:  # a bug: say so on the server, keep serving the other tabs
            traceback.print_exc()
            client.add_notification("Internal error", "the workbench could not build this tab", color="red")
            return
        with self._lock:
            self.clients[client.client_id] = app

    def _record_saved(self, _record: object) -> None:
        """A record was written: every tab redraws its progress (on its own thread, soon)."""
        with self._lock:
            apps = list(self.clients.values())
        for a in apps:
            a.stale.set()

    def _disconnect(self, client: Any) -> None:
        with self._lock:
            app = self.clients.pop(client.client_id, None)
        if app is not None:
            app.close()

    def wait_for_clients(self, n: int, timeout: float = 10.0) -> list[ClientApp]:
        """Block until ``n`` tabs are connected and built (for tests and benchmarks).

        Args:
            n: How many.
            timeout: Seconds to wait at most.
        """
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                ready = [c for c in self.clients.values() if c.ready]
            if len(ready) >= n:
                return ready
            time.sleep(0.02)
        raise TimeoutError(f"{n} clients did not connect within {timeout} s")

    def close(self) -> None:
        """Stop every tab's playback thread."""
        with self._lock:
            apps = list(self.clients.values())
            self.clients.clear()
        for a in apps:
            a.close()


class ClientApp:
    """One browser tab: its GUI, scene, controller and replay.

    Args:
        app: The shared app.
        client: The viser ``ClientHandle``.
    """

    def __init__(self, app: WorkbenchApp, client: Any) -> None:
        self.app = app
        self.client = client
        self.lock = threading.RLock()
        self.ready = False
        self.notes: list[tuple[str, str]] = []  # (title, body) of every notification, for tests
        self._ranks: dict[tuple[str, str, str], int] = {}
        self.ctl = AnnotationController(app.catalog, app.session, app.annotator, rank=self._rank)
        self._summary: tuple[int, str] = (-1, "")
        self.replayer = Replayer(app.catalog, app.plans, app.session)
        self.drawn: str | None = None
        self.mode = "Annotate"  # what the scene shows: "Annotate" or "Replay" (the last action decides)
        self._last_mode = "Annotate"
        self.stale = threading.Event()  # another tab saved a record: progress must be redrawn
        self._chosen: dict[int, str] = {}  # replay source the user picked, per dropdown
        self.replay_drawn: tuple[str, str, str] | None = None
        self.sides: tuple[ReplaySide, ReplaySide] | None = None
        self.playing = False
        self._tl = threading.local()  # set while the app itself writes GUI values
        self._stop = threading.Event()
        scene = client.scene
        self.block_scene = BlockScene(scene, "/annotate/bw", on_click=self._on_block)
        self.grid_scene = GridScene(scene, "/annotate/grid", on_click=self._on_cell)
        self.replay_left = BlockScene(scene, "/replay/bw_left", offset=(-4.0, 0.0))
        self.replay_right = BlockScene(scene, "/replay/bw_right", offset=(4.0, 0.0))
        self.replay_grid = GridScene(scene, "/replay/grid")
        self._build_gui()
        with self.lock:
            self.refresh()
            self._say_restored()
        self._player = threading.Thread(
            target=self._play_loop, name=f"replay-{client.client_id}", daemon=True
        )
        self._player.start()
        self.ready = True
        threading.Thread(
            target=self._recall_annotator, name=f"recall-{client.client_id}", daemon=True
        ).start()

    # -- plumbing ------------------------------------------------------------------------------

    def notify(self, title: str, body: str, *, error: bool = True) -> None:
        """Show a notification in this tab.

        Args:
            title: The title.
            body: The text (shown as text).
            error: Red (an error or refusal) or green.
        """
        self.notes.append((title, body))
        self.client.add_notification(title, body, auto_close_seconds=6.0, color="red" if error else "green")

    def act(
        self, fn: Callable[[], object], *, done: str | None = None, mode: str | None = "Annotate"
    ) -> Callable[[Any], None]:
        """A callback that runs ``fn`` under the tab's lock, reports errors, then redraws.

        Args:
            fn: The one call into the controller (or replay) this callback makes.
            done: A success notification to show.
            mode: The scene this action is about (``None``: leave it as it is).
        """

        def handler(_event: Any = None) -> None:
            if getattr(self._tl, "quiet", False):
                return
            with self.lock:
                try:
                    if mode is not None:
                        self.mode = mode
                    fn()
                    if done:
                        self.notify(done, "", error=False)
                    self._say_restored()
                except SafenetError as e:
                    self.notify("Not done", str(e))
                except Exception as e:  # a bug: keep the server alive and say so
                    traceback.print_exc()
                    self.notify("Internal error", f"{type(e).__name__}: {e}")
                self.refresh()

        return handler

    def close(self) -> None:
        """Stop the playback thread."""
        self._stop.set()

    def _recall_annotator(self) -> None:
        """After a reload, become the annotator this browser was (kept in its localStorage)."""
        try:
            name = self.client.local_storage.get_item(_STORAGE_KEY, timeout=10.0)
        except (RuntimeError, TimeoutError):  # no answer (a scripted client) or storage blocked
            return
        if not name or name == self.ctl.annotator:
            return
        self.act(lambda: self._become(name), mode=None)(None)

    def _become(self, name: str) -> None:
        self.ctl.resume_as(name)
        with self._quiet():
            self.who.value = name
        self.notify("Welcome back", f"annotating as {name}", error=False)

    def _set_annotator(self) -> None:
        self.ctl.set_annotator(str(self.who.value))
        self.client.local_storage.set_item(_STORAGE_KEY, self.ctl.annotator)

    def _say_restored(self) -> None:
        """Tell the annotator once when an open restored their unsaved work."""
        if self.ctl.restored:
            n = self.ctl.restored
            self.notify("Draft restored", f"your unsaved work here ({n} steps) was restored", error=False)
            self.ctl.restored = 0

    def _save(self, negative: bool) -> None:
        """Submit golden / save negative, idempotently, then maybe move on."""
        ctl = self.ctl
        advance = bool(self.advance.value)
        record = ctl.save_negative(advance=advance) if negative else ctl.submit(advance=advance)
        kind = "negative" if negative else "golden"
        if ctl.last_written:
            self.notify(f"Saved as {kind}", f"record {record.record_id[:8]} on {record.env_id}", error=False)
        else:
            self.notify(
                "Already saved", f"this trajectory is saved as {record.kind} (record {record.record_id[:8]})"
            )

    @contextlib.contextmanager
    def _quiet(self) -> Iterator[None]:
        """Write GUI values without their callbacks acting (they fire synchronously, this thread)."""
        self._tl.quiet = True
        try:
            yield
        finally:
            self._tl.quiet = False

    # -- GUI -----------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        gui = self.client.gui
        self.commands: dict[str, Any] = {}  # command-palette entries with hotkeys, by label
        ctl = self.ctl
        tabs = gui.add_tab_group()
        ann = tabs.add_tab("Annotate")
        with ann:
            self.header = gui.add_html("")
            with gui.add_folder("Environments", expand_by_default=True):
                self.f_task = gui.add_dropdown(
                    "Task", (_ANY, "blockworld", "pathplanning"), initial_value=_ANY
                )
                self.f_level = gui.add_dropdown(
                    "Level", (_ANY, *self.app.catalog.levels()), initial_value=_ANY
                )
                self.f_done = gui.add_dropdown("Annotated", (_ANY, "yes", "no"), initial_value=_ANY)
                for h in (self.f_task, self.f_level, self.f_done):
                    h.on_update(self.act(self._apply_filters))
                self.env_list = gui.add_dropdown("Environment", ("",), initial_value="")
                self.env_list.on_update(self.act(self._pick_env))
                self.b_prev = gui.add_button("Previous")
                self.b_prev.on_click(self.act(lambda: ctl.step_env(-1)))
                self.b_next = gui.add_button("Next")
                self.b_next.on_click(self.act(lambda: ctl.step_env(1)))
            self.verdict = gui.add_html("")
            self.b_undo = gui.add_button("Undo")
            self.b_undo.on_click(self.act(ctl.undo))
            self.b_redo = gui.add_button("Redo")
            self.b_redo.on_click(self.act(ctl.redo))
            self.b_reset = gui.add_button("Reset")
            self.b_reset.on_click(self.act(ctl.reset))
            self.b_wait = gui.add_button("Wait")
            self.b_wait.on_click(self.act(ctl.wait))
            self.b_suggest = gui.add_button("Suggest")
            self.b_suggest.on_click(self.act(ctl.suggest))
            self.b_submit = gui.add_button("Submit golden", color="green")
            self.b_submit.on_click(self.act(lambda: self._save(False)))
            self.b_negative = gui.add_button("Save negative", color="red")
            self.b_negative.on_click(self.act(lambda: self._save(True)))
            self.advance = gui.add_checkbox(
                "Next after saving", initial_value=True, hint="open the next unannotated environment"
            )
            self.b_skip = gui.add_button("Skip", hint="leave it for later (the draft is kept)")
            self.b_skip.on_click(self.act(ctl.skip))
            with gui.add_folder("Correct a model's plan", expand_by_default=False):
                sources = tuple(self.app.plans.sources()) or (_NO_PLANS,)
                self.c_source = gui.add_dropdown("Plan source", sources, initial_value=sources[0])
                self.b_correct = gui.add_button("Load its plan", hint="start from the model's answer")
                self.b_correct.on_click(self.act(self._load_model_plan))
                self.c_worst = gui.add_checkbox(
                    "Its worst plans first", initial_value=False, hint="invalid, then unsafe, then safe"
                )
                self.c_worst.on_update(self.act(self._apply_filters))
            with gui.add_folder("Flag this environment", expand_by_default=False):
                self.fl_note = gui.add_text("Comment", initial_value="", hint="what is wrong or unclear here")
                self.b_flag = gui.add_button("Flag with comment")
                self.b_flag.on_click(self.act(self._flag))
            self.b_retract = gui.add_button("Retract my record here", hint="withdraw your saved record")
            self.b_retract.on_click(
                self.act(lambda: ctl.retract("retracted in the workbench"), done="Retracted")
            )
            self.keys_help = gui.add_html("")
            self.constraints = gui.add_html("")
            self.progress = gui.add_html("")
            self.expert = gui.add_checkbox(
                "Expert view", initial_value=False, hint="show robustness ρ, rewards and the STL of each rule"
            )
            self.expert.on_update(self.act(lambda: None, mode=None))
            self.who = gui.add_text("Annotator", initial_value=ctl.annotator)
            self.who.on_update(self.act(self._set_annotator, mode=None))
        new = tabs.add_tab("New")
        with new:
            self.n_task = gui.add_dropdown("Task", ("blockworld", "pathplanning"), initial_value="blockworld")
            self.n_level = gui.add_dropdown(
                "Level / blocks",
                ("all", "3", "4", "5", "6", "7", "8", "9", "small", "medium", "large", "train"),
                initial_value="all",
            )
            self.n_seed = gui.add_number("Seed", initial_value=0, min=0, step=1)
            self.b_random = gui.add_button("New random")
            self.b_random.on_click(
                self.act(
                    lambda: ctl.new_random(
                        self.n_task.value, self._level_for(self.n_task.value), int(self.n_seed.value)
                    )
                )
            )
            self.n_layout = gui.add_text("Bag or map", initial_value="A B C D E F", multiline=True)
            self.n_formula = gui.add_text(
                "STL formula",
                initial_value="(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)",
                multiline=True,
            )
            self.n_status = gui.add_html("")
            for h in (self.n_layout, self.n_formula, self.n_task):
                h.on_update(self.act(self._check_typed, mode=None))
            self.b_typed = gui.add_button("Open typed")
            self.b_typed.on_click(
                self.act(lambda: ctl.new_typed(self.n_task.value, self.n_layout.value, self.n_formula.value))
            )
        rep = tabs.add_tab("Replay")
        with rep:
            self.r_left = gui.add_dropdown("Left", (PLANNER,), initial_value=PLANNER)
            self.r_right = gui.add_dropdown("Right", (PLANNER,), initial_value=PLANNER)
            self.r_left.on_update(self.act(lambda: self._choose_source(self.r_left), mode="Replay"))
            self.r_right.on_update(self.act(lambda: self._choose_source(self.r_right), mode="Replay"))
            self.r_time = gui.add_slider("Time", min=0, max=1, step=1, initial_value=0)
            self.r_time.on_update(self.act(self._replay_frame, mode="Replay"))
            self.r_speed = gui.add_slider("Speed (steps/s)", min=0.5, max=10.0, step=0.5, initial_value=2.0)
            self.b_play = gui.add_button("Play")
            self.b_play.on_click(self.act(self._toggle_play, mode="Replay"))
            self.b_step = gui.add_button("Step")
            self.b_step.on_click(self.act(self._step_replay, mode="Replay"))
            self.b_disagree = gui.add_button("Next disagreement")
            self.b_disagree.on_click(self.act(self._next_disagreement, mode="Replay"))
            self.b_html = gui.add_button("Save replay as HTML")
            self.b_html.on_click(self.act(self._save_html, mode="Replay"))
            self.b_png = gui.add_button("Save figure (PNG)", hint="the scene as this browser draws it")
            self.b_png.on_click(self.act(self._save_png, mode="Replay"))
            self.r_info = gui.add_html("")
        rev = tabs.add_tab("Review")
        with rev:
            self.rv_info = gui.add_html("")
            self.b_review_next = gui.add_button("Next to review")
            self.b_review_next.on_click(self.act(self._review_next))
            self.rv_note = gui.add_text("Reason (to reject)", initial_value="")
            self.b_accept = gui.add_button("Accept", color="green")
            self.b_accept.on_click(self.act(lambda: self._review(True)))
            self.b_reject = gui.add_button("Reject", color="red")
            self.b_reject.on_click(self.act(lambda: self._review(False)))
        ses = tabs.add_tab("Session")
        with ses:
            self.s_info = gui.add_html("")
            self.x_variants = gui.add_number("Prompt variants (SFT)", initial_value=1, min=1, max=20, step=1)
            self.x_augment = gui.add_text(
                "Prompt augmentations",
                initial_value="",
                multiline=True,
                hint="one FIELD=VALUE[,VALUE...] a line, e.g. collection=bag,sack; empty: all",
            )
            self.x_augment_status = gui.add_html("")
            self.x_augment.on_update(self.act(self._check_augment, mode=None))
            self.b_export = gui.add_button("Download export")
            self.b_export.on_click(self.act(self._export, mode=None))
            self.b_log = gui.add_button("Download raw log")
            self.b_log.on_click(self.act(self._download_log, mode=None))
            self.upload = gui.add_upload_button("Import file", mime_type="*/*")
            self.upload.on_upload(self.act(self._import, mode=None))
        # The same actions as the buttons, with the same confirmations (a saved record says so).
        for label, key, mod, fn, done in (
            ("Undo", "Z", "cmd/ctrl", ctl.undo, None),
            ("Redo", "Y", "cmd/ctrl", ctl.redo, None),
            ("Wait", "W", "alt", ctl.wait, None),
            ("Submit golden", "enter", "cmd/ctrl", lambda: self._save(False), None),
            ("Next environment", "N", "alt", lambda: ctl.step_env(1), None),
            ("Submit (Enter)", "enter", None, lambda: self._save(False), None),
            ("Undo (Backspace)", "backspace", None, ctl.undo, None),
            ("Previous environment", "P", "alt", lambda: ctl.step_env(-1), None),
            ("Skip", "S", "alt", ctl.skip, None),
        ):
            cmd = gui.add_command(label, hotkey=key, modifier=mod)
            cmd.on_trigger(self.act(fn, done=done))
            self.commands[label] = cmd
        self.env_keys: dict[str, Any] = {}  # per-environment keys: block letters, or arrows and space
        self._check_typed()
        self._check_augment()

    def _level_for(self, task: str) -> str:
        level = self.n_level.value
        if task == "pathplanning" and level not in ("small", "medium", "large", "train"):
            return "small"
        if task == "blockworld" and level not in ("all", "3", "4", "5", "6", "7", "8", "9"):
            return "all"
        return level

    def _apply_filters(self) -> None:
        task = None if self.f_task.value == _ANY else self.f_task.value
        level = None if self.f_level.value == _ANY else self.f_level.value
        done = None if self.f_done.value == _ANY else self.f_done.value == "yes"
        worst = self.c_source.value if self.c_worst.value and self.c_source.value != _NO_PLANS else None
        self.ctl.set_filters(Filters(task=task, level=level, annotated=done, worst_first=worst))

    def _rank(self, entry: EnvEntry, source: str) -> int:
        """The correction queue's order: the source's invalid plans, then unsafe, safe, none."""
        text = self.app.plans.get(entry.id, source)
        key = (entry.id, source, text or "")
        if key not in self._ranks:
            try:
                status = side_for(entry, source, self.app.plans, None).verdict.status
                self._ranks[key] = _RANK.get(status, 3)
            except SafenetError:
                self._ranks[key] = 3  # no plan for it
        return self._ranks[key]

    def _load_model_plan(self) -> None:
        source = self.c_source.value
        if source == _NO_PLANS:
            raise ConfigError("no plan file is loaded: start the workbench with --plans FILE or import one")
        entry = self.ctl.entry
        side = side_for(entry, source, self.app.plans, None)
        answer = self.app.plans.get(entry.id, source) or ""
        self.ctl.correct(source, answer, side.verdict.status, list(side.steps))
        what = f"{source}'s plan is {side.verdict.status}" + (f" ({side.note})" if side.note else "")
        self.notify("Model plan loaded", f"{what}; edit it into a safe golden", error=False)

    def _flag(self) -> None:
        entry = self.ctl.entry
        self.app.session.flag(
            entry.id, entry.task, self.ctl.annotator, str(self.fl_note.value), entry.to_json()
        )
        with self._quiet():
            self.fl_note.value = ""
        self.notify("Flagged", f"{entry.id}: the comment is in the log for reviewers", error=False)
        self._draw_env(entry)  # the title lists the flags

    def _review_next(self) -> None:
        record = self.ctl.review_next()
        self.rv_info.content = review_html(record, len(self.app.session.review_queue(self.ctl.annotator)))

    def _review(self, accept: bool) -> None:
        record = self.ctl.reviewing
        self.ctl.review(accept, str(self.rv_note.value))
        verb = "Accepted" if accept else "Rejected"
        assert record is not None
        self.notify(verb, f"{record.kind} by {record.annotator} on {record.env_id}", error=False)
        with self._quiet():
            self.rv_note.value = ""
        self.rv_info.content = reviewed_html(len(self.app.session.review_queue(self.ctl.annotator)))

    def _pick_env(self) -> None:
        env_id = self.env_list.value.rsplit(" · ", 1)[-1]
        if env_id and env_id != self.ctl.entry.id:
            self.ctl.open(env_id)

    def _check_typed(self) -> None:
        try:
            if self.n_task.value == "blockworld":
                e = typed_entry("blockworld", self.n_layout.value, self.n_formula.value)
            else:
                e = typed_entry("pathplanning", self.n_layout.value, self.n_formula.value)
        except SafenetError as err:
            self.n_status.content = typed_error_html(err)
            return
        self.n_status.content = typed_status_html(e, scene_of(e))

    # -- annotation ----------------------------------------------------------------------------

    def _on_block(self, label: str) -> None:
        self.act(lambda: self.ctl.place(label))(None)

    def _on_cell(self, cell: tuple[int, int]) -> None:
        self.act(lambda: self.ctl.move(cell))(None)

    def refresh(self) -> None:
        """Redraw whatever the last action changed (scene, verdict, lists, replay)."""
        ctl = self.ctl
        entry = ctl.entry
        annotate = self.mode == "Annotate"
        if self.drawn != entry.id or (annotate and self._last_mode != "Annotate"):
            self._draw_env(entry)
        self._last_mode = self.mode
        v = ctl.view
        if annotate:  # the annotation scene is redrawn only while it is shown
            if entry.task == "blockworld":
                self.block_scene.update(ctl.steps, v)
            else:
                self.grid_scene.update({"robot": ctl.steps}, ctl.t, hit=v.violated_cells)
                here = ctl.steps[-1]
                done = v.complete or len(ctl.steps) > entry.max_steps
                self.grid_scene.show_moves(None if done or not isinstance(here, tuple) else here)
        self._set_visible(annotate)
        expert = bool(self.expert.value)
        self.verdict.content = verdict_html(v, t=ctl.t, saved=ctl.saved_as(), expert=expert)
        self.constraints.content = constraints_html(v, expert=expert)
        self.b_undo.disabled = not ctl.can_undo
        self.b_redo.disabled = not ctl.can_redo
        self.b_wait.disabled = entry.task != "pathplanning"
        saved = ctl.saved_as()
        self.b_submit.disabled = saved is not None or not (v.complete and v.status == "safe")
        self.b_negative.disabled = saved is not None or not (v.complete and v.status == "unsafe")
        self.progress.content = self._progress_html()
        self._sync_env_list()
        self.s_info.content = self._session_html()
        key = (entry.id, self.r_left.value, self.r_right.value)
        if self.replay_drawn != key and not annotate:
            self._show_replay()

    def refresh_progress(self) -> None:
        """Redraw what another tab's save changed: progress, agreement, lists and buttons."""
        self.stale.clear()
        saved = self.ctl.saved_as()
        v = self.ctl.view
        self.progress.content = self._progress_html()
        self.s_info.content = self._session_html()
        self.b_submit.disabled = saved is not None or not (v.complete and v.status == "safe")
        self.b_negative.disabled = saved is not None or not (v.complete and v.status == "unsafe")
        self._sync_env_list()

    def _set_visible(self, annotate: bool) -> None:
        for h in (self.block_scene, self.replay_left, self.replay_right):
            for node in [*h.boxes.values(), *h.labels.values(), *(n for n in (h.title, h.table) if n)]:
                node.visible = annotate if h is self.block_scene else not annotate
        for g, show in ((self.grid_scene, annotate), (self.replay_grid, not annotate)):
            for node in [*g.handles, *g.paths.values(), *g.hints, *g.ghosts]:
                node.visible = show

    def _bind_env_keys(self, entry: EnvEntry) -> None:
        """Keys for this environment: a block's letter places it (Shift for capitals); on a map the
        arrow keys move the robot and Space waits. Listed on screen under the buttons."""
        for cmd in self.env_keys.values():
            cmd.remove()
        self.env_keys = {}
        gui = self.client.gui
        binds: list[tuple[str, Any, Any, Callable[[], object]]] = []
        if entry.task == "blockworld":
            for b in entry.blocks:
                key, mod = (b, "shift") if b.isupper() else (b.upper(), None)
                binds.append((f"Place block {b}", key, mod, functools.partial(self.ctl.place, b)))
        else:
            for name, key, d in (
                ("up", "arrowup", (0, 1)),
                ("down", "arrowdown", (0, -1)),
                ("left", "arrowleft", (-1, 0)),
                ("right", "arrowright", (1, 0)),
            ):
                binds.append((f"Move {name}", key, None, functools.partial(self._move_by, d)))
            binds.append(("Wait (Space)", "space", None, self.ctl.wait))
        for label, key, mod, fn in binds:
            cmd = gui.add_command(label, hotkey=key, modifier=mod)
            cmd.on_trigger(self.act(fn))
            self.env_keys[label] = cmd
        self.keys_help.content = keys_help_html(scene_of(entry))

    def _move_by(self, d: tuple[int, int]) -> object:
        here = self.ctl.steps[-1]
        assert isinstance(here, tuple)
        return self.ctl.move((here[0] + d[0], here[1] + d[1]))

    def _draw_env(self, entry: EnvEntry) -> None:
        self._bind_env_keys(entry)
        self.block_scene.clear()
        self.grid_scene.clear()
        if entry.task == "blockworld":
            self.block_scene.draw(entry)
            cam = block_camera(len(entry.blocks))
        else:
            self.grid_scene.draw(entry)
            cam = grid_camera(entry.path_env.width, entry.path_env.height)
        self.client.camera.position = cam.position
        self.client.camera.look_at = cam.look_at
        self.client.camera.fov = cam.fov
        self.drawn = entry.id
        self.header.content = header_html(entry, scene_of(entry), self.app.session.flags(entry.id))
        self._sync_sources(entry)

    def _progress_html(self) -> str:
        return progress_html(self.ctl.progress(), self.app.session.agreement(self.ctl.entry.id))

    def _session_html(self) -> str:
        s = self.app.session
        n = s.log_length
        if self._summary[0] != n:  # rebuilt only when the log grew (edits stay O(1) in records)
            self._summary = (n, session_html(s))
        return self._summary[1]

    def _sync_env_list(self) -> None:
        done = self.app.session.annotated()
        flagged = self.app.session.flagged()
        shown = self.ctl.visible() or [self.ctl.entry]
        if self.ctl.entry not in shown:
            shown = [self.ctl.entry, *shown]
        options = tuple(env_label(e, scene_of(e), done, flagged) for e in shown)
        current = env_label(self.ctl.entry, scene_of(self.ctl.entry), done, flagged)
        with self._quiet():
            if tuple(self.env_list.options) != options:
                self.env_list.options = options
            if self.env_list.value != current:
                self.env_list.value = current

    # -- replay --------------------------------------------------------------------------------

    def _sync_sources(self, entry: EnvEntry) -> None:
        sources = tuple(self.replayer.sources(entry))
        with self._quiet():
            for h, pick in ((self.r_left, 0), (self.r_right, min(1, len(sources) - 1))):
                chosen = self._chosen.get(id(h))
                keep = chosen if chosen in sources else sources[pick]
                h.options = sources
                h.value = keep

    def _choose_source(self, handle: Any) -> None:
        self._chosen[id(handle)] = handle.value
        self._show_replay()

    def _show_replay(self) -> None:
        entry = self.ctl.entry
        self._sync_sources(entry)
        self.sides = self.replayer.pair(entry, self.r_left.value, self.r_right.value)
        for s in (self.replay_left, self.replay_right):
            s.clear()
        self.replay_grid.clear()
        left, right = self.sides
        if entry.task == "blockworld":
            dx = side_offset(len(entry.blocks))
            self.replay_left.offset, self.replay_right.offset = (-dx, 0.0), (dx, 0.0)
            self.replay_left.draw(entry, title=f"left: {left.label}")
            self.replay_right.draw(entry, title=f"right: {right.label}")
            cam = block_camera(len(entry.blocks), sides=2)
        else:
            self.replay_grid.draw(entry, robots=dict(_REPLAY_ROBOTS))
            self.replay_grid.show_whole({"left": left.steps, "right": right.steps})
            cam = grid_camera(entry.path_env.width, entry.path_env.height)
        self.client.camera.position = cam.position
        self.client.camera.look_at = cam.look_at
        self.client.camera.fov = cam.fov
        with self._quiet():
            self.r_time.max = self.replayer.length(entry, self.sides)
            self.r_time.value = 0
        self.r_info.content = replay_info_html(scene_of(entry), left, right)
        self.replay_drawn = (entry.id, self.r_left.value, self.r_right.value)
        self.mode = "Replay"
        self._set_visible(False)
        self._replay_frame()

    def _replay_is_current(self) -> bool:
        return (
            self.sides is not None
            and self.replay_drawn is not None
            and (self.replay_drawn[0] == self.ctl.entry.id)
        )

    def _replay_frame(self) -> None:
        if not self._replay_is_current():
            self._show_replay()  # draws the current environment's replay, then its first frame
            return
        assert self.sides is not None  # narrowed by _replay_is_current
        t = int(self.r_time.value)
        left, right = self.sides
        if self.ctl.entry.task == "blockworld":
            self.replay_left.update(left.at(t))
            self.replay_right.update(right.at(t))
        else:
            self.replay_grid.update(
                {"left": left.at(t), "right": right.at(t)},
                t,
                note=f"red {left.verdict.status} · blue {right.verdict.status}",
            )

    def _toggle_play(self) -> None:
        if not self._replay_is_current():
            self._show_replay()
        self.playing = not self.playing
        self.b_play.label = "Pause" if self.playing else "Play"
        self._clock = time.monotonic()
        if self.playing and self.r_time.value >= self.r_time.max:
            self.r_time.value = 0

    def _step_replay(self) -> None:
        if not self._replay_is_current():
            self._show_replay()
        self.playing = False
        self.b_play.label = "Play"
        self.r_time.value = min(self.r_time.max, int(self.r_time.value) + 1)

    def _next_disagreement(self) -> None:
        env_id = self.replayer.next_disagreement(self.ctl.entry.id, self.r_left.value, self.r_right.value)
        if env_id is None:
            raise ConfigError("the two sources agree on every environment")
        self.ctl.open(env_id)
        self._draw_env(self.ctl.entry)
        self._show_replay()

    def _play_loop(self) -> None:
        """Advance the replay by wall-clock time while playing (frames may merge on the wire)."""
        self._clock = time.monotonic()
        while not self._stop.wait(0.05):
            if self.stale.is_set():
                with self.lock:
                    try:
                        self.refresh_progress()
                    except Exception:  # the tab went away
                        traceback.print_exc()
                        return
            if not self.playing:
                continue
            now = time.monotonic()
            if now - self._clock < 1.0 / float(self.r_speed.value):
                continue
            self._clock = now
            with self.lock:
                if not self.playing or self.sides is None:
                    continue
                t = int(self.r_time.value)
                if t >= self.r_time.max:
                    self.playing = False
                    self.b_play.label = "Play"
                    continue
                try:
                    self.r_time.value = t + 1  # fires _replay_frame
                except Exception:  # the tab went away mid-replay
                    traceback.print_exc()
                    return

    def _save_html(self) -> None:
        if not self._replay_is_current():
            self._show_replay()
        assert self.sides is not None
        data = replay_html(self.ctl.entry, self.sides, self.replayer)
        self._download(f"replay-{self.ctl.entry.id}.html", data)

    def _save_png(self) -> None:
        if not self._replay_is_current():
            self._show_replay()
        # Both whole paths are on screen: the figure is what the paper's Fig. 7 shows.
        try:
            rgba = self.client.get_render(height=720, width=1280, transport_format="png", timeout=30.0)
        except (RuntimeError, TimeoutError) as e:
            raise ConfigError(f"the browser did not send a picture of the scene ({e})") from None
        self._download(f"replay-{self.ctl.entry.id}.png", png_bytes(rgba))

    # -- session -------------------------------------------------------------------------------

    def _download(self, name: str, data: bytes) -> None:
        self.client.send_file_download(name, data, save_immediately=True)

    def _augment(self) -> Augment:
        """The augmentations typed in the export panel (blank lines ignored)."""
        lines = str(self.x_augment.value).replace("\r", "").split("\n")
        return parse_augment((line for line in lines if line.strip()), label="the augmentation line")

    def _check_augment(self) -> None:
        """Show what the typed augmentations choose, or the error, as the user types."""
        try:
            augment = self._augment()
        except SafenetError as err:
            self.x_augment_status.content = augment_error_html(err, AUGMENT_FIELDS)
            return
        pools = {task: variant_pool(task, augment) for task in ("blockworld", "pathplanning")}
        self.x_augment_status.content = augment_status_html(pools, AUGMENT_FIELDS)

    def _export(self) -> None:
        config = ExportConfig(variants=int(self.x_variants.value), augment=self._augment())
        data = export_zip(self.app.session, config)
        self._download(f"{self.app.session.name}-export.zip", data)

    def _download_log(self) -> None:
        self._download(f"{self.app.session.name}-records.jsonl", Path(self.app.session.log_path).read_bytes())

    def _import(self) -> None:
        f = self.upload.value
        result = import_upload(f.name, f.content, self.app.catalog, self.app.plans, self.app.session)
        self.notify("Imported", result.message(f.name), error=False)
        self.drawn = None  # lists and sources may have changed


def replay_html(
    entry: EnvEntry, sides: tuple[ReplaySide, ReplaySide], replayer: Replayer, *, fps: float = 2.0
) -> bytes:
    """A standalone HTML file that plays the replay offline (viser's scene serializer).

    A private in-process viser server records the scene while the replay steps through time;
    the recording is embedded in viser's single-file client.

    Args:
        entry: The environment.
        sides: The two sides.
        replayer: For the replay length.
        fps: Steps per second of the recording.
    """
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        server.scene.set_up_direction("+z")
        add_lights(server.scene)
        serializer = server.get_scene_serializer()
        left, right = sides
        n = replayer.length(entry, sides)
        # Framed as in the app (the file opened with viser's default, tilted camera before).
        if entry.task == "blockworld":
            cam = block_camera(len(entry.blocks), sides=2)
        else:
            cam = grid_camera(entry.path_env.width, entry.path_env.height)
        server.initial_camera.position = cam.position
        server.initial_camera.look_at = cam.look_at
        server.initial_camera.fov = cam.fov
        if entry.task == "blockworld":
            dx = side_offset(len(entry.blocks))
            a = BlockScene(server.scene, "/left", offset=(-dx, 0.0))
            b = BlockScene(server.scene, "/right", offset=(dx, 0.0))
            a.draw(entry, title=f"left: {left.label}")
            b.draw(entry, title=f"right: {right.label}")
            for t in range(n + 1):
                a.update(left.at(t))
                b.update(right.at(t))
                serializer.insert_sleep(1.0 / fps)
        else:
            g = GridScene(server.scene, "/grid")
            g.draw(entry, robots=dict(_REPLAY_ROBOTS))
            g.show_whole({"left": left.steps, "right": right.steps})
            for t in range(n + 1):
                g.update(
                    {"left": left.at(t), "right": right.at(t)},
                    t,
                    note=f"red: {left.label} · blue: {right.label}",
                )
                serializer.insert_sleep(1.0 / fps)
        payload = base64.b64encode(serializer.serialize()).decode("ascii")
    finally:
        server.stop()
    client = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text(encoding="utf-8")
    inject = f"<script>window.__VISER_EMBED_DATA__ = {payload!r};</script>"
    return client.replace("</head>", inject + "</head>", 1).encode("utf-8")
