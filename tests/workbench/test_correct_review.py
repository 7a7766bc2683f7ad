"""Model-in-the-loop correction and review, from the controller through the export (issue 9)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.annotation.export import ExportConfig, export_session
from safenet_core.annotation.sessions import Session
from safenet_core.errors import ConfigError
from workbench.catalog import Catalog, PlanSet, demo_catalog, demo_plans
from workbench.controller import AnnotationController, EditRefused, suggest_plan
from workbench.replay import side_for


@pytest.fixture(scope="module")
def demo() -> tuple[Catalog, PlanSet]:
    catalog = demo_catalog()
    return catalog, demo_plans(catalog)


def _dpo(out: Path, task: str) -> list[dict[str, object]]:
    path = out / task / "dpo.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def test_a_corrected_model_plan_becomes_a_golden_and_a_dpo_pair(
    tmp_path: Path, demo: tuple[Catalog, PlanSet]
) -> None:
    catalog, plans = demo
    entry = next(
        e for e in catalog if side_for(e, "demo/noisy", plans, None).verdict.status in ("unsafe", "invalid")
    )
    answer = plans.get(entry.id, "demo/noisy")
    assert answer is not None
    side = side_for(entry, "demo/noisy", plans, None)
    ctl = AnnotationController(catalog, Session(tmp_path, "s"), "alice", start=entry.id)
    view = ctl.correct("demo/noisy", answer, side.verdict.status, list(side.steps))
    assert list(ctl.steps) == list(side.steps) or (not side.steps and ctl.entry.task == "pathplanning")
    assert view.status != "safe" or not view.complete
    ctl.reset()  # the annotator fixes it (here: by rebuilding it as the planner would)
    for s in suggest_plan(entry)[(1 if entry.task == "pathplanning" else 0) :]:
        if entry.task == "blockworld":
            ctl.place(str(s))
        else:
            here = ctl.steps[-1]
            ctl.wait() if tuple(s) == here else ctl.move(tuple(s))  # type: ignore[arg-type]
    record = ctl.submit()
    assert record.provenance["origin"] == "corrected" and record.provenance["source"] == "demo/noisy"
    assert record.provenance["original"] == answer and record.provenance["edits"] >= 2
    out = tmp_path / "out"
    summary = export_session(Session(tmp_path, "s"), out, ExportConfig(generated=False))
    assert summary["corrections"] == 1
    rows = _dpo(out, entry.task)
    assert any(r["rejected"] == answer and r["chosen_status"] == "safe" for r in rows)
    sft = (out / entry.task / "sft.jsonl").read_text().splitlines()
    assert len(sft) == 1


def test_review_accept_and_reject_decide_the_export(tmp_path: Path, demo: tuple[Catalog, PlanSet]) -> None:
    catalog, _ = demo
    session = Session(tmp_path, "s")
    alice = AnnotationController(catalog, session, "alice")
    saved = []
    for env_id in catalog.ids()[:3]:
        alice.open(env_id)
        alice.suggest()
        saved.append(alice.submit())
    rev = AnnotationController(catalog, session, "rita", start=catalog.ids()[5])
    with pytest.raises(EditRefused, match="no record is under review"):
        rev.review(True)
    rev.place(str(suggest_plan(rev.entry)[0]))  # rita's own work in progress
    own = (rev.entry.id, list(rev.steps), session.drafts.get("rita", rev.entry.id))
    first = rev.review_next()
    assert first.record_id == saved[0].record_id and rev.under_review is not None
    assert rev.under_review.entry.id == first.env_id and rev.under_review.steps == first.trajectory
    # Reviewing reads: rita's environment, trajectory, draft and resume point are untouched.
    assert (rev.entry.id, list(rev.steps), session.drafts.get("rita", rev.entry.id)) == own
    assert session.current("rita") == own[0] and rev.can_undo
    rev.review(True)
    second = rev.review_next()
    with pytest.raises(ConfigError, match="say why"):
        rev.review(False)
    rev.review(False, "the robot waits for no reason")
    assert rev.review_next().record_id == saved[2].record_id
    with pytest.raises(ConfigError, match="not their own"):
        session.review(saved[2].record_id, "alice", "accept")
    again = Session(tmp_path, "s")
    assert again.review_of(second.record_id).decision == "reject"  # type: ignore[union-attr]
    assert [r.record_id for r in again.review_queue("rita")] == [saved[2].record_id]
    everything = export_session(again, tmp_path / "all")
    assert (everything["records"], everything["rejected"]) == (2, 1)
    accepted = export_session(again, tmp_path / "acc", ExportConfig(accepted_only=True))
    assert (accepted["records"], accepted["unreviewed"]) == (1, 1)
    lines = [json.loads(x) for x in again.export_log().decode().splitlines()]
    assert [x["kind"] for x in lines] == ["golden"] * 3 + ["review"] * 2
    assert lines[-1]["decision"] == "reject" and lines[-1]["note"] == "the robot waits for no reason"


def test_flags_and_verdict_agreement(tmp_path: Path, demo: tuple[Catalog, PlanSet]) -> None:
    catalog, _ = demo
    session = Session(tmp_path, "s")
    entry = next(e for e in catalog if e.task == "blockworld" and len(e.blocks) >= 4)
    unsafe = next(
        list(p)
        for p in __import__("itertools").permutations(entry.blocks)
        if entry.verdict(list(p)).status == "unsafe"
    )
    for who in ("ann", "bob"):  # two goldens, different or not: both say "safe"
        ctl = AnnotationController(catalog, session, who, start=entry.id)
        ctl.suggest()
        ctl.submit()
    carl = AnnotationController(catalog, session, "carl", start=entry.id)
    for b in unsafe:
        carl.place(b)
    carl.save_negative()  # carl found only an unsafe stack
    got = session.agreement(entry.id)
    assert (got.verdict_pairs, got.verdict_agree) == (3, 1) and got.verdict_rate == pytest.approx(1 / 3)
    with pytest.raises(ConfigError, match="say why"):
        session.flag(entry.id, entry.task, "carl", "  ", entry.to_json())
    session.flag(entry.id, entry.task, "carl", "the rules contradict the picture", entry.to_json())
    again = Session(tmp_path, "s")
    assert (
        again.flagged() == {entry.id} and again.flags(entry.id)[0].note == "the rules contradict the picture"
    )
    assert again.agreement(entry.id) == got
    assert len(again.records) == 3  # a flag is no training record
    out = export_session(again, tmp_path / "out")
    assert out["records"] == 3


def test_a_copy_of_a_reviewed_record_is_saved_as_copied_and_is_no_second_opinion(
    tmp_path: Path, demo: tuple[Catalog, PlanSet]
) -> None:
    catalog, _ = demo
    session = Session(tmp_path, "s")
    entry = next(e for e in catalog if e.task == "blockworld" and len(e.blocks) >= 3)
    alice = AnnotationController(catalog, session, "alice", start=entry.id)
    alice.suggest()
    source = alice.submit(advance=False)
    bob = AnnotationController(catalog, session, "bob", start=catalog.ids()[-1])
    with pytest.raises(EditRefused, match="no record is under review"):
        bob.copy_reviewed()
    bob.review_next()
    bob.copy_reviewed()
    assert bob.entry.id == entry.id and tuple(bob.steps) == source.trajectory and bob.can_undo
    # The copy survives a reload as a copy (the draft keeps where it came from) ...
    bob = AnnotationController(catalog, session, "bob")
    assert bob.entry.id == entry.id and tuple(bob.steps) == source.trajectory
    bob.undo()  # ... and stays one after edits, even an undo back to nothing of alice's
    bob.redo()
    copy = bob.submit(advance=False)
    assert copy.provenance == {
        "origin": "copied",
        "edits": 0,
        "copied_from": source.record_id,
        "copied_from_annotator": "alice",
    }
    for s in (session, Session(tmp_path, "s")):  # counted alike live and after a reload
        got = s.agreement(entry.id)
        assert (got.records, got.pairs, got.identical, got.annotators) == (1, 0, 0, ("alice",))
        assert (got.verdict_pairs, got.verdict_agree) == (0, 0)
        assert entry.id in s.annotated()
    carl = AnnotationController(catalog, session, "carl", start=entry.id)  # an independent one
    carl.suggest()
    carl.submit(advance=False)
    got = session.agreement(entry.id)
    assert (got.records, got.pairs, got.identical, got.annotators) == (2, 1, 1, ("alice", "carl"))
    alice.retract("wrong environment")
    carl.retract("wrong environment")
    assert entry.id in session.annotated()  # bob's copy is still a golden here
    bob.retract("copied by mistake")
    assert entry.id not in session.annotated()
