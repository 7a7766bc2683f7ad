"""The annotation controller without viser: edits, refusals, undo/redo, submit rules, navigation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.annotation.sessions import Session
from safenet_core.domains import pathplanning as pp
from safenet_core.errors import ConfigError
from safenet_core.tasks.entries import entry_from_env, typed_entry
from workbench.catalog import Catalog, demo_catalog
from workbench.controller import AnnotationController, EditRefused, Filters

FIG4 = typed_entry("blockworld", "A B C D E F", "(A = 0) U (C ≠ 0) ∧ G[1,1](D = 0) ∧ (E = 0) U (D ≠ 0)")
FIG5 = entry_from_env(
    pp.PathEnv(
        width=4, height=4, start=(3, 3), goal=(0, 1), obstacles=((2, 1),), t_min=5, t_g=10, lo=8, hi=10
    )
)


class FakeClock:
    """A clock that moves only when told to."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def session(tmp_path: Path) -> Session:
    return Session(tmp_path, "test")


def test_block_edits_undo_redo_and_the_verdict_after_each(session: Session) -> None:
    ctl = AnnotationController(Catalog([FIG4, FIG5]), session, "alice")
    statuses = []
    for b in ["C", "B", "A", "D", "F", "E"]:
        statuses.append(ctl.place(b).status)
    assert statuses == ["incomplete"] * 5 + ["safe"]
    assert ctl.undo().status == "incomplete" and ctl.steps == ["C", "B", "A", "D", "F"]
    assert ctl.redo().status == "safe"
    with pytest.raises(EditRefused, match="nothing to redo"):
        ctl.redo()
    ctl.reset()
    assert ctl.steps == [] and ctl.can_undo
    assert ctl.undo().status == "safe"


def test_refusals_leave_the_trajectory_unchanged(session: Session) -> None:
    ctl = AnnotationController(Catalog([FIG4, FIG5]), session, "alice")
    ctl.place("A")
    with pytest.raises(EditRefused, match="already placed"):
        ctl.place("A")
    with pytest.raises(EditRefused, match="no block 'Q'"):
        ctl.place("Q")
    with pytest.raises(EditRefused, match="click a block"):
        ctl.move((0, 0))
    with pytest.raises(EditRefused, match="Wait is for path planning"):
        ctl.wait()
    assert ctl.steps == ["A"]
    ctl.open(FIG5.id)
    with pytest.raises(EditRefused, match="diagonal"):
        ctl.move((2, 2))
    with pytest.raises(EditRefused, match="not adjacent"):
        ctl.move((0, 0))
    with pytest.raises(EditRefused, match="use Wait"):
        ctl.move((3, 3))
    with pytest.raises(EditRefused, match="map: click a cell"):
        ctl.place("A")
    assert ctl.steps == [(3, 3)]


def test_path_with_waits_is_safe_and_submits(session: Session, tmp_path: Path) -> None:
    clock = FakeClock()
    ctl = AnnotationController(Catalog([FIG5]), session, "bob", clock=clock)
    route = [(3, 2), (3, 1), (3, 0), (2, 0), (1, 0), (0, 0)]
    seen = set()
    for cell in route:
        seen.add(ctl.move(cell).status)
    assert seen == {"incomplete"} and ctl.t == 6
    with pytest.raises(EditRefused, match="not complete"):
        ctl.submit()
    ctl.wait()
    ctl.wait()
    check = ctl.move((0, 1))
    assert check.complete and check.status == "safe" and ctl.t == 9
    clock.now += 12.5
    record = ctl.submit()
    assert record.kind == "golden" and record.annotator == "bob" and record.seconds == 12.5
    line = json.loads(ctl.session.export_log().decode().splitlines()[0])
    assert line["trajectory"][0] == [3, 3] and line["status"] == "safe" and line["env"]["width"] == 4
    assert {"env_id", "reward", "started_at", "saved_at", "version"} <= set(line)


def test_unsafe_trajectories_save_only_as_negatives(session: Session) -> None:
    ctl = AnnotationController(Catalog([FIG5]), session, "bob")
    for cell in [(3, 2), (3, 1), (3, 0), (2, 0), (1, 0), (0, 0), (0, 1)]:
        ctl.move(cell)
    assert ctl.view.status == "unsafe" and ctl.view.complete  # arrives at step 7 < 8
    with pytest.raises(EditRefused, match="save it as a negative"):
        ctl.submit()
    record = ctl.save_negative()
    # Arriving early breaks "not before step 8", and the plan ends before the window opens.
    assert record.kind == "negative"
    assert record.violated == ("F[8,10](x = 0 ∧ y = 1)", "G[0,7] ¬(x = 0 ∧ y = 1)")
    assert session.annotated() == set()  # a negative does not count as annotated
    ctl.reset()
    with pytest.raises(EditRefused, match="not complete"):
        ctl.save_negative()


def test_suggest_gives_an_editable_safe_plan(session: Session) -> None:
    ctl = AnnotationController(Catalog([FIG4, FIG5]), session, "alice")
    assert ctl.suggest().status == "safe"
    ctl.undo()
    assert ctl.steps == []
    ctl.open(FIG5.id)
    assert ctl.suggest().status == "safe"
    ctl.undo()
    assert ctl.steps == [(3, 3)]


def test_navigation_filters_progress_and_resume(session: Session) -> None:
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, session, "alice")
    ids = catalog.ids()
    assert ctl.step_env(1).id == ids[1]
    assert ctl.step_env(-1).id == ids[0]
    assert ctl.step_env(-1).id == ids[-1]  # wraps
    ctl.set_filters(Filters(task="pathplanning", level="large"))
    assert ctl.entry.task == "pathplanning" and ctl.entry.level == "large"
    assert all(e.level == "large" for e in ctl.visible()) and len(ctl.visible()) == 6
    ctl.suggest()
    ctl.submit()
    ctl.set_filters(Filters(annotated=False))
    assert ctl.entry.id not in session.annotated()
    progress = ctl.progress()
    assert progress == {"blockworld": (0, 14), "pathplanning": (1, 18)}
    where = ctl.entry.id
    again = AnnotationController(catalog, Session(session.root, session.name), "alice")
    assert again.entry.id == where  # resumed
    other = AnnotationController(catalog, Session(session.root, session.name), "carol")
    assert other.entry.id == ids[0]


def test_new_random_and_typed_environments(session: Session) -> None:
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, session, "alice")
    n = len(catalog)
    e = ctl.new_random("blockworld", "9", 7)
    assert len(e.blocks) == 9 and e.id in catalog and len(catalog) == n + 1
    assert ctl.new_random("pathplanning", "large", 7).env.width >= 13
    with pytest.raises(ConfigError, match="`level`"):
        ctl.new_random("pathplanning", "huge", 1)
    typed = ctl.new_typed("blockworld", "A B C", "G[1,1](A = 0)")
    assert typed.custom and ctl.entry.id == typed.id
    assert ctl.suggest().status == "safe" and ctl.steps[0] != "A"


def test_bad_names_and_empty_catalogs_are_refused(session: Session) -> None:
    with pytest.raises(ConfigError, match="annotator"):
        AnnotationController(Catalog([FIG4]), session, "../eve")
    with pytest.raises(ConfigError, match="no environment"):
        AnnotationController(Catalog(), session, "alice")
