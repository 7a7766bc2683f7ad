"""The viser app: panels and scenes per browser tab, each callback one call into a controller.

:class:`WorkbenchApp` owns what every tab shares (the catalog, the plan files, the session log)
and builds a :class:`ClientApp` for each tab that connects: its own panels
(:mod:`workbench.panels`), scenes (:mod:`workbench.scene`, drawn by the task's scene kind),
:class:`~workbench.controller.AnnotationController` and
:class:`~workbench.replay.ReplayController`. ``ClientApp`` only wires widgets to those
controllers and draws what they say; the HTML it shows comes from :mod:`workbench.views`.
Every callback runs :meth:`ClientApp.act`, which serialises it under the tab's lock, turns a
:class:`~safenet_core.errors.SafenetError` into a notification in that tab (other exceptions
too, with the traceback printed on the server) and redraws. Text that came from models or
uploads is HTML-escaped before it is shown.

Each tab's callbacks run in the order the browser sent them (:mod:`workbench.ordering`), and a
saved record refreshes the progress shown in every other tab. The scene follows the active tab
and the last action: viser 1.1 reports no tab switches, so the page presses a hidden button per
tab when that tab is chosen (:data:`workbench.views.SCENE_TABS`); annotation actions show the
annotation scene, replay actions the replay.
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar

from safenet_core.annotation.export import ExportConfig, export_zip
from safenet_core.annotation.sessions import Record, Session
from safenet_core.errors import ConfigError, SafenetError
from safenet_core.tasks import Scene, tasks
from safenet_core.tasks.entries import EnvEntry
from workbench.catalog import Catalog, PlanSet
from workbench.controller import AnnotationController
from workbench.model_source import ModelPlans
from workbench.ordering import install as install_ordering
from workbench.panels import build_panels
from workbench.panels.annotate import chosen_env, chosen_source, filter_values, filters_of, show_check
from workbench.panels.new import check_typed, level_for, show_levels, typed_for
from workbench.panels.session import augment_of, check_augment, show_summary
from workbench.replay import ReplayController, Replayer, Side, side_for
from workbench.scene import CameraView, EnvScene, ReplayScene, add_lights, draw_replay, replay_html, scene_of
from workbench.scenes import KeyActions, drawer_for
from workbench.uploads import import_upload
from workbench.views import (
    constraints_html,
    env_label,
    header_html,
    keys_help_html,
    progress_html,
    replay_info_html,
    replay_waiting_html,
    review_check_html,
    review_html,
    reviewed_html,
)
from workbench.wakeups import install as install_wakeups

if TYPE_CHECKING:
    from viser import ClientHandle, CommandHandle, GuiInputHandle, ViserServer

T = TypeVar("T")

__all__ = ["ClientApp", "WorkbenchApp"]

POLL_SECONDS = 0.5  # how often a server reads the records other servers saved to its session
_STORAGE_KEY = "safenet.annotator"  # the browser remembers who annotates in it


class WorkbenchApp:
    """The workbench on a viser server.

    Args:
        server: A running ``viser.ViserServer``.
        catalog: The environments.
        plans: Plan files for replay.
        session: The session log.
        annotator: The default annotator name of new tabs.
        models: Model sources that answer environments on demand (``--model-source``).
    """

    def __init__(
        self,
        server: ViserServer,
        catalog: Catalog,
        plans: PlanSet,
        session: Session,
        annotator: str,
        models: ModelPlans | None = None,
    ) -> None:
        self.server = server
        self.catalog = catalog
        self.plans = plans
        self.session = session
        self.annotator = annotator
        self.models = models
        self.clients: dict[int, ClientApp] = {}
        self._lock = threading.Lock()
        install_ordering(server)
        install_wakeups(server)
        session.on_change(self._record_saved)
        self._closed = threading.Event()
        self.poll_errors: list[str] = []  # why reading other servers' records failed (last few)
        self.health: str | None = None  # why saves are failing, as every tab shows it (None: they work)
        self._poller = threading.Thread(target=self._poll_session, name="session-poll", daemon=True)
        self._poller.start()
        server.gui.configure_theme(show_share_button=False, control_width="large", dark_mode=False)
        server.scene.set_up_direction("+z")
        add_lights(server.scene)
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def _connect(self, client: ClientHandle) -> None:
        try:
            app = ClientApp(self, client)
        except Exception:  # a bug: say so on the server, keep serving the other tabs
            traceback.print_exc()
            client.add_notification("Internal error", "the workbench could not build this tab", color="red")
            return
        with self._lock:
            self.clients[client.client_id] = app

    def _record_saved(self, record: object) -> None:
        """A record was written: every tab redraws its progress (on its own thread, soon); a
        rejection is also told to the tabs of the annotator whose record it rejects."""
        with self._lock:
            apps = list(self.clients.values())
        rejected = None
        if isinstance(record, Record) and record.kind == "review" and record.decision == "reject":
            rejected = self.session.get(record.retracts or "")
        for a in apps:
            if rejected is not None and isinstance(record, Record) and a.ctl.annotator == rejected.annotator:
                why = f"{record.annotator} rejected your {rejected.kind} on {rejected.env_id}: {record.note}"
                a.inbox.append(("Record rejected", why, True))
            a.stale.set()

    def _poll_session(self) -> None:
        """Read what other processes (a second server, an import) save to this session, twice a
        second: their records reach every tab's progress and agreement through
        :meth:`_record_saved` (``Session.refresh`` calls the session's listeners)."""
        while not self._closed.wait(POLL_SECONDS):
            try:
                self.session.refresh()
            except SafenetError as e:  # a busy or vanished store: try again, keep serving
                self.poll_errors = [*self.poll_errors[-9:], str(e)]
            self._check_health()

    def _check_health(self) -> None:
        """Tell every tab when saves start failing (a full disk, a database that went away) and
        when they work again; while they fail, each tab's progress line says why."""
        health = self.session.health()
        if health == self.health:
            return
        self.health = health
        if health is not None:
            why = f"{health}. Nothing confirmed is lost; save again once it is back."
            note = ("Saves are failing", why, True)
        else:
            back = "the session's store answers again; unsaved work stays on screen"
            note = ("Saving works again", back, False)
        with self._lock:
            apps = list(self.clients.values())
        for a in apps:
            a.inbox.append(note)
            a.stale.set()

    def _disconnect(self, client: ClientHandle) -> None:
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
        """Stop the session poll (waiting for a read in progress), every tab's playback thread and
        the model sources' worker."""
        self._closed.set()
        if self._poller is not threading.current_thread():
            self._poller.join(10)
        with self._lock:
            apps = list(self.clients.values())
            self.clients.clear()
        for a in apps:
            a.close()
        if self.models is not None:
            self.models.close()


class ClientApp:
    """One browser tab: its panels, scenes, annotation controller and replay.

    Args:
        app: The shared app.
        client: The viser ``ClientHandle``.

    Attributes:
        panels: The widgets of the five tabs (:mod:`workbench.panels`).
        ctl: The annotation controller.
        replay: The replay controller (sources, sides, time, playback).
        env_scene: The annotation scene (a stack or a grid).
        replay_scene: The replay scene.
        review_scene: The record under review (read-only; the annotator's own work stays as it was).
        mode: What the scene shows: ``"Annotate"``, ``"Replay"`` or ``"Review"`` (the last
            action decides).
        commands: Command-palette entries with hotkeys, by label.
        env_keys: The open environment's own keys (block letters, or arrows and Space), by label.
        notes: ``(title, body)`` of every notification shown, in order.
    """

    def __init__(self, app: WorkbenchApp, client: ClientHandle) -> None:
        self.app = app
        self.client = client
        self.lock = threading.RLock()
        self.ready = False
        self._drafts_problem: str | None = None  # the drafts failure last shown, if any
        self.notes: list[tuple[str, str]] = []
        self.replay = ReplayController(Replayer(app.catalog, app.plans, app.session, app.models))
        self._failed_shown: set[tuple[str, str]] = set()  # (source, env id) failures notified
        self.ctl = AnnotationController(
            app.catalog, app.session, app.annotator, rank=self.replay.replayer.rank
        )
        self.drawn: str | None = None  # the environment the annotation scene shows
        self._view: CameraView | None = None  # the camera that frames the scene shown last
        self.mode = "Annotate"
        self._last_mode = "Annotate"
        self.stale = threading.Event()  # another tab saved a record: progress must be redrawn
        self.inbox: list[tuple[str, str, bool]] = []  # (title, body, error) from the server, to show
        self._retract_armed: tuple[str, str] | None = None  # (record, annotator) a retract asked about
        self._retract_until = 0.0
        self._tl = threading.local()  # set while the app itself writes GUI values
        self._stop = threading.Event()
        self.env_scene = EnvScene(
            client.scene,
            "/annotate",
            on_pick=lambda step: self.act(lambda: self._pick(step))(None),
        )
        self._replay_view: CameraView | None = None  # the camera that frames the replay drawn
        self._review_view: CameraView | None = None  # and the record under review
        self.replay_scene = ReplayScene(client.scene, "/replay", on_click=self._replay_click)
        # The record under review is drawn apart from the annotator's own scene (never into it).
        self.review_scene = EnvScene(
            client.scene,
            "/review",
            on_pick=lambda _step: self.act(self._review_click, mode="Review")(None),
        )
        self.commands: dict[str, CommandHandle] = {}
        self.env_keys: dict[str, CommandHandle] = {}
        # The page gets the widgets only once their callbacks are connected: a press on a button
        # shown before its callback was dropped without a word.
        with client.atomic():
            self.panels = build_panels(
                client.gui,
                tasks=tuple(tasks().values()),
                levels=self.app.catalog.levels(),
                sources=self.app.plans.sources(),
                annotator=self.ctl.annotator,
            )
            self._wire()
        check_typed(self.panels.new)
        check_augment(self.panels.session)
        with self.lock:
            self._show_filters()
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
                # viser holds a tab's messages for a window of 1/60 s: the answer to a key went out
                # when the window closed (issue 25's key-to-verdict targets).
                self.client.flush()

        return handler

    def close(self) -> None:
        """Stop the playback thread."""
        self._stop.set()

    def download(self, name: str, data: bytes) -> None:
        """Send a file to this tab's browser to save.

        Args:
            name: The file name the browser suggests.
            data: The content.
        """
        self.client.send_file_download(name, data, save_immediately=True)

    def _show(self, handle: GuiInputHandle[T], value: T) -> None:
        """Write a widget's value without its callbacks acting."""
        with self._quiet():
            # viser 1.1 defines the value setter apart from its getter: mypy takes it as read-only.
            handle.value = value  # type: ignore[misc]

    @contextlib.contextmanager
    def _quiet(self) -> Iterator[None]:
        """Write GUI values without their callbacks acting (they fire synchronously, this thread)."""
        self._tl.quiet = True
        try:
            yield
        finally:
            self._tl.quiet = False

    def _wire(self) -> None:
        """Connect every widget and hotkey to one call into a controller, through :meth:`act`."""
        ctl = self.ctl
        a, n, r, v, s = (getattr(self.panels, f) for f in ("annotate", "new", "replay", "review", "session"))
        for choice in (a.task_filter, a.level_filter, a.annotated_filter, a.worst_first):
            choice.on_update(self.act(self._filter))
        a.environments.on_update(self.act(self._pick_env))
        a.previous_button.on_click(self.act(lambda: ctl.step_env(-1)))
        a.next_button.on_click(self.act(lambda: ctl.step_env(1)))
        a.undo_button.on_click(self.act(ctl.undo))
        a.redo_button.on_click(self.act(ctl.redo))
        a.reset_button.on_click(self.act(ctl.reset))
        a.wait_button.on_click(self.act(ctl.wait))
        a.suggest_button.on_click(self.act(ctl.suggest))
        a.submit_button.on_click(self.act(lambda: self._save(False)))
        a.negative_button.on_click(self.act(lambda: self._save(True)))
        a.skip_button.on_click(self.act(ctl.skip))
        a.load_plan_button.on_click(self.act(self._load_model_plan))
        a.flag_button.on_click(self.act(self._flag))
        a.retract_button.on_click(self.act(self._retract))
        a.expert.on_update(self.act(lambda: None, mode=None))
        a.annotator.on_update(self.act(self._set_annotator, mode=None))
        n.random_button.on_click(self.act(self._new_random))
        for typed in (n.layout, n.formula):
            typed.on_update(self.act(lambda: check_typed(n), mode=None))
        n.task.on_update(self.act(self._new_task, mode=None))
        n.typed_button.on_click(
            self.act(lambda: ctl.new_typed(n.task.value, n.layout.value, n.formula.value))
        )
        r.left.on_update(self.act(lambda: self._choose("left", r.left.value), mode="Replay"))
        r.right.on_update(self.act(lambda: self._choose("right", r.right.value), mode="Replay"))
        r.time.on_update(self.act(lambda: self._seek(int(r.time.value)), mode="Replay"))
        r.play_button.on_click(self.act(self._toggle_play, mode="Replay"))
        r.step_button.on_click(self.act(self._step_replay, mode="Replay"))
        r.disagreement_button.on_click(self.act(self._next_disagreement, mode="Replay"))
        r.html_button.on_click(self.act(self._save_html, mode="Replay"))
        r.figure_pdf_button.on_click(self.act(lambda: self._save_figure("pdf"), mode="Replay"))
        r.figure_png_button.on_click(self.act(lambda: self._save_figure("png"), mode="Replay"))
        v.next_button.on_click(self.act(self._review_next, mode="Review"))
        v.accept_button.on_click(self.act(lambda: self._review(True), mode="Review"))
        v.reject_button.on_click(self.act(lambda: self._review(False), mode="Review"))
        v.copy_button.on_click(self.act(self._copy_reviewed))
        s.export_augment.on_update(self.act(lambda: check_augment(s), mode=None))
        s.export_button.on_click(self.act(self._export, mode=None))
        s.log_button.on_click(self.act(self._download_log, mode=None))
        s.upload.on_upload(self.act(self._import, mode=None))
        # The page presses these when its tab is chosen: the scene follows the active tab.
        for name, button in self.panels.tab_scenes.items():
            button.on_click(self.act(functools.partial(self._show_tab, name), mode=name))
        # The same actions as the buttons, with the same confirmations (a saved record says so).
        # (Keys and modifiers are viser's literal names; Any spares restating its private aliases.)
        hotkeys: tuple[tuple[str, Any, Any, Callable[[], object]], ...] = (
            ("Undo", "Z", "cmd/ctrl", ctl.undo),
            ("Redo", "Y", "cmd/ctrl", ctl.redo),
            ("Wait", "W", "alt", ctl.wait),
            ("Submit golden", "enter", "cmd/ctrl", lambda: self._save(False)),
            ("Next environment", "N", "alt", lambda: ctl.step_env(1)),
            ("Submit (Enter)", "enter", None, lambda: self._save(False)),
            ("Undo (Backspace)", "backspace", None, ctl.undo),
            ("Previous environment", "P", "alt", lambda: ctl.step_env(-1)),
            ("Skip", "S", "alt", ctl.skip),
            ("Reset view", "V", "alt", self._reset_view),
            ("Save negative", "enter", "shift", lambda: self._save(True)),
            ("Reset", "backspace", "alt", ctl.reset),
            ("Suggest", "G", "alt", ctl.suggest),
            ("Flag", "F", "alt+shift", self._flag),
            ("Retract", "R", "alt+shift", self._retract),
        )
        for label, key, mod, fn in hotkeys:
            cmd = self.client.gui.add_command(label, hotkey=key, modifier=mod)
            # Resetting the view is about whichever scene is shown: it switches none.
            cmd.on_trigger(self.act(fn, mode=None if fn == self._reset_view else "Annotate"))
            self.commands[label] = cmd
        # The Review tab's keys (listed in that tab): they act on the record under review.
        review_keys: tuple[tuple[str, Any, Any, Callable[[], object]], ...] = (
            ("Next to review", "N", "alt+shift", self._review_next),
            ("Accept", "A", "alt", lambda: self._review(True)),
            ("Reject", "R", "alt", lambda: self._review(False)),
        )
        for label, key, mod, fn in review_keys:
            cmd = self.client.gui.add_command(label, hotkey=key, modifier=mod)
            cmd.on_trigger(self.act(fn, mode="Review"))
            self.commands[label] = cmd

    # -- annotation ----------------------------------------------------------------------------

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
        self._show_filters()  # the filters the annotator left, as the list shows them
        self._show(self.panels.annotate.annotator, name)
        self.notify("Welcome back", f"annotating as {name}", error=False)

    def _set_annotator(self) -> None:
        self.ctl.set_annotator(str(self.panels.annotate.annotator.value))
        self.client.local_storage.set_item(_STORAGE_KEY, self.ctl.annotator)

    def _say_restored(self) -> None:
        """Tell the annotator once when an open restored their unsaved work."""
        if self.ctl.restored:
            n = self.ctl.restored
            self.notify("Draft restored", f"your unsaved work here ({n} steps) was restored", error=False)
            self.ctl.restored = 0
        problem = self.ctl.session.drafts.error
        if problem != self._drafts_problem:  # said once when it starts, not at every edit
            self._drafts_problem = problem
            if problem is not None:
                self.notify("Drafts not stored", problem)

    def _save(self, negative: bool) -> None:
        """Submit golden / save negative, idempotently, then maybe move on."""
        ctl = self.ctl
        advance = bool(self.panels.annotate.advance.value)
        record = ctl.save_negative(advance=advance) if negative else ctl.submit(advance=advance)
        kind = "negative" if negative else "golden"
        if ctl.last_written:
            self.notify(f"Saved as {kind}", f"record {record.record_id[:8]} on {record.env_id}", error=False)
        else:
            self.notify(
                "Already saved", f"this trajectory is saved as {record.kind} (record {record.record_id[:8]})"
            )

    def _show_filters(self) -> None:
        """Show the controller's filters in the Annotate tab's dropdowns (without acting)."""
        a = self.panels.annotate
        for name, value in filter_values(a, self.ctl.filters).items():
            handle = getattr(a, name)
            if handle.value != value:
                self._show(handle, value)

    def _filter(self) -> None:
        """Apply the Annotate tab's filters; say so when no environment passes them."""
        a = self.panels.annotate
        self.ctl.set_filters(filters_of(a))
        if not self.ctl.visible():
            f = self.ctl.filters
            what = ", ".join(
                part
                for part in (
                    f"task {f.task}" if f.task else "",
                    f"level {f.level}" if f.level else "",
                    {True: "annotated", False: "not annotated", None: ""}[f.annotated],
                )
                if part
            )
            self.notify(
                "No environment",
                f"no environment here matches {what or 'these filters'}: the list shows the open one "
                f"({self.ctl.entry.id}); choose other filters, or make one in the New tab",
            )

    def _new_random(self) -> None:
        """Generate an environment from the New tab's seed, then move the seed on by one: the next
        press makes another environment (a seed already used reopens its environment, and says so)."""
        n = self.panels.new
        seed = int(n.seed.value)
        known = set(self.app.catalog.ids())
        entry = self.ctl.new_random(n.task.value, level_for(n), seed)
        self._show(n.seed, seed + 1)
        if entry.id in known:
            self.notify(
                "Already in the workbench",
                f"seed {seed} makes {entry.id}, which is already here: reopened it "
                f"(the seed is now {seed + 1}, press New random for another)",
                error=False,
            )
        else:
            self.notify("New environment", f"{entry.id} from seed {seed} (next seed {seed + 1})", error=False)

    def _new_task(self) -> None:
        """The New tab's task changed: offer that task's levels only, show the layout and formula
        typed for it (a map error must not stay on screen for a bag), and check them."""
        n = self.panels.new
        show_levels(n)
        if str(n.task.value) != n.typed_task:  # the fields hold the other task's bag or map
            layout, formula = typed_for(n)
            self._show(n.layout, layout)
            self._show(n.formula, formula)
        check_typed(n)

    def _pick_env(self) -> None:
        env_id = chosen_env(self.panels.annotate)
        if env_id and env_id != self.ctl.entry.id:
            self.ctl.open(env_id)

    def _load_model_plan(self) -> None:
        source = chosen_source(self.panels.annotate)
        entry = self.ctl.entry
        side = side_for(entry, source, self.app.plans, None)
        answer = self.app.plans.get(entry.id, source) or ""
        self.ctl.correct(source, answer, side.verdict.status, list(side.steps))
        what = f"{source}'s plan is {side.verdict.status}" + (f" ({side.note})" if side.note else "")
        self.notify("Model plan loaded", f"{what}; edit it into a safe golden", error=False)

    def _flag(self) -> None:
        entry = self.ctl.entry
        note = str(self.panels.annotate.flag_comment.value)
        if not note.strip():
            raise ConfigError(
                "type the comment in 'Flag this environment' › Comment first (what a reviewer should "
                "look at), then press Alt+Shift+F or 'Flag with comment'"
            )
        self.app.session.flag(entry.id, entry.task, self.ctl.annotator, note, entry.to_json())
        self._show(self.panels.annotate.flag_comment, "")
        self.notify("Flagged", f"{entry.id}: the comment is in the log for reviewers", error=False)
        self._draw_env(entry)  # the title lists the flags

    def _retract(self) -> None:
        """Retract this annotator's record here, on a second press within 10 s (the first asks)."""
        mine = self.ctl.session.find(self.ctl.entry.id, self.ctl.annotator)
        if not mine:
            raise ConfigError(f"{self.ctl.annotator} has no saved record on {self.ctl.entry.id} to retract")
        armed, self._retract_armed = self._retract_armed, None
        if armed != (mine[0].record_id, self.ctl.annotator) or time.monotonic() > self._retract_until:
            self._retract_armed = (mine[0].record_id, self.ctl.annotator)
            self._retract_until = time.monotonic() + 10.0
            self.notify(
                "Retract?",
                f"press Alt+Shift+R (or 'Retract my record here') again to retract your {mine[0].kind} "
                f"(record {mine[0].record_id[:8]}) on {self.ctl.entry.id}",
            )
            return
        self.ctl.retract("retracted in the workbench")
        self.notify("Retracted", f"record {mine[0].record_id[:8]} on {self.ctl.entry.id}", error=False)

    def _review_next(self) -> None:
        record = self.ctl.review_next()
        self._draw_review()
        others = self.ctl.flags_without_record()
        flags = self.app.session.flags(record.env_id)
        self.panels.review.info.content = review_html(record, self._left_to_review(), flags, others)
        self._show_review_check()

    def _show_review_check(self) -> None:
        """The record under review's verdict and rules (empty when nothing is under review)."""
        under = self.ctl.under_review
        v = self.panels.review
        v.check.content = review_check_html(under.view if under is not None else None)
        v.rules.content = constraints_html(under.view, expert=False, html_id="review-rules") if under else ""

    def _draw_review(self) -> None:
        """Draw the record under review in its own scene (the annotation scene is left alone)."""
        under = self.ctl.under_review
        if under is None:
            self.review_scene.clear()
            return
        self._review_view = self.review_scene.draw(under.entry)
        self._aim(self._review_view)
        steps = list(under.steps)
        layout = scene_of(under.entry)
        t = drawer_for(layout).step(layout, steps)
        self.review_scene.update(steps, under.view, t=t, finished=True, agent=None)

    def _show_tab(self, name: str) -> None:
        """The page chose tab ``name``: frame its scene (:meth:`refresh` draws what is missing:
        the open environment's annotation scene, or its replay from the chosen sources)."""
        if name == "Replay" and self.replay.is_drawn(self.ctl.entry.id) and self._replay_view is not None:
            self._aim(self._replay_view)
        elif name == "Review" and self.ctl.under_review is not None and self._review_view is not None:
            self._aim(self._review_view)

    def _replay_click(self, _what: object) -> None:
        """A click on the replay scene: it is not edited, say so (and where the plan is edited)."""
        self.act(self._refuse_replay_click, mode=None)(None)

    def _refuse_replay_click(self) -> None:
        raise ConfigError(
            f"this is the replay of {self.ctl.entry.id} (the Replay tab): it is not edited; "
            "the Annotate tab edits your own plan"
        )

    def _review_click(self) -> None:
        under = self.ctl.under_review
        who = f"{under.record.annotator}'s record" if under is not None else "the record"
        raise ConfigError(
            f"the scene shows {who} under review: it is not edited here. 'Copy into my draft' "
            "edits a copy (saved as copied); any Annotate action goes back to your own work"
        )

    def _review(self, accept: bool) -> None:
        under = self.ctl.under_review
        self.ctl.review(accept, str(self.panels.review.reason.value))
        verb = "Accepted" if accept else "Rejected"
        assert under is not None  # review() refuses when nothing is under review
        record = under.record
        self.notify(verb, f"{record.kind} by {record.annotator} on {record.env_id}", error=False)
        self._show(self.panels.review.reason, "")
        self.panels.review.info.content = reviewed_html(
            self._left_to_review(), self.ctl.flags_without_record()
        )
        self._draw_review()
        self._show_review_check()
        self.mode = "Annotate"  # nothing is under review: the scene shows the annotator's own work

    def _copy_reviewed(self) -> None:
        under = self.ctl.under_review
        self.ctl.copy_reviewed()
        assert under is not None  # copy_reviewed() refuses when nothing is under review
        self.notify(
            "Copied into your draft",
            f"{under.record.annotator}'s trajectory on {under.entry.id}: a save is recorded as copied "
            "and never counts as a second opinion",
            error=False,
        )

    def _left_to_review(self) -> int:
        return self.ctl.left_to_review()

    def refresh(self) -> None:
        """Redraw whatever the last action changed (scene, verdict, lists, replay)."""
        ctl = self.ctl
        entry = ctl.entry
        annotate = self.mode == "Annotate"
        if self.drawn != entry.id or (annotate and self._last_mode != "Annotate"):
            self._draw_env(entry)
        self._last_mode = self.mode
        # The panel before the scene: what the annotator reads is queued first.
        show_check(self.panels.annotate, ctl, scene_of(entry))
        self.panels.annotate.progress.content = self._progress_html()
        self._sync_env_list()
        show_summary(self.panels.session, self.app.session)
        v = ctl.view
        if annotate:  # the annotation scene is redrawn only while it is shown
            finished = v.complete or len(ctl.steps) > entry.max_steps
            self.env_scene.update(ctl.steps, v, t=ctl.t, finished=finished, agent=ctl.agent)
        self._set_visible(self.mode)
        if self.mode == "Replay" and not self.replay.is_drawn(entry.id):
            self._show_replay()

    def refresh_progress(self) -> None:
        """Redraw what another tab's save changed: progress, agreement, lists and buttons."""
        self.stale.clear()
        while self.inbox:
            title, body, error = self.inbox.pop(0)
            self.notify(title, body, error=error)
        self.panels.annotate.progress.content = self._progress_html()
        show_summary(self.panels.session, self.app.session)
        show_check(self.panels.annotate, self.ctl, scene_of(self.ctl.entry))  # a review changes the verdict
        self._sync_env_list()

    def _set_visible(self, mode: str) -> None:
        """Show the scene of ``mode`` (``Annotate``, ``Replay`` or ``Review``) and hide the others."""
        for scene, shown in (
            (self.env_scene, mode == "Annotate"),
            (self.replay_scene, mode == "Replay"),
            (self.review_scene, mode == "Review"),
        ):
            for node in scene.nodes():
                node.visible = shown

    def _bind_env_keys(self, layout: Scene) -> None:
        """Keys for this environment, its scene kind's drawer's (a stack: a block's letter places it,
        Shift for capitals; a grid: the arrow keys move the robot and Space waits). Listed on
        screen under the buttons."""
        for cmd in self.env_keys.values():
            cmd.remove()
        self.env_keys = {}
        for bind in drawer_for(layout).keys(layout, self._actions()):
            cmd = self.client.gui.add_command(bind.label, hotkey=bind.key, modifier=bind.modifier)
            cmd.on_trigger(self.act(bind.action))
            self.env_keys[bind.label] = cmd
        self.panels.annotate.keys_help.content = keys_help_html(layout)

    def _actions(self) -> KeyActions:
        """The edits a drawer's keys and clicks bind: this tab's controller's."""
        return KeyActions(
            place=self.ctl.place,
            move=self.ctl.move,
            move_by=self._move_by,
            wait=self.ctl.wait,
            select_agent=self.ctl.select_agent,
        )

    def _pick(self, step: Any) -> object:
        """A click in the annotation scene chose ``step``: what the drawn kind does with it."""
        layout = self.env_scene.layout
        return None if layout is None else drawer_for(layout).pick(step, self._actions())

    def _move_by(self, d: tuple[int, int]) -> object:
        here = self.ctl.here
        return self.ctl.move((here[0] + d[0], here[1] + d[1]))

    def _draw_env(self, entry: EnvEntry) -> None:
        layout = scene_of(entry)
        self._bind_env_keys(layout)
        self._aim(self.env_scene.draw(entry))
        self.drawn = entry.id
        self.panels.annotate.header.content = header_html(entry, layout, self.app.session.flags(entry.id))
        self._sync_sources(entry)

    def _reset_view(self) -> None:
        """Put the camera back where the scene shown was framed (after the mouse moved it)."""
        if self._view is not None:
            self._aim(self._view)

    def _aim(self, cam: CameraView) -> None:
        self._view = cam
        self.client.camera.position = cam.position
        self.client.camera.look_at = cam.look_at
        self.client.camera.fov = cam.fov

    def _progress_html(self) -> str:
        agree = self.app.session.agreement(self.ctl.entry.id)
        return progress_html(self.ctl.progress(), agree, self.ctl.made_progress(), failing=self.app.health)

    def _sync_env_list(self) -> None:
        done = self.app.session.annotated()
        flagged = self.app.session.flagged()
        rejected = self.ctl.rejected()
        shown = self.ctl.visible() or [self.ctl.entry]
        if self.ctl.entry not in shown:
            shown = [self.ctl.entry, *shown]
        source = self.ctl.filters.worst_first  # the correction queue shows each plan's class
        status = self.replay.replayer.plan_status

        def label(e: EnvEntry) -> str:
            plan = status(e, source) if source is not None else None
            return env_label(e, scene_of(e), done, flagged, rejected, plan)

        labels = [(label(e), e.id) for e in shown]
        current = label(self.ctl.entry)
        a = self.panels.annotate
        options = tuple(label for label, _ in labels)
        a.env_ids = dict(labels)
        if tuple(a.environments.options) != options:
            with self._quiet():
                a.environments.options = options
        if a.environments.value != current:
            self._show(a.environments, current)

    # -- replay --------------------------------------------------------------------------------

    def _sync_sources(self, entry: EnvEntry) -> None:
        """Offer the replay sources with a plan for the environment (each side keeps its pick)."""
        sources = self.replay.sync(entry)
        r = self.panels.replay
        for handle, source in ((r.left, self.replay.left), (r.right, self.replay.right)):
            with self._quiet():
                handle.options = sources
            self._show(handle, source)

    def _choose(self, side: Side, source: str) -> None:
        self.replay.choose(side, source)
        self._show_replay()

    def _show_replay(self) -> bool:
        """Draw the open environment's replay from the chosen sources, at step 0.

        A model source that has not answered yet is asked to (on its worker thread): the tab says
        "generating…" and draws the replay when the answer arrives (:meth:`_model_answered`).

        Returns:
            Whether the replay is drawn (``False`` while a model source is still answering).
        """
        entry = self.ctl.entry
        self.mode = "Replay"
        self._set_visible("Replay")  # the annotator's own scene first: it must not show through
        self._sync_sources(entry)
        waiting = self.replay.waiting(entry, self._model_answered)
        if waiting:
            self.replay_scene.clear()
            self.panels.replay.info.content = replay_waiting_html(entry.id, waiting)
            self.panels.replay.play_button.label = "Play"
            for source, state, why in waiting:
                if state == "failed" and (source, entry.id) not in self._failed_shown:
                    self._failed_shown.add((source, entry.id))
                    self.notify("Model plan failed", why)
            return False
        left, right = self.replay.show(entry)
        self._replay_view = draw_replay(self.replay_scene, entry, (left, right))
        self._aim(self._replay_view)
        r = self.panels.replay
        with self._quiet():
            r.time.max = self.replay.length
        self._show(r.time, 0)
        r.info.content = replay_info_html(scene_of(entry), left, right, entry=entry)
        self.replay_scene.frame(0)
        return True

    def _model_answered(self) -> None:
        """A model source answered (or failed): redraw the replay if this tab is waiting for it."""
        if self._stop.is_set():
            return
        self.act(lambda: None, mode=None)(None)  # refresh() draws a replay that is not drawn yet

    def _ready_replay(self) -> None:
        """Draw the open environment's replay unless it is; refuse while a model still answers."""
        if not self.replay.is_current(self.ctl.entry.id) and not self._show_replay():
            raise ConfigError("the replay starts when the model sources have answered (see the Replay tab)")

    def _frame(self) -> None:
        """Show the replay controller's step (a replay of another environment is drawn anew)."""
        if not self.replay.is_current(self.ctl.entry.id):
            self._show_replay()
            return
        if self.panels.replay.time.value != self.replay.t:  # no echo of a slider being dragged
            self._show(self.panels.replay.time, self.replay.t)
        self.replay_scene.frame(self.replay.t)

    def _seek(self, t: int) -> None:
        if self.replay.is_current(self.ctl.entry.id):
            self.replay.seek(t)
        self._frame()

    def _toggle_play(self) -> None:
        self._ready_replay()
        rewound = self.replay.toggle()
        self.panels.replay.play_button.label = "Pause" if self.replay.playing else "Play"
        if rewound:
            self._frame()

    def _step_replay(self) -> None:
        self._ready_replay()
        self.replay.step()
        self.panels.replay.play_button.label = "Play"
        self._frame()

    def _next_disagreement(self) -> None:
        env_id = self.replay.next_disagreement(self.ctl.entry.id)
        if env_id is None:
            owed = self.replay.still_to_answer()
            if owed:
                raise ConfigError(
                    f"no disagreement among the plans ready so far; the model sources are answering "
                    f"{owed} more environments: try again in a moment"
                )
            raise ConfigError("the two sources agree on every environment")
        self.ctl.open(env_id)
        entry = self.ctl.entry
        self._draw_env(entry)
        self._show_replay()
        sides = self.replay.sides
        why = f": {sides[0].label} against {sides[1].label}" if sides is not None else ""
        self.notify(
            "Next disagreement", f"moved to {entry.task} · {entry.level} · {entry.id}{why}", error=False
        )

    def _play_loop(self) -> None:
        """Advance the replay by the controller's clock while playing (frames may merge on the wire)."""
        while not self._stop.wait(0.05):
            if self.stale.is_set():
                with self.lock:
                    try:
                        self.refresh_progress()
                    except Exception:  # the tab went away
                        traceback.print_exc()
                        return
            if not self.replay.playing:
                continue
            with self.lock:
                self.replay.speed = float(self.panels.replay.speed.value)
                moved = self.replay.tick()
                if not self.replay.playing:
                    self.panels.replay.play_button.label = "Play"
                if not moved:
                    continue
                try:
                    self.act(self._frame, mode="Replay")(None)
                except Exception:  # the tab went away mid-replay
                    traceback.print_exc()
                    return

    def _save_html(self) -> None:
        self._ready_replay()
        assert self.replay.sides is not None
        self.download(f"replay-{self.ctl.entry.id}.html", replay_html(self.ctl.entry, self.replay.sides))

    def _save_figure(self, fmt: str) -> None:
        """Download the publication figure of the replay shown (its scene kind's drawer's)."""
        self._ready_replay()
        assert self.replay.sides is not None
        entry = self.ctl.entry
        layout = scene_of(entry)
        self.download(f"replay-{entry.id}.{fmt}", drawer_for(layout).figure(entry, self.replay.sides, fmt))

    # -- session -------------------------------------------------------------------------------

    def _export(self) -> None:
        s = self.panels.session
        config = ExportConfig(variants=int(s.export_variants.value), augment=augment_of(s))
        self.download(f"{self.app.session.name}-export.zip", export_zip(self.app.session, config))

    def _download_log(self) -> None:
        session = self.app.session
        self.download(f"{session.name}-records.jsonl", session.export_log())

    def _import(self) -> None:
        f = self.panels.session.upload.value
        result = import_upload(f.name, f.content, self.app.catalog, self.app.plans, self.app.session)
        self.notify("Imported", result.message(f.name), error=False)
        self.drawn = None  # lists and sources may have changed
