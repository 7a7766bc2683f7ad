"""``bench/dpo_study.py``: the study's presets, the copy that makes reproduce resume at DPO, and the
README table, which must be the one its committed report files give."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench

ROOT = Path(__file__).resolve().parents[2]


def test_the_study_presets_change_only_dpo_and_evaluate_greedy() -> None:
    study = load_bench("dpo_study")
    default = study.study_preset("default")
    assert default.shield_sft is None and not default.shielded and not default.constrained
    assert default.dpo_source == "on-policy" and default.dpo_repair == ""
    assert study.study_preset("repaired").dpo_repair == "nearest"
    assert study.study_preset("repaired-canonical").dpo_repair == "canonical"
    assert study.study_preset("shielded").dpo_repair == "shielded"
    assert study.study_preset("ipo").dpo.loss_type == "ipo"
    assert study.study_preset("off-policy").dpo_source == "data"
    for name in study.VARIANTS:  # SFT is the same model in every variant
        assert study.study_preset(name).sft == default.sft and study.study_preset(name).data == default.data


def test_a_variant_starts_from_the_default_runs_sft(tmp_path: Path) -> None:
    study = load_bench("dpo_study")
    src = tmp_path / "default" / "seed-0" / "pathplanning"
    for part in ("data/compact", "model", "runs/base", "runs/sft"):
        (src / part).mkdir(parents=True)
    (src / "runs/sft/summary.json").write_text("{}")
    (src / "runs/dpo_pairs.jsonl").write_text("{}\n")
    stages = {"sft": 1.0, "dpo pairs": 2.0, "dpo": 3.0, "evaluate": 4.0}
    (src / "timings.json").write_text(json.dumps({"machine": {}, "stages_s": stages}))
    same = tmp_path / "ipo" / "seed-0" / "pathplanning"
    study.seed_from_default("ipo", src, same)  # the same pairs recipe: its pairs are reused
    assert (same / "runs/sft/summary.json").is_file() and (same / "runs/dpo_pairs.jsonl").is_file()
    assert json.loads((same / "timings.json").read_text())["stages_s"] == {"sft": 1.0, "dpo pairs": 2.0}
    other = tmp_path / "repaired" / "seed-0" / "pathplanning"
    study.seed_from_default("repaired", src, other)  # other pairs: sampled again
    assert not (other / "runs/dpo_pairs.jsonl").exists()
    assert json.loads((other / "timings.json").read_text())["stages_s"] == {"sft": 1.0}


@pytest.mark.parametrize(
    ("folder", "task"),
    [
        ("dpo-study", "pathplanning"),
        ("dpo-study-shielded", "blockworld"),
        ("dpo-study-shielded", "pathplanning"),
    ],
)
def test_the_readme_shows_the_table_of_the_committed_reports(folder: str, task: str) -> None:
    study = load_bench("dpo_study")
    results = ROOT / "bench" / "results" / folder
    rows = study.table(results, task).splitlines()
    assert len(rows) > 2 + 3  # header, rule and at least one variant's three seeds
    readme = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()
    for row in rows:
        assert row in readme, row
