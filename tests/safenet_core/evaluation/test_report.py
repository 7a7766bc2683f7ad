"""The report: R_safe with its 95 % interval everywhere, old reports still load."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from safenet_core.evaluation.report import (
    default_pairs,
    merge_reports,
    read_report,
    render_markdown,
    score_rows,
    write_report,
)
from safenet_core.scoring import ScoreRow
from safenet_core.scoring.stats import wilson_interval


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


def test_default_pairs_stage_against_parent_and_decode_against_greedy() -> None:
    sources = [
        "random",
        "planner",
        "base",
        "sft",
        "sft+dpo",
        "sft+dpo/best-of-8",
        "sft+dpo/constrained",
        "sft+dpo/constrained-best-of-8",
    ]
    assert default_pairs(sources) == [
        ("base", "sft"),
        ("sft", "sft+dpo"),
        ("sft+dpo", "sft+dpo/best-of-8"),
        ("sft+dpo", "sft+dpo/constrained"),
        ("sft+dpo", "sft+dpo/constrained-best-of-8"),
        ("sft+dpo/best-of-8", "sft+dpo/constrained-best-of-8"),
    ]
    # A later stage compares with the stage it extends, not with the one before it.
    assert default_pairs(["pre-trained", "sft", "sft+dpo", "sft+grpo"]) == [
        ("pre-trained", "sft"),
        ("sft", "sft+dpo"),
        ("sft", "sft+grpo"),
    ]
    # --lora-ranks: each rank is its own chain from the base.
    assert default_pairs(["base", "sft_r4", "sft+dpo_r4", "sft_r8", "sft+dpo_r8"]) == [
        ("base", "sft_r4"),
        ("sft_r4", "sft+dpo_r4"),
        ("base", "sft_r8"),
        ("sft_r8", "sft+dpo_r8"),
    ]


def _bw_run(tmp_path: Path) -> tuple[Path, list[str]]:
    """A block-world test file of 12 environments and plans: "sft" safe on 3, "sft+dpo" on all."""
    from safenet_core.datasets import build
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.domains.common import dumps
    from safenet_core.scoring import load_envs
    from safenet_core.tasks import task_of
    from safenet_core.tasks.blockworld import BLOCKWORLD

    build(BLOCKWORLD, BlockWorldDataConfig(seed=5, n_sft=1, n_dpo=1, n_test=12), tmp_path / "bw")
    envs = list(load_envs(tmp_path / "bw" / "test.jsonl").values())
    lines = []
    for i, e in enumerate(envs):
        good = task_of(e).render_answer(task_of(e).solve(e))
        lines.append(dumps({"env_id": e.id, "source": "sft", "output": good if i < 3 else "no idea"}))
        lines.append(dumps({"env_id": e.id, "source": "sft+dpo", "output": good}))
    return tmp_path / "bw" / "test.jsonl", lines


def test_report_compares_stages_on_the_same_environments(tmp_path: Path) -> None:
    from safenet_core.scoring import load_envs, read_plans, score_plans

    env_file, lines = _bw_run(tmp_path)
    out = tmp_path / "eval"
    out.mkdir()
    (out / "plans.jsonl").write_text("\n".join(lines) + "\n", encoding="utf-8")
    rows = score_plans(load_envs(env_file), read_plans(out / "plans.jsonl"))
    report = write_report(out, rows, {}, {"envs": [str(env_file)]}, ["n"], {})
    (cmp,) = report["comparisons"]
    assert (cmp["a"], cmp["b"], cmp["level"]) == ("sft", "sft+dpo", "all")
    assert (cmp["both"], cmp["a_only"], cmp["b_only"], cmp["neither"]) == (3, 0, 9, 0)
    assert cmp["p_value"] == 2 / 2**9 and cmp["verdict"] == "improves"
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## Paired comparisons" in md
    assert "| sft | sft+dpo | all | 12 | 3 | 0 | 9 | 0 | 25.0 → 100.0 % | 0.004 | improves |" in md
    assert read_report(out)["comparisons"] == report["comparisons"]


def test_report_without_its_environment_files_says_so(tmp_path: Path) -> None:
    rows = [ScoreRow(source=s, level="all", safe=3, unsafe=1, invalid=0) for s in ("sft", "sft+dpo")]
    (tmp_path / "plans.jsonl").write_text("", encoding="utf-8")
    report = write_report(tmp_path, rows, {}, {"envs": [str(tmp_path / "gone.jsonl")]}, ["n"], {})
    assert report["comparisons"] == []
    assert any("paired comparisons: not computed" in n and "gone.jsonl" in n for n in report["notes"])


def test_rank_figure_is_one_curve_per_stage_per_level(tmp_path: Path) -> None:
    """Issue 11, defect 7: Fig. 8b joined every level and stage into one zig-zag line."""
    from safenet_core.evaluation.report import rank_series, write_figures

    safe = {"sft_r4": 10, "sft+dpo_r4": 12, "sft_r8": 14, "sft+dpo_r8": 13, "sft+dpo_r8/best-of-8": 16}
    rows, ranks = [], {"base": 0, "random": 0}
    for source, k in safe.items():
        ranks[source] = 4 if "_r4" in source else 8
        for i, level in enumerate(("small", "medium", "large")):
            rows.append(
                ScoreRow(source=source, level=level, safe=k - 2 * i, unsafe=20 - k + 2 * i, invalid=0)
            )
        rows.append(ScoreRow(source=source, level="all", safe=3 * k - 6, unsafe=66 - 3 * k, invalid=0))
    rows += [ScoreRow(source="base", level=lv, safe=1, unsafe=19, invalid=0) for lv in ("small", "all")]
    series = rank_series(rows, ranks)
    assert list(series) == ["small", "medium", "large"]  # a panel per level, not "all" mixed in
    small = series["small"]
    # One curve per stage over rank; the one-rank best-of-8 and the rank-0 base make none.
    assert list(small) == ["sft", "sft+dpo"]
    assert [(k, r) for k, r, _, _ in small["sft"]] == [(4, 10 / 20), (8, 14 / 20)]
    assert [(k, r) for k, r, _, _ in small["sft+dpo"]] == [(4, 12 / 20), (8, 13 / 20)]
    assert [(k, r) for k, r, _, _ in series["large"]["sft"]] == [(4, 6 / 20), (8, 10 / 20)]
    for _, r, lo, hi in small["sft"]:
        assert lo < r < hi
    assert write_figures(tmp_path, rows, ranks) == ["stages.png", "rsafe_vs_rank.png"]
    # The tiny preset: SFT fully trained (rank 0), DPO with LoRA 16: no rank study, no figure.
    tiny = [ScoreRow(source=s, level="all", safe=3, unsafe=1, invalid=0) for s in ("sft", "sft+dpo")]
    assert rank_series(tiny, {"sft": 0, "sft+dpo": 16}) == {}
    (tmp_path / "tiny").mkdir()
    assert write_figures(tmp_path / "tiny", tiny, {"sft": 0, "sft+dpo": 16}) == ["stages.png"]


def test_report_names_the_machine_and_the_stage_times(tmp_path: Path) -> None:
    rows = [ScoreRow(source="sft", level="all", safe=3, unsafe=1, invalid=0, lenient_safe=3)]
    machine = {"cpu": "Fake EPYC 7B13", "cores": 2, "platform": "Linux-6.1"}
    meta = {"envs": [], "machine": machine, "timings_s": {"sft": 2248.0, "dpo": 1375.4}}
    report = write_report(tmp_path, rows, {}, meta, ["n"], {})
    assert report["machine"] == machine
    md = (tmp_path / "report.md").read_text(encoding="utf-8")
    assert "Stages timed on: Fake EPYC 7B13, 2 logical cores (Linux-6.1)" in md
    assert "| sft | 2,248.0 |" in md and "| total | 3,623.4 |" in md
    (tmp_path / "isa").mkdir()
    isa = write_report(
        tmp_path / "isa", rows, {}, {**meta, "machine": {**machine, "vector_isa": "avx2"}}, ["n"], {}
    )
    assert isa["machine"]["vector_isa"] == "avx2"
    md = (tmp_path / "isa" / "report.md").read_text(encoding="utf-8")
    assert "Stages timed on: Fake EPYC 7B13, 2 logical cores, AVX2 kernels (Linux-6.1)" in md


def test_an_old_report_gets_its_comparisons_from_its_plans(tmp_path: Path) -> None:
    from safenet_core.evaluation.report import report_comparisons

    env_file, lines = _bw_run(tmp_path)
    folder = _old_report(
        tmp_path / "old", [_old_row("sft", "all", 3, 0, 9), _old_row("sft+dpo", "all", 12, 0, 0)], {}
    )
    doc = json.loads((folder / "report.json").read_text())
    (folder / "report.json").write_text(json.dumps({**doc, "envs": [str(env_file)]}))
    (folder / "plans.jsonl").write_text("\n".join(lines) + "\n")
    (cmp,) = report_comparisons(folder)
    assert (cmp["a"], cmp["b"], cmp["b_only"], cmp["a_only"], cmp["verdict"]) == (
        "sft",
        "sft+dpo",
        9,
        0,
        "improves",
    )


def test_merge_reuses_the_parts_safe_environments(tmp_path: Path) -> None:
    from safenet_core.domains.common import dumps
    from safenet_core.scoring import load_envs, read_plans, score_plans

    env_file, lines = _bw_run(tmp_path)
    envs = load_envs(env_file)
    ids = list(envs)
    parts = []
    for name, part_lines in (
        ("eval", lines),
        ("best", [dumps({"env_id": e, "source": "sft+dpo/best-of-8", "output": "?"}) for e in ids]),
    ):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "plans.jsonl").write_text("\n".join(part_lines) + "\n", encoding="utf-8")
        rows = score_plans(envs, read_plans(folder / "plans.jsonl"))
        write_report(folder, rows, {}, {"envs": [str(env_file)]}, ["n"], {})
        parts.append(folder)
    safe = json.loads((parts[0] / "safe_envs.json").read_text())["sources"]
    assert safe["sft"] == sorted(ids[:3]) and safe["sft+dpo"] == sorted(ids)
    # The merge takes the parts' verdicts instead of classifying again: edited here, they show.
    safe["sft+dpo"] = sorted(ids[:6])
    (parts[0] / "safe_envs.json").write_text(json.dumps({"sources": safe}))
    merged = merge_reports(parts, tmp_path / "out")
    got = {(c["a"], c["b"]): (c["a_only"], c["b_only"]) for c in merged["comparisons"]}
    assert got == {("sft", "sft+dpo"): (0, 3), ("sft+dpo", "sft+dpo/best-of-8"): (6, 0)}


def test_a_source_whose_answers_are_lost_is_not_compared(tmp_path: Path) -> None:
    env_file, lines = _bw_run(tmp_path)
    out = tmp_path / "eval"
    out.mkdir()
    (out / "plans.jsonl").write_text("\n".join(x for x in lines if '"sft+dpo"' not in x) + "\n")
    rows = [ScoreRow(source=s, level="all", safe=3, unsafe=9, invalid=0) for s in ("sft", "sft+dpo")]
    report = write_report(out, rows, {}, {"envs": [str(env_file)]}, ["n"], {})
    assert report["comparisons"] == []
    assert any("sft+dpo has no answers" in n for n in report["notes"])


def test_markdown_shows_the_shield_intervention_rate_only_for_shielded_sources() -> None:
    rows = [ScoreRow(source="sft/shielded", level="small", safe=10, unsafe=0, invalid=0, lenient_safe=10)]
    costs = {
        "sft": {"problems_per_s": 2.0},
        "sft/shielded": {
            "intervention_rate": {"small": 0.25, "large": None},
            "step_intervention_rate": {"small": 0.125, "large": None},
            "shield": {
                "small": {"steps": 40, "blocked": 10, "unshielded": 0, "plan_steps": 16, "plan_blocked": 2},
                "large": {"steps": 0, "blocked": 0},  # a report written before the per-step count
            },
        },
    }
    md = render_markdown(rows, costs, [])
    assert "## Runtime STL shield" in md
    assert "| sft/shielded | small | 40 | 10 | 25.0 % | 16 | 2 | 12.5 % |" in md
    assert "| sft/shielded | large | 0 | 0 | – | – | – | – |" in md
    assert "| sft | small" not in md.split("## Runtime STL shield")[1].split("## Cost")[0]
    assert "## Runtime STL shield" not in render_markdown(rows, {"sft": {"problems_per_s": 2.0}}, [])


def test_intervention_figure_per_level_of_each_shielded_source(tmp_path: Path) -> None:
    """Issue 13: the intervention rate goes in the figures beside R_safe."""
    from safenet_core.evaluation.report import intervention_series, write_figures

    rows = [
        ScoreRow(source=s, level=lv, safe=5, unsafe=0, invalid=0)
        for s in ("base/shielded", "sft/shielded")
        for lv in ("small", "all")
    ]
    costs = {
        "sft": {"lora_r": 0},  # not shielded: no bar
        "base/shielded": {
            "intervention_rate": {"small": 0.5, "all": 0.4},
            "step_intervention_rate": {"small": 0.75, "all": 0.6},
        },
        # No choice points at "all", and no per-step count (a report written before it).
        "sft/shielded": {"intervention_rate": {"small": 0.1, "all": None}},
    }
    series = intervention_series(costs)
    assert series == {
        "small": [("base/shielded", 0.5, 0.75), ("sft/shielded", 0.1, None)],
        "all": [("base/shielded", 0.4, 0.6)],
    }
    assert write_figures(tmp_path, rows, {}, costs) == ["stages.png", "interventions.png"]
    assert (tmp_path / "interventions.png").stat().st_size > 0
    assert intervention_series({"sft": {"lora_r": 0}}) == {}
    (tmp_path / "none").mkdir()
    assert write_figures(tmp_path / "none", rows, {}, {"sft": {}}) == ["stages.png"]
