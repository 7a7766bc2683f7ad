"""The evaluation report: ``report.json``, ``report.md`` (like the paper's Table I) and PNG figures.

Figures (matplotlib, Agg backend, so no display is needed):

- ``stages.png``: stacked safe / unsafe / invalid bars per source, one panel per level (Fig. 6, 8a);
- ``rsafe_vs_rank.png``: R_safe against LoRA rank, one curve per stage and one panel per level,
  when ``reproduce --lora-ranks`` trained the stages at several ranks (Fig. 8b, :func:`rank_series`).

Every R_safe carries its 95 % Wilson interval (:mod:`safenet_core.scoring.stats`), and stage
against stage (base → SFT → SFT+DPO, greedy → each other decoding of one model) is a paired
comparison over the same environments: the flips each way and an exact McNemar p-value
(:func:`default_pairs`, :func:`paired_comparisons`).

A written report is read back with :func:`read_report` and :func:`score_rows`; several
evaluations of the same environments become one report with :func:`merge_reports`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.scoring import (
    Env,
    ScoreRow,
    classify_plans,
    load_envs,
    read_plans,
    render_table,
    safe_by_source,
)
from safenet_core.scoring.stats import compare_paired, format_p
from safenet_core.tasks import all_levels

__all__ = [
    "BASELINES",
    "default_pairs",
    "intervention_series",
    "merge_reports",
    "paired_comparisons",
    "rank_series",
    "read_report",
    "render_comparisons",
    "render_markdown",
    "report_comparisons",
    "score_rows",
    "write_figures",
    "write_report",
]

BASELINES = ("random", "planner")
"""Sources :func:`~safenet_core.evaluation.evaluate.evaluate` writes besides the models; they are
no stage of training, so :func:`default_pairs` leaves them out."""

_RANK_SUFFIX = re.compile(r"^(?P<stem>.*?)(?P<rank>_r\d+)?$")

_COST_KEYS = (
    ("parameters", "params"),
    ("trainable_parameters", "trainable"),
    ("train_wall_s", "train s"),
    ("train_tokens", "train tokens"),
    ("peak_memory_mb", "peak MiB"),
    ("problems_per_s", "gen problems/s"),
    ("cut", "cut by cap"),
)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:,.1f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)


def _stem_rank(label: str) -> tuple[str, str]:
    """``sft+dpo_r8`` → ``("sft+dpo", "_r8")``: the stage and the ``--lora-ranks`` suffix."""
    m = _RANK_SUFFIX.match(label)
    assert m is not None  # the pattern matches every string
    return m["stem"], m["rank"] or ""


def default_pairs(sources: Sequence[str]) -> list[tuple[str, str]]:
    """The comparisons a report makes, ``(a, b)`` read "from a to b", for sources in stage order.

    - Stage against its parent: a greedy source (no ``/``) that extends an earlier one by
      ``+`` (``sft+dpo`` extends ``sft``, ``sft+grpo`` too) is compared with the longest such
      one; any other stage with the stage before it (``sft`` with ``base`` or
      ``pre-trained``). Rank suffixes (``sft_r8``) stay within their rank; a stage without one
      (the base) precedes every rank.
    - Each other decoding with greedy decoding of the same model (``sft+dpo`` →
      ``sft+dpo/best-of-8``), and a decoding with the one it adds to
      (``…/best-of-8`` → ``…/constrained-best-of-8``).

    The baselines (:data:`BASELINES`) are no stage and are left out.

    Args:
        sources: Source names in the order the stages ran (a report's row order).
    """
    names = [s for s in dict.fromkeys(sources) if s not in BASELINES]
    stages = [s for s in names if "/" not in s]
    pairs: list[tuple[str, str]] = []
    for i, label in enumerate(stages):
        stem, rank = _stem_rank(label)
        earlier = [c for c in stages[:i] if _stem_rank(c)[1] in ("", rank)]
        if not earlier:
            continue
        parents = [c for c in earlier if stem.startswith(_stem_rank(c)[0] + "+")]
        parent = max(parents, key=lambda c: len(_stem_rank(c)[0])) if parents else earlier[-1]
        pairs.append((parent, label))
    present = set(names)
    for source in names:
        if "/" not in source:
            continue
        label, decode = source.split("/", 1)
        if label in present:
            pairs.append((label, source))
        for other in names:
            if (
                other.startswith(label + "/")
                and other != source
                and decode.endswith("-" + other.split("/", 1)[1])
            ):
                pairs.append((other, source))
    return pairs


def _level_order(levels: set[str]) -> list[str]:
    known = [lv for lv in all_levels() if lv != "all"]
    ordered = sorted(levels, key=lambda lv: (known.index(lv) if lv in known else len(known), lv))
    return [*ordered, "all"] if len(ordered) > 1 else ordered


def paired_comparisons(
    envs: Mapping[str, Env],
    safe: Mapping[str, Mapping[str, bool]],
    pairs: Sequence[tuple[str, str]],
    *,
    alpha: float = 0.05,
) -> list[dict[str, Any]]:
    """Each pair compared per level (and over all levels when there are several).

    Args:
        envs: Environments by id (their ``level`` groups the comparisons).
        safe: ``source → env_id → safe`` over every environment
            (:func:`~safenet_core.scoring.safe_by_source`).
        pairs: ``(a, b)`` source names; a pair naming a source not in ``safe`` is an error.
        alpha: Significance level of the verdicts.

    Returns:
        JSON-ready dicts: ``a``, ``b``, ``level`` and
        :meth:`~safenet_core.scoring.stats.PairedComparison.to_json`'s fields.

    Raises:
        ConfigError: A pair names an unknown source.
    """
    for a, b in pairs:
        for name in (a, b):
            if name not in safe:
                known = ", ".join(map(repr, safe))
                raise ConfigError(f"source {name!r} has no answers here (the sources are {known})")
    out: list[dict[str, Any]] = []
    for a, b in pairs:
        for level in _level_order({e.level for e in envs.values()}):
            ids = [i for i, e in envs.items() if level in ("all", e.level)]
            cmp = compare_paired({i: safe[a][i] for i in ids}, {i: safe[b][i] for i in ids}, alpha=alpha)
            out.append({"a": a, "b": b, "level": level, **cmp.to_json()})
    return out


def _comparisons_from_files(
    out: Path,
    meta: Mapping[str, Any],
    rows: Sequence[ScoreRow],
    known: Mapping[str, Sequence[str]] | None = None,
) -> tuple[list[dict[str, Any]], str | None]:
    """The default comparisons of the plans beside a report; or none and why.

    Only the sources in a pair are classified (not the baselines), and not those ``known``
    already gives (source → ids of its safe environments, from the parts of a merge). The safe
    ids are written to ``out/safe_envs.json`` for the next merge.
    """
    pairs = default_pairs([r.source for r in rows])
    if not pairs:
        return [], None
    plans, env_files = out / "plans.jsonl", [Path(p) for p in meta.get("envs", ())]
    missing = [p for p in (plans, *env_files) if not p.is_file()]
    if not env_files or missing:
        why = f"{missing[0]} is missing" if missing else "the report names no environment files"
        return [], f"paired comparisons: not computed ({why})"
    envs: dict[str, Env] = {}
    for f in env_files:
        for env_id, env in load_envs(f).items():
            envs.setdefault(env_id, env)
    needed = {s for pair in pairs for s in pair}
    reuse = {s: set(ids) for s, ids in (known or {}).items() if s in needed}
    todo = needed - reuse.keys()
    wanted = ((i, row) for i, row in read_plans(plans) if row.source in todo)
    safe = safe_by_source(envs, classify_plans(envs, wanted, plans_name=str(plans)))
    safe |= {s: {env_id: env_id in ids for env_id in envs} for s, ids in reuse.items()}
    safe_ids = {s: sorted(i for i, ok in by_env.items() if ok) for s, by_env in safe.items()}
    (out / "safe_envs.json").write_text(json.dumps({"sources": safe_ids}, indent=1) + "\n", encoding="utf-8")
    # A source with a row but no answers in plans.jsonl (a part's plans were lost): no pairs.
    absent = sorted(needed - safe.keys())
    kept = [(a, b) for a, b in pairs if a in safe and b in safe]
    note = f"paired comparisons: {', '.join(absent)} has no answers in {plans}" if absent else None
    return paired_comparisons(envs, safe, kept), note


def _read_safe_envs(folder: Path) -> dict[str, list[str]]:
    """``safe_envs.json`` of a report folder (empty when absent or unreadable: classify again)."""
    try:
        doc = json.loads((folder / "safe_envs.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return {}
    sources = doc.get("sources") if isinstance(doc, dict) else None
    return (
        {str(k): list(v) for k, v in sources.items() if isinstance(v, list)}
        if isinstance(sources, dict)
        else {}
    )


def report_comparisons(folder: str | Path) -> list[dict[str, Any]]:
    """The paired comparisons of a written report: its own, or (a report written before they
    existed) computed from the ``plans.jsonl`` beside it and the environment files it names.

    Args:
        folder: A folder of :func:`write_report`.

    Returns:
        The comparisons; empty when the report has none and its files are gone.
    """
    report = read_report(folder)
    if "comparisons" in report:
        return list(report["comparisons"])
    return _comparisons_from_files(Path(folder), report, score_rows(report))[0]


_COMPARISON_HEAD = (
    "a",
    "b",
    "level",
    "N",
    "both safe",
    "safe only in a",
    "safe only in b",
    "neither",
    "R_safe a → b",
    "McNemar p",
    "verdict (a → b)",
)


def _comparison_cells(c: Mapping[str, Any]) -> tuple[str, ...]:
    return (
        str(c["a"]),
        str(c["b"]),
        str(c["level"]),
        str(c["n"]),
        str(c["both"]),
        str(c["a_only"]),
        str(c["b_only"]),
        str(c["neither"]),
        f"{100 * c['r_safe_a']:.1f} → {100 * c['r_safe_b']:.1f} %",
        format_p(float(c["p_value"])),
        str(c["verdict"]),
    )


def render_comparisons(comparisons: Sequence[Mapping[str, Any]]) -> str:
    """A plain-text table of :func:`paired_comparisons` (for the terminal).

    Args:
        comparisons: Dicts from :func:`paired_comparisons`.
    """
    body = [_comparison_cells(c) for c in comparisons]
    widths = [max(len(x) for x in col) for col in zip(_COMPARISON_HEAD, *body, strict=True)]
    lines = [
        "  ".join(
            c.ljust(w) if i < 3 or i == 10 else c.rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in (_COMPARISON_HEAD, *body)
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(line.rstrip() for line in lines)


def _comparisons_markdown(comparisons: Sequence[Mapping[str, Any]]) -> list[str]:
    alpha = comparisons[0]["alpha"] if comparisons else 0.05
    lines = [
        "## Paired comparisons",
        "",
        "Each pair answered the same environments, so only the environments that flipped carry "
        "evidence: 'safe only in a' / 'safe only in b' count them (strict parsing; an unanswered "
        "environment is not safe) and p is the exact two-sided McNemar test on those flips. The "
        f"verdict reads from a to b: 'improves' or 'worsens' only where p < {alpha}, else 'no "
        "measurable difference'.",
        "",
        "| " + " | ".join(_COMPARISON_HEAD) + " |",
        "|---|---|---|" + "--:|" * 7 + "---|",
    ]
    lines += ["| " + " | ".join(_comparison_cells(c)) + " |" for c in comparisons]
    return [*lines, ""]


def _machine_markdown(machine: Mapping[str, Any] | None, timings: Mapping[str, float]) -> list[str]:
    cpu = "not recorded"
    if machine:
        cpu = f"{machine.get('cpu', 'unknown')}, {machine.get('cores', '?')} logical cores"
        if machine.get("vector_isa"):
            cpu += f", {machine['vector_isa'].upper()} kernels"
        if machine.get("platform"):
            cpu += f" ({machine['platform']})"
    lines = [
        "## Machine and stage times",
        "",
        f"Stages timed on: {cpu}. Times and, on another CPU, even the counts differ: budgets hold "
        "per machine.",
        "",
    ]
    if timings:
        lines += ["| stage | seconds |", "|---|--:|"]
        lines += [f"| {k} | {_fmt(float(v))} |" for k, v in timings.items()]
        lines += [f"| total | {_fmt(float(sum(timings.values())))} |", ""]
    return lines


def render_markdown(
    rows: Sequence[ScoreRow],
    costs: Mapping[str, Mapping[str, Any]],
    notes: Sequence[str],
    *,
    comparisons: Sequence[Mapping[str, Any]] = (),
    machine: Mapping[str, Any] | None = None,
    timings: Mapping[str, float] | None = None,
    dpo_diagnostics: Mapping[str, Mapping[str, Any]] | None = None,
) -> str:
    """``report.md``: the Table I counts per source and level, the paired comparisons, then the
    cost of each source.

    Args:
        rows: Score rows.
        costs: Cost per source.
        notes: Bullet lines under the title.
        comparisons: From :func:`paired_comparisons` (none: no section).
        machine: The machine that timed the stages (``cpu``, ``cores``, ``platform``).
        timings: Seconds per stage; with ``machine``, a "Machine and stage times" section.
        dpo_diagnostics: Each DPO stage's ``dpo_diagnostics.json``
            (:mod:`~safenet_core.training.diagnostics`); a "DPO diagnostics" section.
    """
    lines = ["# SafeNet evaluation", ""]
    lines += [f"- {n}" for n in notes]
    lines += [
        "- counts and R_safe parse strictly (the paper's #invalid: an answer not in exactly the format "
        "its prompt asked for is invalid); R_safe lenient reads any answer tag, text around it and any "
        "separator; N is the number of environments (#no answer: environments left unanswered, "
        "counted invalid); each R_safe is followed by its 95 % Wilson score interval [low, high] over "
        "the N environments; an answer that reached its token cap without ending is among #invalid "
        'and counted apart as *cut by cap* in the Cost table (plans.jsonl marks it `"cut": true`)',
        "",
        "| source | level | #safe | #unsafe | #invalid | #no answer | #total | R_safe | R_safe lenient |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.source} | {r.level} | {r.safe} | {r.unsafe} | {r.invalid} | {r.no_answer} | {r.total} "
            f"| {r.r_safe_text} | {r.r_safe_lenient_text} |"
        )
    lines.append("")
    if comparisons:
        lines += _comparisons_markdown(comparisons)
    lines += _shield_markdown(costs)
    if dpo_diagnostics:
        lines += _diagnostics_markdown(dpo_diagnostics)
    if machine or timings:
        lines += _machine_markdown(machine, timings or {})
    lines += ["## Cost", "", "| source | " + " | ".join(h for _, h in _COST_KEYS) + " |"]
    lines.append("|---|" + "--:|" * len(_COST_KEYS))
    for source, c in costs.items():
        lines.append(f"| {source} | " + " | ".join(_fmt(c.get(k)) for k, _ in _COST_KEYS) + " |")
    lines += ["", "```", render_table(list(rows)), "```", ""]
    return "\n".join(lines)


def _diagnostics_markdown(docs: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The DPO diagnostics of each DPO stage: pairs held out and trained on, training environments."""

    def num(v: Any, fmt: str = ".3f") -> str:
        return "–" if v is None else format(v, fmt)

    lines = [
        "## DPO diagnostics",
        "",
        "Measured by each DPO stage (`runs/dpo*/dpo_diagnostics.json`) on pairs of environments held out "
        "of its training and on a sample of its training pairs. *Preference accuracy*: the share of pairs "
        "whose chosen answer the policy finds likelier than the rejected one (per answer), before → "
        "after. *Margin* and *reward accuracy*: DPO's implicit reward β·(log π − log π_ref) of chosen "
        "minus rejected, its mean and the share above 0 (both 0 before: the policy is the reference "
        "then). *Δ log p*: the change of the mean log-probability of the chosen / rejected answers per "
        "answer (and per token); **both fall** marks DPO's known failure of lowering the chosen answers "
        "with the rejected. *KL*: KL(π ‖ π_ref) per token along the chosen answers.",
        "",
        "| stage | pairs | n | preference accuracy | margin | reward accuracy | Δ log p chosen / rejected "
        "| per token | KL per token |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for stage, doc in docs.items():
        for name, s in doc.get("pairs", {}).items():
            b, a, ch = s["before"], s["after"], s["change"]
            fall = " **both fall**" if ch.get("both_fall") else ""
            lines.append(
                f"| {stage} | {name} | {s['n']} | {num(b['preference_accuracy'], '.2f')} → "
                f"{num(a['preference_accuracy'], '.2f')} | {num(a['reward_margin'])} | "
                f"{num(a['reward_accuracy'], '.2f')} | "
                f"{ch['chosen_logp']:+.3f} / {ch['rejected_logp']:+.3f}{fall} "
                f"| {ch['chosen_logp_per_token']:+.4f} / {ch['rejected_logp_per_token']:+.4f} "
                f"| {num(a['kl_per_token'], '.4f')} |"
            )
    envs = {stage: doc["training_envs"] for stage, doc in docs.items() if doc.get("training_envs")}
    if envs:
        lines += [
            "",
            "Greedy answers on a sample of each stage's own D_DPO training environments (strict parsing), "
            "before and after DPO; p is the exact McNemar test on the environments that flipped. If DPO "
            "cannot move its own training environments, the cause is the optimisation, not generalisation.",
            "",
            "| stage | environments | safe before | safe after | became safe | stopped being safe | p |",
            "|---|--:|--:|--:|--:|--:|--:|",
        ]
        for stage, e in envs.items():
            lines.append(
                f"| {stage} | {e['n']} | {e['before']['safe']} | {e['after']['safe']} | {e['became_safe']} "
                f"| {e['stopped_safe']} | {format_p(e['p_value'])} |"
            )
    return [*lines, ""]


def _shield_markdown(costs: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The runtime shield's intervention rate per shielded source and level (none: no section)."""
    shielded = {s: c for s, c in costs.items() if c.get("intervention_rate")}
    if not shielded:
        return []
    lines = [
        "## Runtime STL shield",
        "",
        "A choice point is a token where the answer grammar allows more than one; the intervention "
        "rate is the share of choice points at which the model's own top choice was blocked because "
        "no safe plan could follow it (how much safety the shield added, not the model). Per token it "
        "depends on the tokenizer; per plan step (a block placed, a cell moved, the plan's end) a step "
        "is intervened when a choice inside it was blocked, which compares across tokenizers.",
        "",
        "| source | level | choice points | blocked | per token | plan steps | intervened | per step |",
        "|---|---|--:|--:|--:|--:|--:|--:|",
    ]

    def pct(rate: Any) -> str:
        return "–" if rate is None else f"{100 * rate:.1f} %"

    for source, c in shielded.items():
        per_step = c.get("step_intervention_rate") or {}
        for level, rate in c["intervention_rate"].items():
            n = c.get("shield", {}).get(level, {})
            lines.append(
                f"| {source} | {level} | {n.get('steps', '–')} | {n.get('blocked', '–')} | {pct(rate)} "
                f"| {n.get('plan_steps', '–')} | {n.get('plan_blocked', '–')} | {pct(per_step.get(level))} |"
            )
    return [*lines, ""]


def rank_series(
    rows: Sequence[ScoreRow], ranks: Mapping[str, int]
) -> dict[str, dict[str, list[tuple[int, float, float, float]]]]:
    """The data of ``rsafe_vs_rank.png`` (Fig. 8b): per level, one curve per stage over LoRA rank.

    A source trained at rank r by ``reproduce --lora-ranks`` is named ``<stage>_r<r>`` (with
    ``/<decoding>`` after it for other decodings); its stage is the name without ``_r<r>``
    (``sft+dpo_r8/best-of-8`` → ``sft+dpo/best-of-8``). Only stages with two or more ranks make
    a curve. The levels are the task's (without ``all`` when there are several: the paper
    plots the small level), each a panel.

    Args:
        rows: Score rows.
        ranks: LoRA rank per source (0: not LoRA).

    Returns:
        ``level → stage → [(rank, R_safe, CI low, CI high), …]`` sorted by rank; empty when no
        stage has two ranks.
    """
    levels = list(dict.fromkeys(r.level for r in rows if r.level != "all")) or ["all"]
    out: dict[str, dict[str, list[tuple[int, float, float, float]]]] = {}
    for level in levels:
        stages: dict[str, list[tuple[int, float, float, float]]] = {}
        for r in rows:
            k = ranks.get(r.source, 0)
            label, slash, decode = r.source.partition("/")
            if r.level != level or k <= 0 or not label.endswith(f"_r{k}"):
                continue
            stage = label[: -len(f"_r{k}")] + slash + decode
            stages.setdefault(stage, []).append((k, r.r_safe, *r.r_safe_ci))
        curves = {st: sorted(pts) for st, pts in stages.items() if len({p[0] for p in pts}) >= 2}
        if curves:
            out[level] = curves
    return out


def intervention_series(
    costs: Mapping[str, Mapping[str, Any]],
) -> dict[str, list[tuple[str, float, float | None]]]:
    """The shield's intervention rates per level, ``level → [(source, per token, per step), …]``.

    In source order; only shielded sources with choice points at a level appear (``{}``: nothing
    was shielded). The per-step rate is ``None`` for reports written before it was counted.
    """
    series: dict[str, list[tuple[str, float, float | None]]] = {}
    for source, c in costs.items():
        per_step = c.get("step_intervention_rate") or {}
        for level, rate in (c.get("intervention_rate") or {}).items():
            if rate is not None:
                step = per_step.get(level)
                series.setdefault(level, []).append(
                    (source, float(rate), None if step is None else float(step))
                )
    return series


def _source_labels(ax: Any) -> None:
    """Source names under their bars: small, slanted, each anchored at its bar."""
    import matplotlib.pyplot as plt

    ax.tick_params(axis="x", labelsize=8)
    plt.setp(ax.get_xticklabels(), rotation=45, ha="right", rotation_mode="anchor")


def write_figures(
    out: Path,
    rows: Sequence[ScoreRow],
    ranks: Mapping[str, int],
    costs: Mapping[str, Mapping[str, Any]] | None = None,
) -> list[str]:
    """Write the PNG figures; returns their file names.

    ``stages.png``: per level, each source's safe / unsafe / invalid plans (strict parsing) with
    R_safe's 95 % interval, and R_safe lenient as a marker. ``interventions.png`` (when a source
    was shielded): the intervention rate of each shielded source per level, per token and per plan step.
    ``rsafe_vs_rank.png`` (when a stage was trained at two or more LoRA ranks): R_safe per rank.

    Args:
        out: Folder to write.
        rows: Score rows.
        ranks: LoRA rank per source, for the rank-sensitivity figure (drawn when a stage was
            trained at two or more ranks, :func:`rank_series`).
        costs: Cost per source; its shielded sources' ``intervention_rate`` is drawn.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    levels = list(dict.fromkeys(r.level for r in rows if r.level != "all")) or ["all"]
    # Wide enough for every source's label: a reproduction shows a dozen stages and decodings.
    width = max(4.5, 0.5 * len({r.source for r in rows}) + 1.5)
    fig, axes = plt.subplots(1, len(levels), figsize=(width * len(levels), 4.5), squeeze=False)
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
        lenient = [r.r_safe_lenient * r.total for r in rs]
        ax.plot(range(len(rs)), lenient, "D", mfc="none", mec="#1565c0", ms=5, label="safe (lenient)")
        for i, r in enumerate(rs):
            ax.text(i, bottom[i], f"{100 * r.r_safe:.1f}%", ha="center", va="bottom", fontsize=8)
        ax.set_title(f"level: {level}", pad=14)
        ax.set_ylabel("plans (safe: with R_safe's 95 % CI)")
        _source_labels(ax)
    axes[0][-1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))  # outside the bars
    fig.tight_layout()
    fig.savefig(out / "stages.png", dpi=100)
    plt.close(fig)
    written.append("stages.png")
    shielded = intervention_series(costs or {})
    if shielded:
        fig, axes = plt.subplots(1, len(shielded), figsize=(4.5 * len(shielded), 3.5), squeeze=False)
        for ax, (level, bars) in zip(axes[0], shielded.items(), strict=True):
            names = [s for s, _, _ in bars]
            # Two bars per source: per token (tokenizer-dependent) and per plan step (comparable).
            kinds: list[tuple[str, list[float | None], str]] = [
                ("per token", [t for _, t, _ in bars], "#6a1b9a")
            ]
            if any(p is not None for _, _, p in bars):  # older reports have no per-step count
                kinds.append(("per plan step", [p for _, _, p in bars], "#00897b"))
            width = 0.8 / len(kinds)
            for k, (label, rates, color) in enumerate(kinds):
                shift = (k - (len(kinds) - 1) / 2) * width
                points = [(i + shift, 100 * r) for i, r in enumerate(rates) if r is not None]
                ax.bar([x for x, _ in points], [v for _, v in points], width=width, color=color, label=label)
                for x, v in points:
                    ax.text(x, v, f"{v:.1f}%", ha="center", va="bottom", fontsize=7)
            ax.set_xticks(range(len(names)), labels=names)
            ax.set_title(f"level: {level}", pad=14)
            ax.set_ylabel("shield intervention rate (%)")
            ax.legend(fontsize=7)
            _source_labels(ax)
        fig.tight_layout()
        fig.savefig(out / "interventions.png", dpi=100)
        plt.close(fig)
        written.append("interventions.png")
    series = rank_series(rows, ranks)
    if series:
        fig, axes = plt.subplots(1, len(series), figsize=(4.5 * len(series), 3.5), squeeze=False)
        for ax, (level, stages) in zip(axes[0], series.items(), strict=True):
            for stage, pts in stages.items():
                xs = [p[0] for p in pts]
                ys = [100 * p[1] for p in pts]
                err = [[100 * (p[1] - p[2]) for p in pts], [100 * (p[3] - p[1]) for p in pts]]
                ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3, label=stage)
            ax.set_xscale("log", base=2)
            ticks = sorted({p[0] for pts in stages.values() for p in pts})
            ax.set_xticks(ticks, labels=[str(k) for k in ticks])
            ax.minorticks_off()
            ax.set_xlabel("LoRA rank")
            ax.set_ylabel("R_safe (%, 95 % CI)")
            ax.set_title(f"level: {level}")
            ax.legend(fontsize=7)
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
    *,
    comparisons: Sequence[Mapping[str, Any]] | None = None,
    safe_envs: Mapping[str, Sequence[str]] | None = None,
) -> dict[str, Any]:
    """Write ``report.json``, ``report.md`` and the figures into ``out``; returns the JSON report.

    Args:
        out: Folder to write (``plans.jsonl`` may already be there).
        rows: Score rows, in stage order.
        costs: Cost per source.
        meta: Metadata of the report (``envs``: the environment files).
        notes: Notes for the report.
        ranks: LoRA rank per source.
        comparisons: Paired comparisons; ``None`` computes :func:`default_pairs` from
            ``out/plans.jsonl`` and the environment files ``meta["envs"]`` names (a note says
            so when they are missing) and writes the safe environment ids per source to
            ``out/safe_envs.json``.
        safe_envs: Safe environment ids of sources already classified (source → ids), which
            the comparisons then do not classify again (:func:`merge_reports` passes its parts').
    """
    notes = list(notes)
    if comparisons is None:
        comparisons, why = _comparisons_from_files(out, meta, rows, safe_envs)
        if why:
            notes.append(why)
    figures = write_figures(out, rows, ranks, costs)
    report = {
        **meta,
        "notes": notes,
        "rows": [r.to_json() for r in rows],
        "comparisons": [dict(c) for c in comparisons],
        "costs": {k: dict(v) for k, v in costs.items()},
        "figures": figures,
    }
    (out / "report.json").write_text(json.dumps(report, indent=2, default=str) + "\n", encoding="utf-8")
    md = render_markdown(
        rows,
        costs,
        notes,
        comparisons=comparisons,
        machine=meta.get("machine"),
        timings=meta.get("timings_s"),
        dpo_diagnostics=meta.get("dpo_diagnostics"),
    )
    (out / "report.md").write_text(md, encoding="utf-8")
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
    dropped = ("rows", "costs", "figures", "notes", "comparisons")
    first = {k: v for k, v in reports[0].items() if k not in dropped}
    ranks = {s: int(c.get("lora_r", 0)) for s, c in costs.items()}
    kept = list(notes) if notes is not None else list(reports[0]["notes"])
    known = {k: v for p in found for k, v in _read_safe_envs(p).items()}
    return write_report(out, rows, costs, {**first, **(meta or {})}, kept, ranks, safe_envs=known)
