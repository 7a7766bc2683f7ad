"""Nothing wrong, duplicate or lost gets into a session (issue 9 defects 4, 5, 6, 11; issue 10 items 2, 4, 8).

Each test reproduces a reported defect: double submits, reloads that lost the work, a typed map
whose obstacles were not checked, forged or broken records that reached the training data or
locked a session, and agreement that grew quadratically.
"""

from __future__ import annotations

import json
import random
from itertools import combinations
from pathlib import Path

import pytest

from safenet_core.annotation.export import export_session
from safenet_core.annotation.sessions import Record, Session, new_record_id
from safenet_core.domains import pathplanning as pp
from safenet_core.tasks.entries import entry_from_env, typed_entry
from workbench.catalog import Catalog, PlanSet, demo_catalog
from workbench.controller import AnnotationController, Filters, suggest_plan
from workbench.uploads import import_upload

MAP = "S.#.\n..#.\n...G"


@pytest.fixture(scope="module")
def catalog() -> Catalog:
    return demo_catalog()


def _lines(session: Session) -> list[dict[str, object]]:
    return [json.loads(x) for x in session.export_log().decode().splitlines() if x.strip()]


def test_double_submit_writes_one_record(tmp_path: Path, catalog: Catalog) -> None:
    ctl = AnnotationController(catalog, Session(tmp_path, "s"), "alice")
    ctl.suggest()
    first = ctl.submit()
    assert ctl.last_written and ctl.saved_as() == first
    again = ctl.submit()
    assert not ctl.last_written and again.record_id == first.record_id
    assert len(_lines(ctl.session)) == 1
    # Another annotator saving the same golden is a second opinion, not a duplicate.
    ctl.set_annotator("bob")
    ctl.submit()
    assert ctl.last_written and len(_lines(ctl.session)) == 2


def test_submit_and_next_opens_the_next_unannotated_environment(tmp_path: Path, catalog: Catalog) -> None:
    ctl = AnnotationController(catalog, Session(tmp_path, "s"), "alice")
    ids = catalog.ids()
    ctl.open(ids[2])
    ctl.suggest()
    ctl.submit()
    ctl.open(ids[0])
    ctl.suggest()
    ctl.submit(advance=True)
    assert ctl.entry.id == ids[1]
    ctl.suggest()
    ctl.submit(advance=True)
    assert ctl.entry.id == ids[3]  # ids[2] is annotated already
    assert ctl.steps == [] or ctl.entry.task == "pathplanning"


def test_reload_and_restart_keep_the_work_in_progress(tmp_path: Path, catalog: Catalog) -> None:
    ctl = AnnotationController(catalog, Session(tmp_path, "s"), "alice")
    env = next(e for e in catalog if e.task == "blockworld" and len(e.blocks) >= 4)
    ctl.open(env.id)
    ctl.set_filters(Filters(task="blockworld"))
    order = suggest_plan(env)
    for b in order[:3]:
        ctl.place(str(b))
    ctl.undo()
    # A reload: a new controller on the same session object; a restart: a new Session too.
    for session in (ctl.session, Session(tmp_path, "s")):
        back = AnnotationController(catalog, session, "alice")
        assert back.entry.id == env.id and back.steps == [str(b) for b in order[:2]]
        assert back.restored == 2 and back.can_redo and back.filters == Filters(task="blockworld")
        assert back.redo().status == "incomplete" and back.steps == [str(b) for b in order[:3]]
        back.undo()  # leave the draft as it was for the next round
    # Drafts are per annotator: bob starts afresh on the same environment.
    bob = AnnotationController(catalog, Session(tmp_path, "s"), "bob", start=env.id)
    assert bob.steps == [] and bob.restored == 0


def test_a_saved_environment_reopens_with_its_saved_trajectory(tmp_path: Path, catalog: Catalog) -> None:
    ctl = AnnotationController(catalog, Session(tmp_path, "s"), "alice")
    ids = catalog.ids()
    ctl.open(ids[0])
    ctl.suggest()
    saved = ctl.submit()
    ctl.open(ids[1])
    ctl.open(ids[0])
    assert tuple(ctl.steps) == saved.trajectory and ctl.saved_as() == saved
    assert AnnotationController(catalog, Session(tmp_path, "s"), "alice", start=ids[0]).saved_as() == saved


def test_a_drawn_obstacle_is_part_of_the_check() -> None:
    entry = typed_entry("pathplanning", MAP, "F[0,20](x = 3 ∧ y = 0)")
    through = [(0, 2), (1, 2), (2, 2), (3, 2), (3, 1), (3, 0)]  # (2, 2) is a '#'
    around = [(0, 2), (0, 1), (0, 0), (1, 0), (2, 0), (3, 0)]
    bad = entry.check(through)
    assert bad.complete and bad.status == "unsafe"
    assert any("avoid the obstacle [2, 2]" in c.words and c.state == "violated" for c in bad.constraints)
    assert entry.check(around).status == "safe"
    # The id and the stored formula are the user's: reloading does not add the map rules twice.
    from safenet_core.tasks.entries import entry_from_json

    again = entry_from_json(entry.to_json())
    assert again.id == entry.id and again.formula == entry.formula
    assert "¬" not in str(entry.to_json()["formula"])  # the map's rules are not stored in it


def _golden(
    entry_env: dict[str, object], env_id: str, task: str, trajectory: list[object]
) -> dict[str, object]:
    return Record(
        record_id=new_record_id(),
        kind="golden",
        env_id=env_id,
        task=task,
        trajectory=tuple(tuple(s) if isinstance(s, list) else s for s in trajectory),
        status="safe",
        reward=1.0,
        violated=(),
        annotator="mallory",
        started_at=1.0,
        saved_at=2.0,
        seconds=1.0,
        env=entry_env,
    ).to_json()


def test_forged_records_are_refused_on_import_and_never_exported(tmp_path: Path, catalog: Catalog) -> None:
    bw_entry = next(e for e in catalog if e.task == "blockworld")
    pp_entry = next(e for e in catalog if e.task == "pathplanning")
    safe = list(suggest_plan(bw_entry))
    unsafe = next(
        list(p)
        for p in __import__("itertools").permutations(bw_entry.blocks)
        if bw_entry.verdict(list(p)).status == "unsafe"
    )
    path = [list(c) for c in suggest_plan(pp_entry)]
    huge = [list(c) for c in path]
    huge[1] = [10**400, 0]
    lines = [
        _golden(bw_entry.to_json(), bw_entry.id, "blockworld", safe),  # fine
        _golden(bw_entry.to_json(), bw_entry.id, "blockworld", unsafe),  # forged "safe"
        _golden(bw_entry.to_json(), bw_entry.id, "blockworld", safe[:-1]),  # incomplete
        _golden(pp_entry.to_json(), bw_entry.id, "blockworld", safe),  # env does not match the id
    ]
    text = "\n".join(json.dumps(x) for x in lines) + "\n"
    text += json.dumps(_golden(pp_entry.to_json(), pp_entry.id, "pathplanning", path)).replace(
        json.dumps(path[1]), "[1e400, 0]"
    )
    session = Session(tmp_path, "s")
    # 1e400 is no number a cell can hold: the whole file is refused, naming the line
    with pytest.raises(Exception, match=r"x\.jsonl:5: the number 1e400 is out of range"):
        import_upload("x.jsonl", text.encode(), catalog, PlanSet(), session)
    result = import_upload("x.jsonl", text.rsplit("\n", 1)[0].encode(), catalog, PlanSet(), session)
    assert (result.added, len(result.refused)) == (1, 3)
    assert "must be safe; the reward machine finds it unsafe" in result.refused[0]
    assert "not finished" in result.refused[1] and "has the id" in result.refused[2]
    assert "3 refused" in result.message("x.jsonl")
    out = tmp_path / "export"
    summary = export_session(session, out)
    sft = (out / "blockworld" / "sft.jsonl").read_text().splitlines()
    assert summary["records"] == 1 and len(sft) == 1


def test_a_bad_record_in_the_log_is_skipped_and_reported_not_fatal(tmp_path: Path, catalog: Catalog) -> None:
    ctl = AnnotationController(catalog, Session(tmp_path, "s", store="jsonl"), "alice")  # edited by hand
    ctl.suggest()
    good = ctl.submit()
    broken = good.to_json() | {"record_id": new_record_id(), "env_id": "bwx-1"}
    broken["env"] = {"task": "blockworld", "custom": True, "blocks": ["A", "B", "C"], "formula": "G[("}
    forged = good.to_json() | {"record_id": new_record_id(), "trajectory": list(reversed(good.trajectory))}
    nulls = good.to_json() | {"record_id": new_record_id(), "trajectory": [None, "A"]}
    with ctl.session.log_path.open("a") as f:
        for obj in (broken, forged, nulls):
            f.write(json.dumps(obj) + "\n")
        f.write('{"record_id": "x", "kind": "golden", "saved_at": Infinity}\n')
    again = Session(tmp_path, "s")
    assert [r.record_id for r in again.records] == [good.record_id]
    assert len(again.warnings) == 4 and all(":" in w and "skipped" in w for w in again.warnings)
    assert "its environment is not valid" in again.warnings[0]
    export_session(again, tmp_path / "out")  # exports what is good, no exception


def test_retraction_is_a_record_and_export_honours_it(tmp_path: Path, catalog: Catalog) -> None:
    ctl = AnnotationController(catalog, Session(tmp_path, "s"), "alice")
    ctl.suggest()
    saved = ctl.submit()
    retraction = ctl.retract("wrong order, clicked too fast")
    assert retraction.kind == "retraction" and retraction.retracts == saved.record_id
    assert ctl.session.records == [] and ctl.session.annotated() == set()
    lines = _lines(ctl.session)
    assert [x["kind"] for x in lines] == ["golden", "retraction"]
    again = Session(tmp_path, "s")
    assert again.records == [] and len(again.log) == 2 and again.warnings == []
    assert export_session(again, tmp_path / "out")["records"] == 0
    ctl.submit()  # saving it again after the retraction is a new record
    assert ctl.last_written and len(Session(tmp_path, "s").records) == 1


def test_agreement_counts_match_every_pair_after_adds_and_retractions(tmp_path: Path) -> None:
    rnd = random.Random(0)
    env = pp.PathEnv(width=3, height=1, start=(0, 0), goal=(2, 0), obstacles=(), t_min=2, t_g=6, lo=0, hi=6)
    entry = entry_from_env(env)
    paths = [
        [(0, 0), (1, 0), (2, 0)],
        [(0, 0), (0, 0), (1, 0), (2, 0)],
        [(0, 0), (1, 0), (1, 0), (2, 0)],
    ]
    session = Session(tmp_path, "s")
    live: list[Record] = []
    for _ in range(60):
        if live and rnd.random() < 0.25:
            victim = live.pop(rnd.randrange(len(live)))
            session.retract(victim.record_id, victim.annotator)
        else:
            r = Record(
                record_id=new_record_id(),
                kind="golden",
                env_id=entry.id,
                task="pathplanning",
                trajectory=tuple(rnd.choice(paths)),
                status="safe",
                reward=1.0,
                violated=(),
                annotator=rnd.choice(["a", "b", "c"]),
                started_at=1.0,
                saved_at=2.0,
                seconds=1.0,
                env=entry.to_json(),
            )
            live.append(session.append(r))
        pairs = [(a, b) for a, b in combinations(live, 2) if a.annotator != b.annotator]
        got = session.agreement(entry.id)
        assert (got.pairs, got.identical, got.records) == (
            len(pairs),
            sum(a.trajectory == b.trajectory for a, b in pairs),
            len(live),
        )
    assert Session(tmp_path, "s").agreement(entry.id) == session.agreement(entry.id)


def test_a_log_written_by_the_previous_workbench_loads_and_exports(tmp_path: Path, catalog: Catalog) -> None:
    # The pre-round record format: no provenance, retracts, note or decision; kinds golden/negative.
    entry = next(e for e in catalog if e.task == "blockworld")
    old = {
        "record_id": "a" * 32,
        "kind": "golden",
        "env_id": entry.id,
        "task": "blockworld",
        "trajectory": [str(s) for s in suggest_plan(entry)],
        "status": "safe",
        "reward": 2.0,
        "violated": [],
        "annotator": "alice",
        "started_at": 1.0,
        "saved_at": 2.0,
        "seconds": 1.0,
        "version": "0.1.0",
        "env": entry.to_json(),
    }
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "records.jsonl").write_text(json.dumps(old) + "\n")
    session = Session(tmp_path, "old")
    assert session.warnings == [] and [r.record_id for r in session.records] == ["a" * 32]
    summary = export_session(session, tmp_path / "out")
    assert summary["records"] == 1 and (tmp_path / "out" / "blockworld" / "sft.jsonl").read_text().strip()
