"""Several seeds: one run per seed into ``OUT/seed-<N>/``, then R_safe over the seeds.

:func:`reproduce_seeds` runs the seeds in turn and :func:`aggregate_seeds` writes
``OUT/<task>/seeds.json`` and ``seeds.md`` (:func:`render_seeds`): R_safe per stage as mean and
spread over the seeds, with every seed's value and 95 % interval, each seed's paired
comparisons, stage times and machine.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.progress import Log
from safenet_core.reproduce.machine import cpu_text, machine_info, read_timings
from safenet_core.reproduce.parallel import reproduce
from safenet_core.reproduce.report import pct
from safenet_core.scoring.stats import format_p

__all__ = ["aggregate_seeds", "render_seeds", "reproduce_seeds", "seed_folder"]


def seed_folder(out: Path, seed: int) -> Path:
    """The folder of one seed's run: ``OUT/seed-<N>``."""
    return out / f"seed-{seed}"


def aggregate_seeds(
    task: str, out: str | Path, seeds: Sequence[int], *, preset: str | None = None
) -> dict[str, Any]:
    """R_safe over seeds for one task: read ``OUT/seed-<N>/<task>/`` and write ``OUT/<task>/seeds.*``.

    Per source (stage and decoding) and level: the mean, min, max and sample standard deviation
    of R_safe over the seeds (strict parsing), and each seed's counts, R_safe and 95 % Wilson
    interval; each seed's paired comparisons (flips each way, McNemar p, verdict); per seed the
    stage times and the machine that timed them. The intervals come from
    the counts, so reports written before they existed aggregate too. Nothing in the seed
    folders is written.

    Args:
        task: A registered task's name.
        out: The folder holding ``seed-<N>/``.
        seeds: The seeds, in the order to show.
        preset: The preset's name, for the title.

    Returns:
        The JSON written to ``OUT/<task>/seeds.json``.

    Raises:
        ConfigError: A seed's folder has no report.
    """
    out = Path(out)
    runs = _read_seed_runs(task, out, seeds)
    doc = {
        "task": task,
        "preset": preset,
        "seeds": list(seeds),
        "folders": {str(seed): str(seed_folder(out, seed) / task) for seed in seeds},
        "rows": _rows_over_seeds(runs.rows),
        "comparisons": [
            {"a": a, "b": b, "level": lv, "per_seed": v} for (a, b, lv), v in runs.compared.items()
        ],
        "timings_s": runs.timings,
        "machines": runs.machines,
        "aggregated_on": machine_info(),
    }
    dest = out / task
    dest.mkdir(parents=True, exist_ok=True)
    (dest / "seeds.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    (dest / "seeds.md").write_text(render_seeds(doc), encoding="utf-8")
    return doc


@dataclass
class _SeedRuns:
    """What :func:`aggregate_seeds` reads of each seed's run, by seed."""

    rows: dict[int, list[Any]] = field(default_factory=dict)
    timings: dict[str, dict[str, float]] = field(default_factory=dict)
    machines: dict[str, dict[str, Any] | None] = field(default_factory=dict)
    compared: dict[tuple[str, str, str], dict[str, dict[str, Any]]] = field(default_factory=dict)


def _read_seed_runs(task: str, out: Path, seeds: Sequence[int]) -> _SeedRuns:
    """Each seed's score rows, stage times, machine and paired comparisons (nothing is written)."""
    from safenet_core.evaluation.report import read_report, report_comparisons, score_rows

    runs = _SeedRuns()
    for seed in seeds:
        folder = seed_folder(out, seed) / task
        if not (folder / "report.json").is_file():
            raise ConfigError(
                f"{folder}: no report.json; run `safenet reproduce --task {task} --seed {seed} --out "
                f"{seed_folder(out, seed)}` (or --seeds) first"
            )
        report = read_report(folder)
        runs.rows[seed] = score_rows(report)
        stages, machine = read_timings(folder / "timings.json")
        runs.timings[str(seed)] = stages or dict(report.get("timings_s", {}))
        runs.machines[str(seed)] = machine or report.get("machine")
        for c in report_comparisons(folder):
            key = (c["a"], c["b"], c["level"])
            runs.compared.setdefault(key, {})[str(seed)] = {
                k: c[k] for k in ("a_only", "b_only", "n", "p_value", "verdict")
            }
    return runs


def _rows_over_seeds(per_seed: Mapping[int, list[Any]]) -> list[dict[str, Any]]:
    """Per source and level: R_safe's mean, range and sample std over the seeds, and each seed's."""
    keys = list(dict.fromkeys((r.source, r.level) for rows in per_seed.values() for r in rows))
    table = []
    for source, level in keys:
        got = [
            (seed, r)
            for seed, rows in per_seed.items()
            for r in rows
            if (r.source, r.level) == (source, level)
        ]
        values = [r.r_safe for _, r in got]
        table.append(
            {
                "source": source,
                "level": level,
                "n_seeds": len(got),
                "mean": statistics.fmean(values),
                "min": min(values),
                "max": max(values),
                "std": statistics.stdev(values) if len(values) > 1 else None,
                "lenient_mean": statistics.fmean(r.r_safe_lenient for _, r in got),
                "per_seed": [
                    {
                        "seed": seed,
                        "safe": r.safe,
                        "total": r.total,
                        "r_safe": r.r_safe,
                        "r_safe_ci": list(r.r_safe_ci),
                        "r_safe_lenient": r.r_safe_lenient,
                    }
                    for seed, r in got
                ],
            }
        )
    return table


def render_seeds(doc: Mapping[str, Any]) -> str:
    """``seeds.md``: R_safe per stage as mean ± sample std and min–max over the seeds, each seed's
    value with its 95 % interval, then the stage times and the CPU of each seed.

    Args:
        doc: The JSON of :func:`aggregate_seeds`.
    """
    seeds = [str(s) for s in doc["seeds"]]
    title = f"# {doc['task']}: R_safe over seeds {', '.join(seeds)}"
    if doc.get("preset"):
        title += f" (preset {doc['preset']})"
    lines = [
        title,
        "",
        "- one full run per seed (data, training and evaluation all seeded by it), in "
        + ", ".join(f"`{f}`" for f in doc["folders"].values()),
        "- R_safe strict (the paper's #invalid), in %: mean ± sample standard deviation over the seeds "
        "and the range min–max; each seed's value is followed by its 95 % Wilson interval over the "
        "environments, which is the spread one seed's test set alone allows",
        "",
        "| source | level | mean ± std | min–max | " + " | ".join(f"seed {s}" for s in seeds) + " |",
        "|---|---|--:|--:|" + "--:|" * len(seeds),
    ]
    lines += _r_safe_lines(doc, seeds)
    if doc.get("comparisons"):
        lines += _comparison_lines(doc, seeds)
    lines += _timing_lines(doc, seeds)
    return "\n".join(lines)


def _r_safe_lines(doc: Mapping[str, Any], seeds: Sequence[str]) -> list[str]:
    """The R_safe table's rows: mean ± std, min–max, and each seed's value with its interval."""
    lines: list[str] = []
    for row in doc["rows"]:
        by_seed = {str(p["seed"]): p for p in row["per_seed"]}
        std = "–" if row["std"] is None else pct(row["std"])
        cells = []
        for s in seeds:
            p = by_seed.get(s)
            cells.append(
                "–"
                if p is None
                else f"{pct(p['r_safe'])} [{pct(p['r_safe_ci'][0])}, {pct(p['r_safe_ci'][1])}]"
            )
        lines.append(
            f"| {row['source']} | {row['level']} | {pct(row['mean'])} ± {std} "
            f"| {pct(row['min'])}–{pct(row['max'])} | " + " | ".join(cells) + " |"
        )
    return lines


def _comparison_lines(doc: Mapping[str, Any], seeds: Sequence[str]) -> list[str]:
    """The section of each seed's paired comparisons (flips each way, McNemar p, verdict)."""
    lines = [
        "",
        "## Paired comparisons per seed",
        "",
        "Within each seed, a and b answered the same environments: +k / −j are the environments "
        "that became safe / stopped being safe from a to b, p the exact McNemar test, and the "
        "verdict 'improves' or 'worsens' only where p < 0.05. A finding holds when every seed "
        "agrees.",
        "",
        "| a | b | level | " + " | ".join(f"seed {s}" for s in seeds) + " |",
        "|---|---|---|" + "---|" * len(seeds),
    ]
    for c in doc["comparisons"]:
        cells = []
        for s in seeds:
            p = c["per_seed"].get(s)
            cells.append(
                "–"
                if p is None
                else f"+{p['b_only']} / −{p['a_only']}, p {format_p(p['p_value'])}: {p['verdict']}"
            )
        lines.append(f"| {c['a']} | {c['b']} | {c['level']} | " + " | ".join(cells) + " |")
    return lines


def _timing_lines(doc: Mapping[str, Any], seeds: Sequence[str]) -> list[str]:
    """The section of stage times per seed, their totals and each seed's CPU."""
    stages = list(dict.fromkeys(k for t in doc["timings_s"].values() for k in t))
    lines = [
        "",
        "## Stage times (s) and machine per seed",
        "",
        "| stage | " + " | ".join(f"seed {s}" for s in seeds) + " |",
        "|---|" + "--:|" * len(seeds),
    ]
    for stage in stages:
        vals = [doc["timings_s"].get(s, {}).get(stage) for s in seeds]
        lines.append(f"| {stage} | " + " | ".join("–" if v is None else f"{v:,.1f}" for v in vals) + " |")
    totals = [sum(doc["timings_s"].get(s, {}).values()) for s in seeds]
    lines.append("| total | " + " | ".join(f"{v:,.1f}" for v in totals) + " |")
    lines.append("| CPU | " + " | ".join(cpu_text(doc["machines"].get(s)) for s in seeds) + " |")
    lines += ["", f"Aggregated on {cpu_text(doc.get('aggregated_on'))}.", ""]
    return lines


def reproduce_seeds(
    task: str,
    preset: str,
    out: str | Path,
    seeds: Sequence[int],
    *,
    lora_ranks: Sequence[int] | None = None,
    jobs: int | None = None,
    model: str | None = None,
    dpo_loss_type: str | None = None,
    dpo_repair: str | None = None,
    shielded: bool | None = None,
    log: Log = print,
) -> dict[str, dict[str, Any]]:
    """:func:`reproduce` once per seed into ``OUT/seed-<N>``, in turn, then :func:`aggregate_seeds`.

    Each seed's folder is what ``reproduce --seed N --out OUT/seed-<N>`` writes, so finished
    stages (and finished seeds) are skipped: the command resumes, and aggregates runs made one
    seed at a time without training again.

    Args:
        task: As for :func:`reproduce` (one task, several, or ``all``).
        preset: A key of :data:`PRESETS`.
        out: Folder of the seed folders and of ``OUT/<task>/seeds.json`` / ``seeds.md``.
        seeds: Distinct seeds.
        lora_ranks: See :func:`reproduce_task`.
        jobs: See :func:`reproduce`.
        model: See :func:`reproduce`.
        dpo_loss_type: See :func:`reproduce`.
        dpo_repair: See :func:`reproduce`.
        shielded: See :func:`reproduce`.
        log: Where progress lines go.

    Returns:
        ``task → seeds.json`` contents.

    Raises:
        ConfigError: No seeds, a repeated or negative seed, or what :func:`reproduce` raises.
    """
    if not seeds:
        raise ConfigError("`--seeds` must list at least one seed")
    if len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ConfigError(f"`--seeds` must be distinct seeds >= 0, got {', '.join(map(str, seeds))}")
    out = Path(out)
    tasks: list[str] = []
    for i, seed in enumerate(seeds, 1):
        log(f"seed {seed} ({i} of {len(seeds)}) into {seed_folder(out, seed)}")
        reports = reproduce(
            task,
            preset,
            seed_folder(out, seed),
            lora_ranks=lora_ranks,
            seed=seed,
            jobs=jobs,
            model=model,
            dpo_loss_type=dpo_loss_type,
            dpo_repair=dpo_repair,
            shielded=shielded,
            log=log,
        )
        tasks = list(reports)
    done = {}
    for t in tasks:
        done[t] = aggregate_seeds(t, out, seeds, preset=preset)
        log(f"[{t}] R_safe over seeds {', '.join(map(str, seeds))}: {out / t / 'seeds.md'}")
    return done
