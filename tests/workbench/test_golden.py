"""Golden files for what users keep: the session log format and the rows an export writes.

A scripted session (fixed clock and record ids) saves a golden by hand, a negative, a corrected
model plan, a retraction and two reviews; the log and the exported SFT/DPO rows must match the
files in ``golden/`` byte for byte. After an intended format change, regenerate them with

    SAFENET_REGEN_GOLDEN=1 .venv/bin/pytest tests/workbench/test_golden.py

and review the diff: it is what every existing session and training pipeline will see.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

from safenet_core.annotation import sessions as sessions_module
from safenet_core.annotation.export import ExportConfig, export_session
from safenet_core.annotation.sessions import Session
from workbench import controller as controller_module
from workbench.catalog import demo_catalog, demo_plans
from workbench.controller import AnnotationController, suggest_plan
from workbench.replay import side_for

GOLDEN = Path(__file__).parent / "golden"


def _check(name: str, text: str) -> None:
    path = GOLDEN / name
    if os.environ.get("SAFENET_REGEN_GOLDEN"):
        path.write_text(text, encoding="utf-8")
    assert path.exists(), f"{path} is missing: run with SAFENET_REGEN_GOLDEN=1 to create it"
    assert text == path.read_text(encoding="utf-8"), f"{name} differs from its golden file"


def test_session_log_and_export_rows_match_their_golden_files(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    ids = (f"{k:032x}" for k in itertools.count(1))
    monkeypatch.setattr(controller_module, "new_record_id", lambda: next(ids))
    monkeypatch.setattr(sessions_module, "new_record_id", lambda: next(ids))
    monkeypatch.setattr(sessions_module.time, "time", lambda: 1_800_000_000.0)
    now = [1_800_000_000.0]
    catalog = demo_catalog()
    plans = demo_plans(catalog)
    session = Session(tmp_path, "golden")
    ann = AnnotationController(catalog, session, "ann", clock=lambda: now[0])
    blocks = catalog.filtered(task="blockworld")
    maps = catalog.filtered(task="pathplanning")

    ann.open(blocks[0].id)  # a golden built by hand
    for b in suggest_plan(blocks[0]):
        now[0] += 2.0
        ann.place(str(b))
    ann.submit()
    ann.open(blocks[1].id)  # a negative: the planner's order reversed is unsafe here
    order = list(reversed(suggest_plan(blocks[1])))
    for b in order:
        ann.place(str(b))
    if ann.view.status == "unsafe":
        ann.save_negative()
    noisy = next(e for e in maps if side_for(e, "demo/noisy", plans, None).verdict.status != "safe")
    ann.open(noisy.id)  # a corrected model plan
    side = side_for(noisy, "demo/noisy", plans, None)
    ann.correct("demo/noisy", plans.get(noisy.id, "demo/noisy") or "", side.verdict.status, list(side.steps))
    ann.suggest()
    now[0] += 30.0
    ann.submit()
    ann.open(blocks[2].id)  # saved, then retracted
    ann.suggest()
    ann.submit()
    ann.retract("clicked the wrong environment")
    rev = AnnotationController(catalog, session, "rita", clock=lambda: now[0])
    rev.review_next()
    rev.review(True)
    rev.review_next()
    rev.review(False, "two blocks swapped")

    _check("session_records.jsonl", session.export_log().decode())
    out = tmp_path / "export"
    summary = export_session(Session(tmp_path, "golden"), out, ExportConfig(seed=0))
    assert summary["rejected"] == 1 and summary["corrections"] == 1
    for task in ("blockworld", "pathplanning"):
        for name in ("sft.jsonl", "dpo.jsonl"):
            path = out / task / name
            _check(f"export_{task}_{name}", path.read_text(encoding="utf-8") if path.exists() else "")
