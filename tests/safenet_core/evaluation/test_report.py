"""The report: R_safe with its 95 % interval everywhere, old reports still load."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safenet_core.evaluation.report import (
    merge_reports,
    read_report,
    render_markdown,
    score_rows,
    write_report,
)
from safenet_core.evaluation.stats import wilson_interval
from safenet_core.scoring import ScoreRow


def _old_row(source: str, level: str, safe: int, unsafe: int, invalid: int) -> dict[str, Any]:
    """A row as report.json held it before the intervals (commit a43e9ae): counts and ratios only."""
    total = safe + unsafe + invalid
    return {
        "source": source,
        "level": level,
        "safe": safe,
        "unsafe": unsafe,
        "invalid": invalid,
        "no_answer": 0,
        "lenient_safe": safe,
        "lenient_unsafe": unsafe,
        "lenient_invalid": invalid,
        "total": total,
        "r_safe": safe / total,
        "r_safe_lenient": safe / total,
    }


def _old_report(folder: Path, rows: list[dict[str, Any]], costs: dict[str, Any]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    report = {"created": "2026-12-16T00:00:00Z", "envs": [], "notes": ["old"], "rows": rows, "costs": costs}
    (folder / "report.json").write_text(json.dumps(report), encoding="utf-8")
    return folder


def test_markdown_shows_r_safe_with_its_interval() -> None:
    rows = [ScoreRow(source="sft", level="all", safe=338, unsafe=142, invalid=32, lenient_safe=340)]
    md = render_markdown(rows, {}, ["a note"])
    assert "| sft | all | 338 | 142 | 32 | 0 | 512 | 66.0 % [61.8, 70.0] | 66.4 % [62.2, 70.4] |" in md
    assert "95 % Wilson score interval" in md


def test_write_report_json_rows_carry_intervals(tmp_path: Path) -> None:
    rows = [
        ScoreRow(source="sft", level="all", safe=338, unsafe=142, invalid=32, lenient_safe=338),
        ScoreRow(source="sft+dpo", level="all", safe=327, unsafe=143, invalid=42, lenient_safe=327),
    ]
    report = write_report(tmp_path, rows, {}, {"envs": []}, ["n"], {})
    again = read_report(tmp_path)
    assert again["rows"] == report["rows"]
    assert again["rows"][1]["r_safe_ci"] == list(wilson_interval(327, 512))
    assert (tmp_path / "stages.png").is_file()


def test_old_reports_without_intervals_load_and_merge(tmp_path: Path) -> None:
    greedy = _old_report(tmp_path / "eval", [_old_row("sft", "all", 351, 118, 43)], {"sft": {"lora_r": 0}})
    best = _old_report(
        tmp_path / "best", [_old_row("sft/best-of-8", "all", 429, 60, 23)], {"sft/best-of-8": {"lora_r": 0}}
    )
    (row,) = score_rows(read_report(greedy))
    assert row.r_safe_ci == wilson_interval(351, 512)
    merged = merge_reports([greedy, best], tmp_path / "out")
    assert [r["r_safe_ci"] for r in merged["rows"]] == [
        list(wilson_interval(351, 512)),
        list(wilson_interval(429, 512)),
    ]
    md = (tmp_path / "out" / "report.md").read_text(encoding="utf-8")
    assert "68.6 % [64.4, 72.4]" in md
