"""Issue 25, the smaller defects (items 16-22), on a real in-process viser server.

Each test drives a tab as its page does, through a websocket client that speaks viser's
protocol (:class:`viser_wsclient.FakeViserClient`): it sets inputs and presses buttons, and reads
what the page was sent.
"""

from __future__ import annotations

import io
import json
import time
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser_wsclient import FakeViserClient

from safenet_core.tasks import get_task
from workbench.app import ClientApp
from workbench.replay import side_for
from workbench.server import Workbench, WorkbenchConfig, start

pytestmark = pytest.mark.gui


@pytest.fixture
def wb(tmp_path: Path) -> Iterator[Workbench]:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t", annotator="alice"))
    yield bench
    bench.stop()


@pytest.fixture
def page(wb: Workbench) -> Iterator[tuple[ClientApp, FakeViserClient]]:
    with FakeViserClient(wb.url) as client:
        yield wb.app.wait_for_clients(1)[0], client


def _until(cond: Callable[[], bool], what: str, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _progress(client: FakeViserClient) -> str:
    return client.html("Annotated: ")


# -- item 18 -------------------------------------------------------------------------------------


def test_new_random_moves_the_seed_on_and_leaves_the_dataset_totals_alone(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    tab, client = page
    client.wait_for(lambda c: c.has_html("Annotated: "), "the progress line")
    before = _progress(client)
    assert "blockworld: 0 / 14" in before and "pathplanning: 0 / 18" in before
    ids = set(tab.app.catalog.ids())

    client.click("New random")
    _until(lambda: tab.ctl.entry.id not in ids, "a new environment")
    first = tab.ctl.entry.id
    client.wait_for(lambda c: c.find("Seed")["value"] == 1, "the seed moved on to 1")
    client.click("New random")  # the same press again: another environment, not the same one
    _until(lambda: tab.ctl.entry.id not in {*ids, first}, "a second new environment")
    assert len(tab.app.catalog) == len(ids) + 2

    # The dataset's totals do not grow; what was made here is counted apart.
    client.wait_for(lambda c: "made here (New tab): 0 / 2" in _progress(c), "the made environments apart")
    after = _progress(client)
    assert "blockworld: 0 / 14" in after and "pathplanning: 0 / 18" in after

    # A seed typed again reopens its environment, and says so.
    client.set_value("Seed", 0)
    _until(lambda: tab.panels.new.seed.value == 0, "the seed typed")
    client.click("New random")
    _until(lambda: tab.ctl.entry.id == first, "seed 0's environment reopened")
    client.wait_for(lambda c: c.count("Already in the workbench") == 1, "the notice that it was reopened")
    assert len(tab.app.catalog) == len(ids) + 2


def test_the_level_list_is_the_chosen_tasks(page: tuple[ClientApp, FakeViserClient]) -> None:
    tab, client = page
    levels = client.shown("Level / blocks")
    assert tuple(levels["options"]) == get_task("blockworld").new_levels
    # The New tab's Task (the Annotate tab's Task filter has the same label): as the page sends it.
    client.shown("Seed")
    client._update(tab.panels.new.task._impl.uuid, "pathplanning")
    paths = get_task("pathplanning").new_levels
    client.wait_for(lambda c: tuple(c.find("Level / blocks")["options"]) == paths, "the map levels only")
    assert client.find("Level / blocks")["value"] == paths[0]
    client.set_value("Level / blocks", "large")
    _until(lambda: tab.panels.new.level.value == "large", "the level picked")
    client.click("New random")
    _until(lambda: tab.ctl.entry.task == "pathplanning", "a map")
    assert tab.ctl.entry.level == "large"


# -- item 19 -------------------------------------------------------------------------------------


def test_a_reloaded_tab_shows_the_filters_its_list_obeys(wb: Workbench) -> None:
    with FakeViserClient(wb.url) as client:
        tab = wb.app.wait_for_clients(1)[0]
        client.shown("Seed")
        a = tab.panels.annotate
        client._update(a.task_filter._impl.uuid, "pathplanning")
        client._update(a.level_filter._impl.uuid, "large")
        _until(lambda: tab.ctl.filters.level == "large", "the filters applied")
    _until(lambda: not wb.app.clients, "the tab closed")
    with FakeViserClient(wb.url) as client:  # the reload: the same annotator, a new tab
        tab = wb.app.wait_for_clients(1)[0]
        assert {e.task for e in tab.ctl.visible()} == {"pathplanning"}  # the list holds one task
        client.shown("Seed")
        filters = [g for g in client.gui.values() if g.get("label") in ("Task", "Level")]
        shown = {g["label"]: g["value"] for g in filters if "(all)" in g.get("options", ())}
        assert shown == {"Task": "pathplanning", "Level": "large"}


def test_a_filter_that_lets_nothing_through_says_so(page: tuple[ClientApp, FakeViserClient]) -> None:
    tab, client = page
    client.shown("Seed")
    opened = tab.ctl.entry.id
    assert not [e for e in tab.app.catalog if e.task == "multirobot"]  # the demo has no multi-robot map
    client._update(tab.panels.annotate.task_filter._impl.uuid, "multirobot")
    client.wait_for(lambda c: c.count("No environment") == 1, "the notice that nothing matches")
    body = next(b for t, b in client.notifications if t == "No environment")
    assert "task multirobot" in body and opened in body and tab.ctl.entry.id == opened


def test_a_task_switch_in_the_new_tab_shows_that_tasks_layout_not_a_stale_error(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    tab, client = page
    n = tab.panels.new
    client.shown("Seed")
    client._update(n.task._impl.uuid, "pathplanning")
    # The switch is done (the map's example shown) before the page types over it.
    example = get_task("pathplanning").typed_example[0]
    client.wait_for(lambda c: c.find("Bag or map")["value"] == example, "the map's example")
    client.set_value("Bag or map", "S.#\n..X")  # a broken map
    client.wait_for(lambda c: c.has_html("unknown cell"), "the map's error")
    client._update(n.task._impl.uuid, "blockworld")
    client.wait_for(lambda c: c.has_html("✔ parses"), "the bag of block world parses")
    assert not client.has_html("unknown cell") and not client.has_html("block labels")
    assert client.find("Bag or map")["value"] == get_task("blockworld").typed_example[0]
    client._update(n.task._impl.uuid, "pathplanning")  # the map typed for it comes back
    client.wait_for(lambda c: c.find("Bag or map")["value"] == "S.#\n..X", "the map typed before")


# -- item 21 -------------------------------------------------------------------------------------


def test_its_worst_plans_first_shows_each_environments_class(page: tuple[ClientApp, FakeViserClient]) -> None:
    tab, client = page
    client.shown("Seed")
    client.set_value("Plan source", "demo/noisy")
    client.set_value("Its worst plans first", True)
    _until(lambda: tab.ctl.filters.worst_first == "demo/noisy", "the correction queue")
    client.wait_for(lambda c: c.find("Environment")["options"][0].startswith("[invalid] "), "the classes")
    options = client.find("Environment")["options"]
    order = {"invalid": 0, "unsafe": 1, "safe": 2, "no plan": 3}
    classes = [label[1 : label.index("]")] for label in options]
    assert set(classes) <= set(order) and {"invalid", "unsafe", "safe"} <= set(classes)
    assert classes == sorted(classes, key=order.__getitem__)  # worst first, as it says
    status = tab.replay.replayer.plan_status
    for label in options:
        env_id = label.rsplit(" · ", 1)[1]
        assert label.startswith(f"[{status(tab.app.catalog.get(env_id), 'demo/noisy')}] ")
    client.set_value("Its worst plans first", False)  # back to catalog order: no classes
    client.wait_for(lambda c: not c.find("Environment")["options"][0].startswith("["), "the plain list")


def test_retract_is_enabled_only_with_a_record_and_asks_first(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    tab, client = page
    button = "Retract my record here"
    client.set_value("Next after saving", False)
    _until(lambda: tab.panels.annotate.advance.value is False, "the checkbox off")
    client.wait_for(lambda c: c.find(button)["disabled"] is True, "Retract disabled: no record here")
    client.click("Suggest")
    client.wait_for(lambda c: not c.find("Submit golden")["disabled"], "a safe plan")
    client.click("Submit golden")
    client.wait_for(lambda c: c.find(button)["disabled"] is False, "Retract enabled on the saved record")
    env_id = tab.ctl.entry.id
    client.click(button)
    client.wait_for(lambda c: c.count("Retract?") == 1, "the confirmation asked")
    assert tab.app.session.find(env_id, "alice")  # nothing retracted yet
    client.click(button)
    client.wait_for(lambda c: c.count("Retracted") == 1, "the retraction")
    assert not tab.app.session.find(env_id, "alice")
    client.wait_for(lambda c: c.find(button)["disabled"] is True, "Retract disabled again")


# -- item 22 -------------------------------------------------------------------------------------


def test_exported_dpo_rows_say_where_each_answer_came_from(page: tuple[ClientApp, FakeViserClient]) -> None:
    """A corrected model answer must not look like a generated negative in the export."""
    tab, client = page
    plans = tab.app.plans
    noisy = next(
        e
        for e in tab.app.catalog
        if e.task == "pathplanning" and side_for(e, "demo/noisy", plans, None).verdict.status == "unsafe"
    )
    client.set_value("Next after saving", False)
    _until(lambda: tab.panels.annotate.advance.value is False, "the checkbox off")
    tab.act(lambda: tab.ctl.open(noisy.id))(None)  # what picking it in the Environment list does
    client.set_value("Plan source", "demo/noisy")
    client.click("Load its plan")
    client.wait_for(lambda c: c.count("Model plan loaded") == 1, "the model's plan loaded")
    client.click("Suggest")  # edited into a safe plan
    client.wait_for(lambda c: not c.find("Submit golden")["disabled"], "a safe plan")
    client.click("Submit golden")
    _until(lambda: bool(tab.app.session.find(noisy.id, "alice")), "the golden saved")
    record = tab.app.session.find(noisy.id, "alice")[0]

    client.click("Download export")
    name = f"{tab.app.session.name}-export.zip"
    client.wait_for(lambda c: name in c.downloads, "the export")
    with zipfile.ZipFile(io.BytesIO(client.downloads[name])) as z:
        dpo = [n for n in z.namelist() if n.endswith("pathplanning/dpo.jsonl")]
        rows = [json.loads(line) for line in z.read(dpo[0]).decode().splitlines()]
    assert rows and all("chosen_provenance" in r and "rejected_provenance" in r for r in rows)
    golden = {
        "kind": "golden",
        "record_id": record.record_id,
        "annotator": "alice",
        "origin": record.provenance["origin"],
        "review": None,
        "source": "demo/noisy",
    }
    model = [r for r in rows if r["rejected_provenance"]["kind"] == "model" and r["pair"] == "safe>unsafe"]
    assert model and all(r["chosen_provenance"] == golden for r in model)
    assert model[0]["rejected_provenance"] == {
        "kind": "model",
        "source": "demo/noisy",
        "verified": True,
        "corrected_by": record.record_id,
        "annotator": "alice",
    }
    assert model[0]["rejected"] == plans.get(noisy.id, "demo/noisy")
    generated = [r for r in rows if r["rejected_provenance"]["kind"] == "generated"]
    assert generated, "the builders' negatives are exported too"
    for r in generated:
        assert r["rejected_provenance"] == {
            "kind": "generated",
            "method": r["rejected_origin"],
            "from_record": record.record_id,
        }


# -- item 16 -------------------------------------------------------------------------------------


def test_save_replay_as_html_prints_nothing_into_the_server_log(
    page: tuple[ClientApp, FakeViserClient], capfd: pytest.CaptureFixture[str]
) -> None:
    """The file is recorded on a private viser server: its banner and "Server stopped" went into
    the workbench's log at every save."""
    tab, client = page
    client.shown("Seed")
    capfd.readouterr()  # the workbench's own banner
    name = f"replay-{tab.ctl.entry.id}.html"
    for _ in range(2):
        client.downloads.pop(name, None)
        client.click("Save replay as HTML")
        client.wait_for(lambda c: name in c.downloads, "the replay file")
        assert b"__VISER_EMBED_DATA__" in client.downloads[name]
    time.sleep(0.5)  # a late print from the private server's thread would land here
    out, err = capfd.readouterr()
    assert "Server stopped" not in out + err
    assert "viser" not in out + err and "HTTP" not in out + err
    import rich

    rich.print("(viser) the workbench's own line")  # everything else still prints
    assert "the workbench's own line" in capfd.readouterr().out
    client.click("Step")
    _until(lambda: tab.replay.t == 1, "the replay to step on the live server")


def test_a_private_server_puts_rich_print_back_when_the_last_one_stops() -> None:
    """Silencing the private server wrapped ``rich.print`` for the whole process, for good."""
    import rich

    from workbench.viser_guard import private_server

    before = rich.print
    with private_server():
        with private_server():  # two at once: the wrap stays until the last one stops
            assert rich.print is not before
        assert rich.print is not before
    assert rich.print is before


# -- item 20 -------------------------------------------------------------------------------------


def _multirobot(tab: ClientApp, client: FakeViserClient) -> None:
    client.shown("Seed")
    client._update(tab.panels.new.task._impl.uuid, "multirobot")
    _until(lambda: tab.panels.new.task.value == "multirobot", "the task chosen")
    client.click("New random")
    _until(lambda: tab.ctl.entry.task == "multirobot", "a multi-robot map")


def _trigger(tab: ClientApp, label: str) -> None:
    """What pressing a command's hotkey does: run its callbacks."""
    for cb in tab.env_keys[label]._impl.trigger_cb:
        cb(None)


def _hinted(tab: ClientApp) -> set[tuple[int, int]]:
    return {(round(h.position[0]), round(h.position[1])) for h in tab.env_scene.grid.hints}


def _neighbours(tab: ClientApp, cell: tuple[int, int]) -> set[tuple[int, int]]:
    grid = tab.env_scene.grid
    x, y = cell
    around = {(x, y + 1), (x, y - 1), (x - 1, y), (x + 1, y)}
    return {
        c for c in around if 0 <= c[0] < grid.width and 0 <= c[1] < grid.height and c not in grid.obstacles
    }


def test_a_multi_robot_map_says_which_robot_is_which_and_shows_its_own_window(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    tab, client = page
    _multirobot(tab, client)
    agents = tab.ctl.entry.scene.agents
    assert len(agents) >= 2 and all(a.window is not None for a in agents)
    assert len({a.window for a in agents}) > 1  # each robot its own window (they were merged into one)
    client.wait_for(
        lambda c: c.has_html('id="guide"') and "Move every robot" in c.html('id="guide"'), "the guide"
    )
    guide = client.html('id="guide"')
    assert "Move the robot (▲) from the blue disc" not in guide  # the single-robot text
    for a, colour in zip(agents, ("red", "blue"), strict=False):
        assert f"{a.name}</b> is {colour}" in guide and f"goal ringed {colour}" in guide
        assert f"in [{a.window[0]}, {a.window[1]}]" in guide  # type: ignore[index]
    keys = client.html('id="keys-help"')
    assert "1 R1 (red)" in keys and "2 R2 (blue)" in keys

    grid = tab.env_scene.grid
    with tab.lock:
        assert grid.goal_windows == [a.window for a in agents]
        text = grid.info.text if grid.info is not None else ""
        rings = [h for h in grid.handles if "/goal_rings/" in h.name]
        goal_colours = {tuple(g.color) for g in grid.goals}
    for a in agents:
        assert f"{a.name} window [{a.window[0]}, {a.window[1]}]" in text  # type: ignore[index]
    assert [tuple(r.color) for r in rings] == [(220, 40, 40), (40, 90, 230)][: len(agents)]
    assert goal_colours == {(245, 140, 20)}  # both outside their windows at t = 0


def test_a_multi_robot_map_highlights_the_chosen_robots_legal_moves(
    page: tuple[ClientApp, FakeViserClient],
) -> None:
    tab, client = page
    _multirobot(tab, client)
    agents = tab.ctl.entry.scene.agents
    with tab.lock:
        first = _hinted(tab)
    assert first and first == _neighbours(tab, agents[0].start)
    _trigger(tab, f"Choose robot 2 ({agents[1].name})")
    with tab.lock:
        second = _hinted(tab)
    assert tab.ctl.agent == 1 and second == _neighbours(tab, agents[1].start)
    target = sorted(second)[0]
    tab.env_scene.grid.click(target)  # a click on a highlighted cell moves robot 2 there
    _until(lambda: tab.ctl.steps[1][-1] == target, "robot 2 moved")
    with tab.lock:
        assert _hinted(tab) == _neighbours(tab, target)
