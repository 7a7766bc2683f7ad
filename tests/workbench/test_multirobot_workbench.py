"""Multi-robot maps in the workbench: the keys choose the robot, edits move it, saves are plans.

The third domain is added through the Task protocol only; these tests drive it through the
same controller, session, export, replay and app as the paper's two tasks.
"""

from __future__ import annotations

import itertools
import json
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser_wsclient import FakeViserClient

from safenet_core.annotation.export import export_session
from safenet_core.annotation.sessions import Session
from safenet_core.domains.common import dumps
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import EnvEntry, entry_from_env
from workbench.app import ClientApp
from workbench.catalog import Catalog, PlanSet
from workbench.controller import AnnotationController, EditRefused
from workbench.replay import replay_length, side_for
from workbench.server import Workbench, WorkbenchConfig, start

MR = get_task("multirobot")


def _entry(seed: int = 1, level: str = "small") -> EnvEntry:
    return entry_from_env(MR.generate(np.random.default_rng(seed), level))


def _annotate(ctl: AnnotationController, plan: list[tuple[tuple[int, int], ...]]) -> None:
    """Draw a plan robot by robot, as an annotator does with the digit keys and the arrows."""
    for a, path in enumerate(plan):
        ctl.select_agent(a)
        for cell in path[1:]:
            if tuple(cell) == ctl.here:
                ctl.wait()
            else:
                ctl.move(tuple(cell))


def test_each_robot_is_moved_on_its_own_and_the_saved_golden_is_a_padded_plan(tmp_path: Path) -> None:
    entry = _entry()
    session = Session(tmp_path, "mr")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    assert ctl.agents == len(entry.scene.agents) >= 2 and ctl.steps == [
        (a.start,) for a in entry.scene.agents
    ]
    plan = entry.suggest()
    _annotate(ctl, plan[:1])  # only robot 1 has moved: the others wait on their starts
    assert ctl.view.status == "incomplete" and ctl.t == len(plan[0]) - 1
    assert all(len(p) == 1 for p in ctl.steps[1:])
    with pytest.raises(EditRefused, match="no robot 9"):
        ctl.select_agent(8)
    _annotate(ctl, plan)  # robot 1 again: its path only grows by waits at the goal
    assert ctl.view.status == "safe" and ctl.view.complete
    record = ctl.submit(advance=False)
    lengths = {len(p) for p in record.trajectory}
    assert record.kind == "golden" and record.status == "safe" and len(lengths) == 1
    # The log holds a plan any tool reads: the reward machine re-checks it on load.
    again = Session(tmp_path, "mr", create=False)
    assert [r.record_id for r in again.records] == [record.record_id] and not again.warnings
    assert (
        MR.check(entry.env, MR.plan_from_json(json.loads(dumps(record.to_json()))["trajectory"])).status
        == "safe"
    )


def test_undo_and_a_reload_restore_every_robots_path(tmp_path: Path) -> None:
    entry = _entry(2)
    session = Session(tmp_path, "mr")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    plan = entry.suggest()
    _annotate(ctl, [plan[0][:3], plan[1][:2]])
    before = list(ctl.steps)
    ctl.undo()
    assert ctl.steps[1] == before[1][:1] and ctl.steps[0] == before[0]
    ctl.redo()
    reopened = AnnotationController(Catalog([entry]), session, "ann")  # the draft on disk
    assert reopened.steps == before and reopened.restored == (3 - 1) + (2 - 1)


def test_suggest_then_submit_saves_the_planners_plan(tmp_path: Path) -> None:
    # The planner answers one list of cells per robot; the editor took it as it came, and Submit
    # then padded a list with a tuple (TypeError: the golden was never saved). The editor now reads
    # every plan through the task's JSON codec.
    entry = _entry(1)
    session = Session(tmp_path, "mr")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    ctl.suggest()
    assert ctl.view.status == "safe" and all(isinstance(p, tuple) for p in ctl.steps)
    record = ctl.submit()
    assert record.trajectory == MR.plan_from_json(MR.plan_to_json(tuple(entry.suggest())))


def test_a_draft_is_the_tasks_plan_json(tmp_path: Path) -> None:
    entry = _entry(2)
    session = Session(tmp_path, "mr")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    plan = entry.suggest()
    _annotate(ctl, [plan[0][:3]])
    draft = session.drafts.get("ann", entry.id)
    assert draft is not None and draft["steps"] == MR.plan_to_json(tuple(ctl.steps))


def test_the_export_answers_in_the_tasks_format_and_its_rows_are_safe(tmp_path: Path) -> None:
    entry = _entry(3, "medium")
    session = Session(tmp_path, "mr")
    ctl = AnnotationController(Catalog([entry]), session, "ann")
    _annotate(ctl, entry.suggest())
    ctl.submit(advance=False)
    summary = export_session(session, tmp_path / "out")
    folder = tmp_path / "out" / "multirobot"
    rows = [json.loads(line) for line in (folder / "sft.jsonl").read_text().splitlines()]
    assert summary["tasks"]["multirobot"]["counts"] and len(rows) == 1
    assert MR.classify(entry.env, rows[0]["completion"]).status == "safe"
    dpo = (folder / "dpo.jsonl").read_text().splitlines()
    pairs = [json.loads(r) for r in dpo]
    assert pairs and {r["pair"] for r in pairs} >= {"safe>unsafe", "safe>invalid"}
    for r in pairs:  # each side is what the reward machine says it is, and the pair kind agrees
        assert MR.classify(entry.env, r["chosen"]).status == r["chosen_status"]
        assert MR.classify(entry.env, r["rejected"]).status == r["rejected_status"]
        assert r["pair"] == f"{r['chosen_status']}>{r['rejected_status']}"


def test_replay_shows_each_robots_path_up_to_the_time(tmp_path: Path) -> None:
    entry = _entry(4)
    plans = PlanSet()
    good = entry.suggest()
    plans.add(
        entry.id, "model", MR.render_answer(MR.perturb(entry.env, tuple(good), np.random.default_rng(0), 1))
    )
    planner = side_for(entry, "planner", plans, None)
    assert planner.verdict.status == "safe" and len(planner.steps) == len(entry.scene.agents)
    assert [len(p) for p in planner.at(2)] == [min(3, len(p)) for p in planner.steps]
    model = side_for(entry, "model", plans, None)
    assert model.verdict.status in ("unsafe", "invalid")
    assert len(model.steps) == len(entry.scene.agents)  # the valid prefix, every robot cut alike
    # The time axis runs to the longest robot path's last step (it ended at t = 1: two paths).
    longest = max(len(p) for p in (*planner.steps, *model.steps)) - 1
    assert longest > 1 and replay_length(entry.scene, (planner, model)) == longest


@pytest.fixture
def wb(tmp_path: Path) -> Iterator[Workbench]:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t", annotator="alice"))
    yield bench
    bench.stop()


def _trigger(tab: ClientApp, label: str) -> None:
    for cb in {**tab.commands, **tab.env_keys}[label]._impl.trigger_cb:
        cb(None)


@pytest.mark.gui
def test_in_the_app_the_digit_keys_choose_the_robot_and_the_arrows_move_it(wb: Workbench) -> None:
    with FakeViserClient(wb.url):
        tab = wb.app.wait_for_clients(1)[0]
        new = tab.panels.new
        new.task.value = "multirobot"
        new.level.value = "small"
        new.random_button.value = True  # a click
        deadline = time.monotonic() + 10
        while tab.ctl.entry.task != "multirobot" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert tab.ctl.entry.task == "multirobot"
        keys = set(tab.env_keys)
        assert sum(k.startswith("Choose robot ") for k in keys) == len(tab.ctl.entry.scene.agents)
        _trigger(tab, next(k for k in keys if k.startswith("Choose robot 2")))
        assert tab.ctl.agent == 1
        start_2 = tab.ctl.here
        for name in ("Move up", "Move down", "Move left", "Move right"):
            try:
                _trigger(tab, name)
            except Exception:
                continue
            if tab.ctl.here != start_2:
                break
        assert tab.ctl.here != start_2 and len(tab.ctl.steps[1]) == 2 and len(tab.ctl.steps[0]) == 1
        assert "1–2 choose the robot" in tab.panels.annotate.keys_help.content


@pytest.mark.parametrize("order", ["robot by robot", "last robot first"])
def test_an_unfinished_plan_is_never_called_hopeless_while_it_can_still_end_safe(
    tmp_path: Path, order: str
) -> None:
    """Issue 25, defect 5: drawing a safe plan one robot at a time, no rule is ever judged
    violated for good (the waits that pad a shorter path are not that robot's last word), and
    the verdict never says "can no longer be golden"; the finished plan is safe."""
    from workbench.views import verdict_html

    checked = 0
    for level, seed in itertools.product(("small", "medium"), range(6)):
        entry = _entry(seed, level)
        plan = entry.suggest()
        ctl = AnnotationController(
            Catalog([entry]), Session(tmp_path, f"mr-{level}-{seed}-{order[0]}"), "ann"
        )
        robots = list(range(len(plan)))
        for a in robots if order == "robot by robot" else robots[::-1]:
            ctl.select_agent(a)
            for cell in plan[a][1:]:
                ctl.wait() if tuple(cell) == ctl.here else ctl.move(tuple(cell))
                if not ctl.view.complete:
                    gone = [c.words for c in ctl.view.constraints if c.state == "violated"]
                    assert not gone, (level, seed, a, ctl.t, gone)
                    html = verdict_html(ctl.view, t=ctl.t, saved=None, expert=False)
                    assert "can no longer be golden" not in html
                    checked += 1
        assert ctl.view.complete and ctl.view.status == "safe", (level, seed)
    assert checked > 50


def test_a_rule_broken_on_steps_every_robot_has_taken_is_still_violated_at_once(tmp_path: Path) -> None:
    """The fix keeps the verdict sharp: two robots on one cell at a step both paths reach."""
    for seed in range(40):
        entry = _entry(seed)
        a, b = entry.scene.agents[0], entry.scene.agents[1]
        if abs(a.start[0] - b.start[0]) + abs(a.start[1] - b.start[1]) == 1:
            break
    else:
        pytest.skip("no generated map puts two starts side by side")
    ctl = AnnotationController(Catalog([entry]), Session(tmp_path, "mr"), "ann")
    ctl.select_agent(0)
    ctl.wait()  # robot 1 stays on its start at step 1
    assert not [c for c in ctl.view.constraints if c.state == "violated" and "never on one cell" in c.words]
    ctl.select_agent(1)
    ctl.move(tuple(a.start))  # robot 2 steps onto it at step 1
    assert ctl.view.status == "incomplete"
    assert any(c.state == "violated" and "never on one cell" in c.words for c in ctl.view.constraints)
