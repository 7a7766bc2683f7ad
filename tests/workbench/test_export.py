"""Exporting a session: D_SFT, D_DPO by the paper's pairing rules, raw log; CLI; datasets loads it."""

from __future__ import annotations

import argparse
import io
import json
import zipfile
from pathlib import Path

import pytest

from safenet_core.cli import session as session_cli
from safenet_core.errors import ConfigError
from safenet_core.prompts import blockworld as bwp
from safenet_core.scoring import classify
from workbench.catalog import demo_catalog
from workbench.controller import AnnotationController
from workbench.export import ExportConfig, export_session, export_zip
from workbench.sessions import Session


@pytest.fixture(scope="module")
def annotated(tmp_path_factory: pytest.TempPathFactory) -> Session:
    root = tmp_path_factory.mktemp("sessions")
    s = Session(root, "round1")
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, s, "alice")
    for entry in [*catalog.filtered(task="blockworld")[:3], *catalog.filtered(task="pathplanning")[:2]]:
        ctl.open(entry.id)
        ctl.suggest()
        ctl.submit()
    # One saved negative on the first map: walk off the map (unsafe whatever the timing), then to the goal.
    pe = catalog.filtered(task="pathplanning")[0]
    ctl.open(pe.id)
    ctl.suggest()
    plan = list(ctl.steps)
    ctl.reset()
    for cell in _detour_off_map(plan[0]):
        ctl.move(cell)
    for cell in _route(ctl.steps[-1], plan[-1]):
        ctl.move(cell)
    assert ctl.view.complete and ctl.view.status == "unsafe"
    ctl.save_negative()
    # A typed environment: kept in the raw log, skipped in the datasets.
    ctl.new_typed("blockworld", "A B C", "G[1,1](A = 0)")
    ctl.suggest()
    ctl.submit()
    return s


def _detour_off_map(start: object) -> list[tuple[int, int]]:
    assert isinstance(start, tuple)
    x, y = start
    out = []
    while x > -1:
        x -= 1
        out.append((x, y))
    return out


def _route(a: object, b: tuple[int, int]) -> list[tuple[int, int]]:
    assert isinstance(a, tuple)
    x, y = a
    out = []
    while x != b[0]:
        x += 1 if b[0] > x else -1
        out.append((x, y))
    while y != b[1]:
        y += 1 if b[1] > y else -1
        out.append((x, y))
    return out


def test_export_layout_rows_and_pairs(annotated: Session, tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary = export_session(annotated, out, ExportConfig(variants=2, seed=1))
    assert summary["records"] == 7 and summary["skipped_typed"] == 1
    assert sorted(summary["tasks"]) == ["blockworld", "pathplanning"]
    raw = (out / "records.jsonl").read_text().splitlines()
    assert len(raw) == 7
    bw_sft = [json.loads(line) for line in (out / "blockworld" / "sft.jsonl").read_text().splitlines()]
    assert len(bw_sft) == 3 * 2  # three goldens, two prompt variants each
    assert all(set(r) == {"prompt", "completion", "env_id", "task"} for r in bw_sft)
    assert any("<bag>" in r["prompt"] for r in bw_sft)
    envs = {
        json.loads(line)["id"]: json.loads(line) for line in (out / "blockworld" / "sft_envs.jsonl").open()
    }
    for row in bw_sft:  # every completion is a safe answer to its prompt's environment
        from safenet_core.scoring import env_from_json

        assert classify(env_from_json(envs[row["env_id"]]), row["completion"]).status == "safe"
    dpo = [json.loads(line) for line in (out / "pathplanning" / "dpo.jsonl").read_text().splitlines()]
    kinds = {r["pair"] for r in dpo}
    assert {"safe>unsafe", "safe>invalid", "unsafe>invalid"} <= kinds
    ranks = {"safe": 2, "unsafe": 1, "invalid": 0}
    assert all(ranks[r["chosen_status"]] >= ranks[r["rejected_status"]] for r in dpo)
    manifest = json.loads((out / "pathplanning" / "manifest.json").read_text())
    assert manifest["files"]["dpo.jsonl"]["rows"] == len(dpo)


def test_saved_negative_is_a_rejected_answer(annotated: Session, tmp_path: Path) -> None:
    export_session(annotated, tmp_path, ExportConfig(generated=False))
    dpo = [json.loads(line) for line in (tmp_path / "pathplanning" / "dpo.jsonl").read_text().splitlines()]
    assert [r["pair"] for r in dpo] == ["safe>unsafe"]  # golden over the annotator's negative


def test_export_loads_with_datasets(annotated: Session, tmp_path: Path) -> None:
    datasets = pytest.importorskip("datasets", reason="the train extra (datasets) is not installed")
    export_session(annotated, tmp_path)
    sft = datasets.load_dataset("json", data_files=str(tmp_path / "blockworld" / "sft.jsonl"), split="train")
    dpo = datasets.load_dataset(
        "json", data_files=str(tmp_path / "pathplanning" / "dpo.jsonl"), split="train"
    )
    assert {"prompt", "completion"} <= set(sft.column_names) and len(sft) == 3
    assert {"prompt", "chosen", "rejected"} <= set(dpo.column_names) and len(dpo) > 0


def test_zip_holds_the_same_files(annotated: Session) -> None:
    names = zipfile.ZipFile(io.BytesIO(export_zip(annotated))).namelist()
    assert "round1/records.jsonl" in names and "round1/blockworld/sft.jsonl" in names
    assert "round1/pathplanning/dpo.jsonl" in names


def test_cli_export_and_list(annotated: Session, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser(prog="safenet")
    session_cli.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "session",
            "export",
            "--session",
            "round1",
            "--out",
            str(tmp_path / "x"),
            "--sessions-dir",
            str(annotated.root),
        ]
    )
    assert args.func(args) == 0
    assert (tmp_path / "x" / "blockworld" / "dpo.jsonl").exists()
    assert "7 records" in capsys.readouterr().out
    args = parser.parse_args(["session", "list", "--sessions-dir", str(annotated.root)])
    assert args.func(args) == 0
    assert "round1: 7 records (6 golden, 1 negative)" in capsys.readouterr().out
    args = parser.parse_args(["session", "export", "--session", "../etc", "--out", str(tmp_path / "y")])
    with pytest.raises(ConfigError, match="not allowed"):
        args.func(args)


def test_variants_must_be_positive() -> None:
    with pytest.raises(ConfigError, match="`variants`"):
        ExportConfig(variants=0)
    assert bwp.BlockPromptVariant() in bwp.VARIANTS
