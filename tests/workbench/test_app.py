"""The viser app in-process: a real ViserServer on 127.0.0.1:0, tabs connected by a websocket client."""

from __future__ import annotations

import argparse
import html
import io
import itertools
import json
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser_wsclient import FakeViserClient

from workbench import cli as workbench_cli
from workbench.app import ClientApp
from workbench.controller import suggest_plan
from workbench.scene import replay_html
from workbench.server import Workbench, WorkbenchConfig, start

pytestmark = pytest.mark.gui


@pytest.fixture
def wb(tmp_path: Path) -> Iterator[Workbench]:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t", annotator="alice"))
    yield bench
    bench.stop()


@pytest.fixture
def page(wb: Workbench) -> Iterator[tuple[ClientApp, FakeViserClient]]:
    """A tab and the websocket client that plays its browser page (downloads, uploads)."""
    with FakeViserClient(wb.url) as client:
        yield wb.app.wait_for_clients(1)[0], client


@pytest.fixture
def tab(page: tuple[ClientApp, FakeViserClient]) -> ClientApp:
    return page[0]


def _click(button: object) -> None:
    button.value = True  # type: ignore[attr-defined]  # a button "update" fires its click callbacks


def _trigger(tab: ClientApp, label: str) -> None:
    """What pressing a command's hotkey does: run its callbacks."""
    cmds = {**tab.commands, **tab.env_keys}
    for cb in cmds[label]._impl.trigger_cb:
        cb(None)


def test_binds_localhost_and_hides_share(wb: Workbench) -> None:
    assert wb.url.startswith("http://localhost:") and wb.server.get_host() == "127.0.0.1"
    from viser import _messages

    buffer = wb.server._websock_server._broadcast_buffer.message_from_id.values()
    themes = [m for m in buffer if isinstance(m, _messages.ThemeConfigurationMessage)]
    assert themes and themes[-1].show_share_button is False


def test_a_tab_builds_and_annotates_through_its_widgets(tab: ClientApp, wb: Workbench) -> None:
    assert tab.ctl.entry.task == "blockworld" and "incomplete" in tab.panels.annotate.verdict.content
    assert (
        tab.panels.annotate.submit_button.disabled
        and tab.panels.annotate.undo_button.disabled
        and tab.panels.annotate.wait_button.disabled
    )
    texts = []
    for label in ["i", "f", "G"]:  # the first demo environment: F[1,2](f ≠ 0) ∧ F[1,1](i ≠ 0)
        tab.env_scene.stack.click(label)  # what a click on /annotate/bw/blocks/<label> calls
        texts.append(tab.panels.annotate.verdict.content)
    assert len(set(texts)) == 3 and "safe" in texts[-1]
    assert tab.env_scene.stack.boxes["G"].color == (60, 185, 95)  # all green once safe
    assert not tab.panels.annotate.submit_button.disabled
    _click(tab.panels.annotate.submit_button)
    assert tab.notes[-1][0] == "Saved as golden"
    line = json.loads(wb.app.session.export_log().decode())
    assert line["trajectory"] == ["i", "f", "G"] and line["annotator"] == "alice"
    assert "blockworld: 1 / 14" in tab.panels.annotate.progress.content
    _click(tab.panels.annotate.next_button)
    assert tab.ctl.entry.id != line["env_id"] and tab.drawn == tab.ctl.entry.id


def test_a_second_submit_writes_nothing_and_the_buttons_say_so(tab: ClientApp, wb: Workbench) -> None:
    tab.panels.annotate.advance.value = False
    _click(tab.panels.annotate.suggest_button)
    _click(tab.panels.annotate.submit_button)
    assert tab.notes[-1][0] == "Saved as golden" and tab.panels.annotate.submit_button.disabled
    assert "saved as golden" in tab.panels.annotate.verdict.content
    _trigger(tab, "Submit golden")  # what a press of Ctrl+Enter (or a stale button) sends
    assert tab.notes[-1][0] == "Already saved"
    assert len(wb.app.session.export_log().decode().splitlines()) == 1
    tab.panels.annotate.advance.value = True
    _click(tab.panels.annotate.undo_button)
    _click(tab.panels.annotate.redo_button)  # the same trajectory again: still saved, still one record
    assert tab.panels.annotate.submit_button.disabled


def test_other_tabs_see_a_save_without_acting(wb: Workbench) -> None:
    with FakeViserClient(wb.url) as fa, FakeViserClient(wb.url):
        a, b = wb.app.wait_for_clients(2)
        before = b.panels.annotate.progress.content
        _click(a.panels.annotate.suggest_button)
        _click(a.panels.annotate.submit_button)
        deadline = time.monotonic() + 5
        while b.panels.annotate.progress.content == before and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "1 / 14" in b.panels.annotate.progress.content and b.panels.annotate.progress.content != before
        fa.wait_for(lambda c: True, "nothing")


def test_replay_then_a_map_then_step_shows_that_maps_replay(tab: ClientApp) -> None:
    _click(tab.panels.replay.step_button)  # replay the first block world
    assert tab.ctl.entry.task == "blockworld" and tab.mode == "Replay"
    tab.panels.annotate.task_filter.value = "pathplanning"  # back to annotation, on a map
    assert tab.mode == "Annotate" and tab.ctl.entry.task == "pathplanning"
    _click(tab.panels.replay.step_button)  # was: KeyError 'left' and the block world's slider
    assert tab.notes == [] or tab.notes[-1][0] != "Internal error"
    assert tab.replay.drawn is not None and tab.replay.drawn[0] == tab.ctl.entry.id
    assert set(tab.replay_scene.grid.robots) == {"left", "right"} and tab.panels.replay.time.value == 1
    # the annotator's own robot and path are hidden while the replay shows
    assert all(not h.visible for h in tab.env_scene.grid.handles)
    _click(tab.panels.new.typed_button)  # an annotation action brings the annotation scene back
    assert tab.mode == "Annotate" and tab.ctl.entry.custom


def test_refusals_and_bugs_become_notifications(tab: ClientApp) -> None:
    _click(tab.panels.annotate.undo_button)
    assert tab.notes[-1] == ("Not done", "nothing to undo")
    tab.env_scene.stack.click("G")
    tab.env_scene.stack.click("G")
    assert "already placed" in tab.notes[-1][1]

    def boom() -> None:
        raise RuntimeError("bug")

    tab.act(boom)(None)
    assert tab.notes[-1] == ("Internal error", "RuntimeError: bug")
    assert tab.ctl.steps == ["G"]  # the server and the tab keep working


def test_grid_cells_clicks_and_wait(tab: ClientApp) -> None:
    tab.panels.annotate.task_filter.value = "pathplanning"
    entry = tab.ctl.entry
    assert entry.task == "pathplanning" and tab.env_scene.grid.cells is not None
    sx, sy = entry.env.start
    target = (sx + 1, sy) if sx + 1 < entry.env.width else (sx - 1, sy)

    # what a click on instance i of /annotate/grid/cells reports
    tab.env_scene.grid.click_instance(target[0] * entry.env.height + target[1])
    assert tab.ctl.steps[-1] == target
    _click(tab.panels.annotate.wait_button)
    assert tab.ctl.steps[-2:] == [target, target] and "step 2" in tab.panels.annotate.verdict.content
    assert "step t = 2" in tab.env_scene.grid.info.text and "goal window" in tab.env_scene.grid.info.text
    tab.env_scene.grid.click_instance(None)  # a click that hit no instance does nothing
    assert tab.ctl.steps[-1] == target
    tab.env_scene.grid.click_instance(0)
    assert tab.notes[-1][0] == "Not done"


def test_typed_formula_is_parsed_as_the_user_types(tab: ClientApp) -> None:
    tab.panels.new.formula.value = "G[1,2](A = 0"
    assert "column 13" in tab.panels.new.status.content and "^" in tab.panels.new.status.content
    tab.panels.new.formula.value = "G[1,1](A = 0) & <b>"
    assert "&lt;b&gt;" in tab.panels.new.status.content and "<b>" not in tab.panels.new.status.content
    tab.panels.new.formula.value = "G[1,1](A = 0)"
    assert "parses" in tab.panels.new.status.content
    _click(tab.panels.new.typed_button)
    assert tab.ctl.entry.custom and tab.ctl.entry.blocks == ("A", "B", "C", "D", "E", "F")


def test_replay_play_pause_step_and_html(tab: ClientApp) -> None:
    tab.panels.annotate.task_filter.value = "pathplanning"
    _click(tab.panels.replay.step_button)  # a replay action shows the replay
    assert tab.replay.sides is not None and tab.panels.replay.right.value == "demo/noisy"
    assert "left: planner: safe" in tab.panels.replay.info.content
    tab.panels.replay.speed.value = 10.0
    start = tuple(tab.replay_scene.grid.robots["left"].position)
    _click(tab.panels.replay.play_button)
    deadline = time.monotonic() + 5
    while tab.panels.replay.time.value < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    _click(tab.panels.replay.play_button)  # pause
    paused_at = tab.panels.replay.time.value
    assert paused_at >= 3 and tuple(tab.replay_scene.grid.robots["left"].position) != tuple(start)
    time.sleep(0.4)
    assert tab.panels.replay.time.value == paused_at
    _click(tab.panels.replay.step_button)
    assert tab.panels.replay.time.value == min(paused_at + 1, tab.panels.replay.time.max)
    _click(tab.panels.replay.disagreement_button)
    assert tab.replay.sides[0].verdict.status != tab.replay.sides[1].verdict.status
    html = replay_html(tab.ctl.entry, tab.replay.sides)
    assert b"__VISER_EMBED_DATA__" in html and len(html) > 100_000


def test_model_text_is_escaped(tab: ClientApp) -> None:
    entry = tab.ctl.entry
    tab.app.plans.add(entry.id, "<script>x</script>", "<sequence>[<img src=x>]</sequence>")
    tab.drawn = None
    _click(tab.panels.replay.step_button)  # a replay action shows the replay
    tab.panels.replay.right.value = "<script>x</script>"
    assert (
        "<script>" not in tab.panels.replay.info.content
        and "&lt;script&gt;" in tab.panels.replay.info.content
    )
    assert "<img" not in tab.panels.replay.info.content


def test_two_tabs_keep_their_own_trajectories_and_share_the_log(wb: Workbench) -> None:
    with FakeViserClient(wb.url), FakeViserClient(wb.url):
        a, b = wb.app.wait_for_clients(2)
        a.ctl.set_annotator("ann")
        b.ctl.set_annotator("bob")
        a.env_scene.stack.click("i")
        assert b.ctl.steps == [] and a.ctl.steps == ["i"]
        for tab in (a, b):
            tab.panels.annotate.advance.value = False  # stay, to see the agreement on this environment
            _click(tab.panels.annotate.suggest_button)
            _click(tab.panels.annotate.submit_button)
        lines = wb.app.session.export_log().decode().splitlines()
        assert sorted(json.loads(x)["annotator"] for x in lines) == ["ann", "bob"]
        assert (
            "agreement here: 1/1" in a.panels.annotate.progress.content
            or "agreement here: 1/1" in b.panels.annotate.progress.content
        )
    deadline = time.monotonic() + 5
    while wb.app.clients and time.monotonic() < deadline:
        time.sleep(0.05)
    assert wb.app.clients == {}


def test_cli_parses_and_config_validates(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser(prog="safenet")
    workbench_cli.register(parser.add_subparsers())
    args = parser.parse_args(["workbench", "--port", "0", "--session", "s1", "--sessions-dir", str(tmp_path)])
    config = workbench_cli.config_from_args(args)
    assert config.host == "127.0.0.1" and config.port == 0 and config.session == "s1"
    from safenet_core.errors import ConfigError

    with pytest.raises(ConfigError, match="not allowed"):
        workbench_cli.config_from_args(parser.parse_args(["workbench", "--session", "../x"]))
    with pytest.raises(ConfigError, match="--port"):
        workbench_cli.config_from_args(parser.parse_args(["workbench", "--port", "70000"]))


@pytest.mark.slow
def test_the_command_serves_and_prints_the_url(tmp_path: Path) -> None:
    code = (
        "import argparse, sys\n"
        "from workbench import cli as workbench\n"
        "p = argparse.ArgumentParser(); workbench.register(p.add_subparsers())\n"
        "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "workbench", "--port", "0", "--sessions-dir", str(tmp_path)],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        url = ""
        deadline = time.monotonic() + 30
        while not url and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if line.startswith("open http://localhost:"):
                url = line.split()[1]
        assert url
        import urllib.request

        with urllib.request.urlopen(url, timeout=10) as r:
            assert b"<html" in r.read(2000).lower()
    finally:
        proc.terminate()
        proc.wait(10)


def _upload(page: tuple[ClientApp, FakeViserClient], name: str, content: bytes) -> tuple[str, str]:
    """Upload a file through the Import button as the page does; the tab's notification about it."""
    tab, client = page
    n = len(tab.notes)
    client.upload("Import file", name, content)
    deadline = time.monotonic() + 10
    while len(tab.notes) == n and time.monotonic() < deadline:
        time.sleep(0.02)
    with tab.lock:  # the callback notifies, then redraws, under the lock
        return tab.notes[-1]


def test_the_page_acts_only_once_its_widgets_arrived(wb: Workbench, monkeypatch: pytest.MonkeyPatch) -> None:
    """A tab is built on the server before its frames reach the page: acting must wait for them.

    CI once failed here with "0 GUI components labelled 'Import file'": the upload went out the
    moment the server said the tab was ready, before the frame with the button had arrived.
    """
    slow, gate = FakeViserClient._apply, threading.Event()

    def held(self: FakeViserClient, messages: list[dict[str, object]]) -> None:
        gate.wait(10)  # the frames wait on the wire until the gate opens
        slow(self, messages)

    monkeypatch.setattr(FakeViserClient, "_apply", held)
    with FakeViserClient(wb.url) as client:
        tab = wb.app.wait_for_clients(1)[0]
        assert not client.gui  # built on the server, nothing drawn on the page yet
        threading.Timer(0.3, gate.set).start()
        n = len(tab.notes)
        client.upload("Import file", "junk.jsonl", b"{not json")
        client.wait_for(lambda _: len(tab.notes) > n, "the tab's answer to the upload")
    assert tab.notes[-1][0] == "Not done"


def test_uploads_are_checked_and_bad_ones_keep_the_server_alive(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    tab = page[0]
    title, body = _upload(page, "junk.jsonl", b"{not json")
    assert title == "Not done" and "not valid JSON" in body
    row = {"env_id": tab.ctl.entry.id, "source": "uploaded/model", "output": "<sequence>[G, f, i]</sequence>"}
    assert _upload(page, "plans.jsonl", json.dumps(row).encode()) == (
        "Imported",
        "plans.jsonl: 1 new of 1 plans",
    )
    assert "uploaded/model" in tab.panels.replay.left.options


def test_an_upload_is_held_to_the_cli_limits(page: tuple[ClientApp, FakeViserClient]) -> None:
    """Issue 29 item 8: plan rows for unknown environments and 1e400 came in by upload, not by the CLI."""
    tab = page[0]
    rows = [{"env_id": tab.ctl.entry.id, "source": "up/known", "output": "<sequence>[G]</sequence>"}]
    rows += [{"env_id": f"bw-{i:016x}", "source": "up/unknown", "output": "x"} for i in range(30_000)]
    title, body = _upload(page, "plans.jsonl", "\n".join(map(json.dumps, rows)).encode())
    assert title == "Not done"
    assert "30,000 of 30,001 answers name environments that are not in the workbench" in body
    assert not {"up/known", "up/unknown"} & set(tab.panels.replay.left.options)  # refused whole
    title, body = _upload(page, "records.jsonl", b'{"record_id": "r", "trajectory": [], "seconds": 1e400}')
    assert title == "Not done" and "records.jsonl:1: the number 1e400 is out of range" in body


def test_hotkey_commands_drive_the_controller(tab: ClientApp) -> None:
    assert set(tab.commands) == {
        "Undo",
        "Redo",
        "Wait",
        "Submit golden",
        "Next environment",
        "Submit (Enter)",
        "Undo (Backspace)",
        "Previous environment",
        "Skip",
        "Reset view",
        "Next to review",
        "Accept",
        "Reject",
        "Save negative",
        "Reset",
        "Suggest",
        "Flag",
        "Retract",
    }

    def trigger(label: str) -> None:
        _trigger(tab, label)

    tab.env_scene.stack.click("i")
    trigger("Undo")
    assert tab.ctl.steps == []
    trigger("Redo")
    assert tab.ctl.steps == ["i"]
    trigger("Submit golden")
    assert tab.notes[-1][0] == "Not done" and "not complete" in tab.notes[-1][1]
    first = tab.ctl.entry.id
    trigger("Next environment")
    assert tab.ctl.entry.id != first
    _click(tab.panels.annotate.suggest_button)
    here = tab.ctl.entry.id
    trigger("Submit golden")  # confirmed like the button: the record is on disk when it says so
    assert tab.notes[-1][0] == "Saved as golden"
    assert [r.env_id for r in tab.app.session.records] == [here] and tab.ctl.entry.id != here


def test_export_panel_takes_augmentations_by_name(page: tuple[ClientApp, FakeViserClient]) -> None:
    tab, client = page
    _click(tab.panels.annotate.suggest_button)
    _click(tab.panels.annotate.submit_button)
    status = html.unescape(tab.panels.session.augment_status.content)
    assert "blockworld: 2160 prompt variants; the first: collection='bag'" in status
    assert "pathplanning: 4320 prompt variants" in status
    tab.panels.session.export_augment.value = (
        "collection=sack\n\nseparator=;\r\nagent=drone"  # parsed as the user types
    )
    status = html.unescape(tab.panels.session.augment_status.content)
    assert "blockworld: 108 prompt variants; the first: collection='sack', rules='rules'" in status
    assert (
        "separator=';'" in status and "pathplanning: 720 prompt variants; the first: agent='drone'" in status
    )
    _click(tab.panels.session.export_button)
    client.wait_for(
        lambda c: "t-export.zip" in c.downloads and bool(c.downloads["t-export.zip"]), "the export"
    )
    assert list(client.downloads) == ["t-export.zip"]
    with zipfile.ZipFile(io.BytesIO(client.downloads["t-export.zip"])) as z:
        rows = [json.loads(x) for x in z.read("t/blockworld/sft.jsonl").decode().splitlines()]
        manifest = json.loads(z.read("t/blockworld/manifest.json"))
    assert len(rows) == 1 and "<sack>" in rows[0]["prompt"] and "<bag>" not in rows[0]["prompt"]
    assert rows[0]["completion"] == "<sequence>[i;f;G]</sequence>"
    assert manifest["parameters"]["augment"] == {
        "collection": ["sack"],
        "separator": [";"],
        "agent": ["drone"],
    }
    tab.panels.session.export_augment.value = "collection=box"
    assert (
        "there is no value &#x27;box&#x27;" in tab.panels.session.augment_status.content
        and "#d93025" in tab.panels.session.augment_status.content
        and "--augment" not in tab.panels.session.augment_status.content  # the GUI speaks of its own field
    )
    _click(tab.panels.session.export_button)
    assert tab.notes[-1][0] == "Not done" and "no value 'box'" in tab.notes[-1][1]
    time.sleep(0.2)
    assert list(client.downloads) == ["t-export.zip"]  # the refused export sent nothing


def test_clicks_sent_back_to_back_apply_in_the_order_sent(wb: Workbench) -> None:
    # Suggest, Undo, Submit from one tab, as fast as the socket takes them: the submit must see the
    # undone (empty) trajectory every time. With viser's shared pool it saved the golden 5 in 60.
    rounds = 40
    with FakeViserClient(wb.url) as client:
        tab = wb.app.wait_for_clients(1)[0]
        client.wait_for(lambda t: t.has_html('id="verdict"'), "the tab to build")
        for _ in range(rounds):  # sent faster than the page could re-enable its buttons
            for label in ("Suggest", "Undo", "Submit golden"):
                client.set_value(label, True, "GuiButtonMessage")
        client.wait_for(lambda t: t.count("Not done") >= rounds, f"{rounds} refused submits", timeout=60)
        assert wb.app.session.records == [] and wb.app.session.export_log().decode() == ""
        assert all("not complete" in body for title, body in tab.notes if title == "Not done")


def test_keys_alone_annotate_both_tasks(tab: ClientApp) -> None:
    def press(label: str) -> None:
        cmds = {**tab.commands, **tab.env_keys}
        for cb in cmds[label]._impl.trigger_cb:
            cb(None)

    entry = tab.ctl.entry
    order = suggest_plan(entry)
    assert {f"Place block {b}" for b in entry.blocks} == set(tab.env_keys)
    assert "a block's letter places it" in tab.panels.annotate.keys_help.content
    before = len(tab.app.session.export_log().decode().splitlines())
    for b in order:  # one key per block, then Enter: blocks + 1 keys
        press(f"Place block {b}")
    press("Submit (Enter)")
    assert tab.notes[-1][0] == "Saved as golden"
    assert len(tab.app.session.export_log().decode().splitlines()) == before + 1
    tab.panels.annotate.task_filter.value = "pathplanning"
    assert set(tab.env_keys) == {"Move up", "Move down", "Move left", "Move right", "Wait (Space)"}
    plan = suggest_plan(tab.ctl.entry)
    names = {(0, 1): "Move up", (0, -1): "Move down", (-1, 0): "Move left", (1, 0): "Move right"}
    for a, b in itertools.pairwise(plan):
        d = (b[0] - a[0], b[1] - a[1])
        press(names[d] if d != (0, 0) else "Wait (Space)")
    assert tab.ctl.steps == [tuple(c) for c in plan] and tab.ctl.view.status == "safe"
    press("Submit (Enter)")
    assert tab.notes[-1][0] == "Saved as golden"


def test_correct_a_model_plan_and_review_it_in_the_panels(wb: Workbench) -> None:
    with FakeViserClient(wb.url), FakeViserClient(wb.url):
        a, r = wb.app.wait_for_clients(2)
        a.ctl.set_annotator("ann")
        r.ctl.set_annotator("rev")
        a.panels.annotate.advance.value = False
        a.panels.annotate.plan_source.value = "demo/noisy"
        a.panels.annotate.worst_first.value = (
            True  # the queue: where demo/noisy is invalid, then unsafe, first
        )
        first = a.ctl.entry
        assert a.replay.replayer.rank(first, "demo/noisy") == 0
        _click(a.panels.annotate.load_plan_button)
        assert a.notes[-1][0] == "Model plan loaded" and a.ctl.origin == "corrected"
        _click(a.panels.annotate.suggest_button)
        _click(a.panels.annotate.submit_button)
        saved = wb.app.session.records[-1]
        assert saved.provenance["source"] == "demo/noisy" and "original" in saved.provenance
        own = r.ctl.entry.id
        _click(r.panels.review.next_button)
        assert "by <b>ann</b>" in r.panels.review.info.content and r.mode == "Review"
        # The record is drawn in the review scene; the reviewer's own environment stays open.
        assert r.ctl.under_review is not None and r.ctl.under_review.entry.id == saved.env_id
        assert r.ctl.entry.id == own and r.review_scene.nodes() and not r.env_scene.nodes()[0].visible
        _click(r.panels.review.reject_button)
        assert r.notes[-1][0] == "Not done" and "say why" in r.notes[-1][1]
        r.panels.review.reason.value = "fine after all"
        _click(r.panels.review.accept_button)
        assert wb.app.session.review_of(saved.record_id).decision == "accept"  # type: ignore[union-attr]
        assert "0 record(s) left" in r.panels.review.info.content
        assert (
            'id="team-summary"' in r.panels.session.summary.content
            and "records-plot" in r.panels.session.summary.content
        )


def test_maps_show_legal_moves_plain_rules_and_the_whole_replayed_paths(tab: ClientApp) -> None:
    tab.panels.annotate.task_filter.value = "pathplanning"
    entry = tab.ctl.entry
    sx, sy = entry.env.start
    cells = {tuple(int(v) for v in h.position[:2]) for h in tab.env_scene.grid.hints}
    legal = {
        (x, y)
        for x, y in ((sx + 1, sy), (sx - 1, sy), (sx, sy + 1), (sx, sy - 1))
        if 0 <= x < entry.env.width and 0 <= y < entry.env.height and (x, y) not in entry.env.obstacle_set
    }
    assert cells == legal and legal
    assert (
        'id="guide"' in tab.panels.annotate.header.content
        and "arrow keys" in tab.panels.annotate.header.content
    )
    assert (
        "ρ" not in tab.panels.annotate.constraints.content
        and "reward" not in tab.panels.annotate.verdict.content
    )
    assert "deadline passes at step" in tab.panels.annotate.constraints.content
    tab.panels.annotate.expert.value = True
    assert (
        "ρ = " in tab.panels.annotate.constraints.content and "reward" in tab.panels.annotate.verdict.content
    )
    _click(tab.panels.replay.step_button)  # the replay draws both whole paths with their step numbers
    assert tab.replay_scene.grid.ghosts and any(
        getattr(g, "text", "") == "0" for g in tab.replay_scene.grid.ghosts
    )
    cam = tab.client.camera
    assert abs(cam.position[0] - cam.look_at[0]) < 1e-6 and cam.position[2] > 5 * abs(
        cam.position[1] - cam.look_at[1]
    )


def test_a_hit_obstacle_turns_red_and_a_flag_shows_in_the_title(tab: ClientApp) -> None:
    from safenet_core.domains import pathplanning as pp

    env = pp.PathEnv(
        width=3, height=1, start=(0, 0), goal=(2, 0), obstacles=((1, 0),), t_min=2, t_g=6, lo=0, hi=6
    )
    from safenet_core.tasks.entries import entry_from_env

    entry = tab.app.catalog.add(entry_from_env(env))
    tab.act(lambda: tab.ctl.open(entry.id))(None)
    box = tab.env_scene.grid.obstacle_boxes[(1, 0)]
    assert tuple(box.color) != (230, 60, 60)
    tab.env_scene.grid.click((1, 0))  # onto the obstacle
    assert (
        tuple(box.color) == (230, 60, 60) and "violated at step 1" in tab.panels.annotate.constraints.content
    )
    _click(tab.panels.annotate.undo_button)
    assert tuple(box.color) != (230, 60, 60)
    tab.panels.annotate.flag_comment.value = "the goal sits behind a wall"
    _click(tab.panels.annotate.flag_button)
    assert (
        'id="flags"' in tab.panels.annotate.header.content
        and "behind a wall" in tab.panels.annotate.header.content
    )
    assert str(tab.panels.annotate.environments.value).startswith("⚑ ")


def test_a_robot_on_an_obstacle_is_drawn_on_top_of_the_box_and_the_legend_names_shapes(
    tab: ClientApp,
) -> None:
    from safenet_core.domains import pathplanning as pp
    from safenet_core.tasks.entries import entry_from_env

    env = pp.PathEnv(
        width=3, height=2, start=(0, 0), goal=(2, 0), obstacles=((1, 0),), t_min=4, t_g=8, lo=0, hi=8
    )
    entry = tab.app.catalog.add(entry_from_env(env))
    tab.act(lambda: tab.ctl.open(entry.id))(None)
    tab.env_scene.grid.click((1, 0))
    assert tab.env_scene.grid.robots["robot"].position[2] > 0.7  # the box is 0.7 tall
    _click(tab.panels.replay.step_button)
    assert "red triangle" in tab.panels.replay.info.content and "(red)" not in tab.panels.replay.info.content


def test_a_press_as_soon_as_a_button_shows_is_never_dropped(
    wb: Workbench, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The page got a tab's widgets before the app connected their callbacks, so a press in
    between did nothing (a test's 1-in-8 timeout; a real user on a slow machine could lose a
    click). The wiring is slowed here to make that window wide: the page must still see no
    button until it works."""
    wire = ClientApp._wire

    def slow_wire(self: ClientApp) -> None:
        time.sleep(1.0)
        wire(self)

    monkeypatch.setattr(ClientApp, "_wire", slow_wire)
    with FakeViserClient(wb.url) as tab:
        tab.wait_for(lambda t: any(g.get("label") == "Download raw log" for g in t.gui.values()), "the GUI")
        tab.click("Download raw log")  # at once, without waiting for the tab to be built
        tab.wait_for(lambda t: bool(t.downloads), "the download", timeout=10.0)


def test_a_keys_answer_goes_out_at_once_not_when_visers_window_closes(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    """viser sends a tab's messages in windows (1/60 s); a key's verdict was sent only when its window
    closed. With the window made 30 s long, the verdict still arrives at once (issue 25)."""
    tab, client = page
    tab.notify("barrier", "")  # everything sent so far has arrived once this has
    client.wait_for(lambda c: ("barrier", "") in c.notifications, "the tab's first frames")
    tab.client._websock_connection.get_message_buffer().window_duration_sec = 30.0
    uuid = tab.panels.annotate.verdict._impl.uuid
    for block in suggest_plan(tab.ctl.entry)[:2]:
        _trigger(tab, f"Place block {block}")
        sent = tab.panels.annotate.verdict.content
        client.wait_for(lambda c, s=sent: c.gui[uuid].get("content") == s, "the verdict", timeout=10)


def _open_under(folder: Path) -> list[str]:
    """The files under ``folder`` this process holds open."""
    held = []
    for fd in Path("/proc/self/fd").iterdir():
        try:
            target = fd.readlink()
        except OSError:  # closed meanwhile (the listing's own descriptor)
            continue
        if str(target).startswith(str(folder)):
            held.append(str(target))
    return held


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="reads the open files in /proc/self/fd")
@pytest.mark.parametrize("store", ["jsonl", "sqlite"])
def test_a_stopped_workbench_holds_none_of_its_sessions_files(tmp_path: Path, store: str) -> None:
    """Each stopped workbench kept its session's store open (SQLite: 5 descriptors): a process that
    starts and stops workbenches, as the test suite and the probes do, ran out of them."""
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t", annotator="alice", store=store))
    with FakeViserClient(bench.url) as client:
        tab = bench.app.wait_for_clients(1)[0]
        client.wait_for(lambda t: t.has_html('id="verdict"'), "the tab to build")
        tab.ctl.suggest()
        tab.ctl.submit()
    assert len(bench.app.session.records) == 1
    if store == "sqlite":
        assert _open_under(tmp_path), "the check must see the open database while it serves"
    bench.stop()
    assert _open_under(tmp_path) == []
