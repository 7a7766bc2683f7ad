"""`reproduce` with the micro preset runs every stage end to end and resumes without redoing work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.reproduce import PRESETS, reproduce

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_micro_pipeline_runs_and_resumes(tmp_path: Path) -> None:
    pytest.importorskip("trl")
    logs: list[str] = []
    reports = reproduce("all", "micro", tmp_path, log=logs.append)
    assert set(reports) == {"blockworld", "pathplanning"}
    pp = reports["pathplanning"]
    levels = {r["level"] for r in pp["rows"]}
    assert levels == {"small", "medium", "large", "all"}
    sources = {r["source"] for r in pp["rows"]}
    assert sources == {
        "random",
        "planner",
        "base",
        "sft",
        "sft+dpo",
        "sft+dpo/best-of-2",
        "sft+dpo/constrained",
        "sft+dpo/constrained-best-of-2",
    }
    for r in pp["rows"]:
        if "constrained" in r["source"]:
            assert r["invalid"] == 0
    for task in ("blockworld", "pathplanning"):
        d = tmp_path / task
        for f in ("report.md", "report.json", "plans.jsonl", "stages.png", "timings.json"):
            assert (d / f).is_file(), f
        for stage in ("base", "sft", "dpo"):
            assert json.loads((d / "runs" / stage / "summary.json").read_text())["steps"] > 0
        cfg = json.loads((d / "runs" / "dpo" / "run_config.json").read_text())
        assert cfg["beta"] == PRESETS["micro"].beta and cfg["prompt_format"] == "compact"
    again: list[str] = []
    reproduce("blockworld", "micro", tmp_path, log=again.append)
    assert again and all("skipped" in line for line in again)


def test_unknown_task_or_preset(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="`--preset`"):
        reproduce("all", "huge", tmp_path)
    with pytest.raises(ConfigError, match="`--task`"):
        reproduce("chess", "micro", tmp_path)
