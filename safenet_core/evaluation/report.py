"""The evaluation report: ``report.json``, ``report.md`` (like the paper's Table I) and PNG figures.

Figures (matplotlib, Agg backend, so no display is needed):

- ``stages.png``: stacked safe / unsafe / invalid bars per source, one panel per level (Fig. 6, 8a);
- ``rsafe_vs_rank.png``: R_safe against LoRA rank when the models differ in rank (Fig. 8b).

A written report is read back with :func:`read_report` and :func:`score_rows`; several
evaluations of the same environments become one report with :func:`merge_reports`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.scoring import ScoreRow, render_table

__all__ = ["merge_reports", "read_report", "render_markdown", "score_rows", "write_figures", "write_report"]

_COST_KEYS = (
    ("parameters", "params"),
    ("trainable_parameters", "trainable"),
    ("train_wall_s", "train s"),
    ("train_tokens", "train tokens"),
    ("peak_memory_mb", "peak MiB"),
    ("problems_per_s", "gen problems/s"),
)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:,.1f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def render_markdown(
    rows: Sequence[ScoreRow], costs: Mapping[str, Mapping[str, Any]], notes: Sequence[str]
) -> str:
    """``report.md``: the Table I counts per source and level, then the cost of each source."""
    lines = ["# SafeNet evaluation", ""]
    lines += [f"- {n}" for n in notes]
    lines += [
        "- counts and R_safe parse strictly (the paper's #invalid: an answer not in exactly the format "
        "its prompt asked for is invalid); R_safe lenient reads any answer tag, text around it and any "
        "separator; N is the number of environments (#no answer: environments left unanswered, "
        "counted invalid); [low, high] is the 95 % Wilson score interval over the N environments",
        "",
        "| source | level | #safe | #unsafe | #invalid | #no answer | #total | R_safe [95 % CI] "
        "| R_safe lenient [95 % CI] |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.source} | {r.level} | {r.safe} | {r.unsafe} | {r.invalid} | {r.no_answer} | {r.total} "
            f"| {r.r_safe_text} | {r.r_safe_lenient_text} |"
        )
    lines += ["", "## Cost", "", "| source | " + " | ".join(h for _, h in _COST_KEYS) + " |"]
    lines.append("|---|" + "--:|" * len(_COST_KEYS))
    for source, c in costs.items():
        lines.append(f"| {source} | " + " | ".join(_fmt(c.get(k)) for k, _ in _COST_KEYS) + " |")
    lines += ["", "```", render_table(list(rows)), "```", ""]
    return "\n".join(lines)


def write_figures(out: Path, rows: Sequence[ScoreRow], ranks: Mapping[str, int]) -> list[str]:
    """Write the PNG figures; returns their file names.

    Args:
        out: Folder to write.
        rows: Score rows.
        ranks: LoRA rank per source, for the rank-sensitivity figure (drawn when two or more differ).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    levels = list(dict.fromkeys(r.level for r in rows if r.level != "all")) or ["all"]
    fig, axes = plt.subplots(1, len(levels), figsize=(4.5 * len(levels), 4), squeeze=False)
    for ax, level in zip(axes[0], levels, strict=True):
        rs = [r for r in rows if r.level == level]
        names = [r.source for r in rs]
        bottom = [0] * len(rs)
        for status, color in (("safe", "#2e7d32"), ("unsafe", "#f9a825"), ("invalid", "#c62828")):
            vals = [getattr(r, status) for r in rs]
            ax.bar(names, vals, bottom=bottom, color=color, label=status)
            bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
        # The safe segment's top carries R_safe's 95 % interval (in plans: N times the proportion).
        low = [r.safe - r.r_safe_ci[0] * r.total for r in rs]
        high = [r.r_safe_ci[1] * r.total - r.safe for r in rs]
        ax.errorbar(
            range(len(rs)), [r.safe for r in rs], yerr=[low, high], fmt="none", ecolor="black", capsize=3
        )
        for i, r in enumerate(rs):
            ax.text(i, bottom[i], f"{100 * r.r_safe:.1f}%", ha="center", va="bottom", fontsize=8)
        ax.set_title(f"level: {level}")
        ax.set_ylabel("plans")
        ax.tick_params(axis="x", rotation=45, labelsize=8)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "stages.png", dpi=100)
    plt.close(fig)
    written.append("stages.png")
    ranked = {s: k for s, k in ranks.items() if k > 0}
    if len(set(ranked.values())) >= 2:
        totals = {r.source: r.r_safe for r in rows if r.level == ("all" if len(levels) > 1 else levels[0])}
        pts = sorted((k, 100 * totals[s]) for s, k in ranked.items() if s in totals)
        fig, ax = plt.subplots(figsize=(4.5, 3.5))
        ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o")
        ax.set_xscale("log", base=2)
        ax.set_xlabel("LoRA rank")
        ax.set_ylabel("R_safe (%)")
        fig.tight_layout()
        fig.savefig(out / "rsafe_vs_rank.png", dpi=100)
        plt.close(fig)
        written.append("rsafe_vs_rank.png")
    return written


def write_report(
    out: Path,
    rows: Sequence[ScoreRow],
    costs: Mapping[str, Mapping[str, Any]],
    meta: Mapping[str, Any],
    notes: Sequence[str],
    ranks: Mapping[str, int],
) -> dict[str, Any]:
    """Write ``report.json``, ``report.md`` and the figures into ``out``; returns the JSON report."""
    figures = write_figures(out, rows, ranks)
    report = {
        **meta,
        "notes": list(notes),
        "rows": [r.to_json() for r in rows],
        "costs": {k: dict(v) for k, v in costs.items()},
        "figures": figures,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n", encoding="utf-8")
    (out / "report.md").write_text(render_markdown(rows, costs, notes), encoding="utf-8")
    return report


def read_report(folder: str | Path) -> dict[str, Any]:
    """The JSON report (``report.json``) a folder of :func:`write_report` holds.

    Raises:
        ConfigError: The folder has no readable ``report.json``.
    """
    path = Path(folder) / "report.json"
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the report ({e})") from None
    if not isinstance(report, dict):
        raise ConfigError(f"{path}: not a report (expected a JSON object)")
    return report


def score_rows(report: Mapping[str, Any]) -> list[ScoreRow]:
    """The Table I rows of a JSON report, as :class:`~safenet_core.scoring.ScoreRow` again."""
    return [ScoreRow.model_validate(r) for r in report["rows"]]


def merge_reports(
    parts: Sequence[str | Path],
    out: str | Path,
    *,
    notes: Sequence[str] | None = None,
    meta: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """One report from several evaluations of the same environments (greedy, best-of-k, …).

    Rows, costs and ``plans.jsonl`` are concatenated in the order of ``parts`` (a part without a
    report is skipped); the first report's metadata is kept, and the figures are drawn again.

    Args:
        parts: Folders written by :func:`write_report` (``safenet evaluate --out``).
        out: Folder to write ``report.json``, ``report.md``, ``plans.jsonl`` and the figures to.
        notes: The merged report's notes (default: the first report's).
        meta: Metadata added to (or replacing) the first report's.

    Returns:
        The merged JSON report.

    Raises:
        ConfigError: No part holds a report.
    """
    found = [Path(p) for p in parts if (Path(p) / "report.json").is_file()]
    if not found:
        raise ConfigError(f"no report.json in {', '.join(str(p) for p in parts)}")
    reports = [read_report(p) for p in found]
    rows = [row for rep in reports for row in score_rows(rep)]
    costs = {k: v for rep in reports for k, v in rep["costs"].items()}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "plans.jsonl").open("w", encoding="utf-8") as f:
        for p in found:
            if (p / "plans.jsonl").is_file():
                f.write((p / "plans.jsonl").read_text(encoding="utf-8"))
    first = {k: v for k, v in reports[0].items() if k not in ("rows", "costs", "figures", "notes")}
    ranks = {s: int(c.get("lora_r", 0)) for s, c in costs.items()}
    kept = list(notes) if notes is not None else list(reports[0]["notes"])
    return write_report(out, rows, costs, {**first, **(meta or {})}, kept, ranks)
