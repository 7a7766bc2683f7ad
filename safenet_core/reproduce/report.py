"""The "evaluate" stage: every trained stage on D_test, then one report with the run's records.

Every stage answers greedily; the final stage (SFT+DPO) also best-of-k and constrained where the
preset and the task allow; every stage also under the runtime STL shield on the CPU presets.
:func:`merge_report` joins the evaluations into ``report.json`` / ``report.md`` with the stage
timings, the machine, the DPO diagnostics and the shield-sft sample counts.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from safenet_core.reproduce.machine import cpu_text, machine_info, read_timings
from safenet_core.reproduce.stages import TaskRun
from safenet_core.reproduce.steps import task_named

__all__ = ["eval_env_files", "evaluate_stages", "merge_report", "pct"]


def pct(v: float) -> str:
    """A share as a percentage with one decimal (``0.1234`` → ``12.3``)."""
    return f"{100 * v:.1f}"


def eval_env_files(run: TaskRun) -> list[Path]:
    """The test files in the task's level order (``test_<level>.jsonl``; a single ``test.jsonl`` last)."""
    rank = {lv: i for i, lv in enumerate(task_named(run.task).levels)}
    return sorted(run.data.glob("test*.jsonl"), key=lambda p: rank.get(p.stem.split("_")[-1], len(rank)))


def evaluate_stages(run: TaskRun, models: Sequence[tuple[str, str]]) -> None:
    """Evaluate every stage on D_test into ``eval*/`` and merge the reports (the "evaluate" stage).

    Args:
        run: The task's run.
        models: ``(label, model)`` of each stage, the pre-trained model or base stage first.
    """
    from safenet_core.evaluation.answer_grammar import has_grammar
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate
    from safenet_core.evaluation.shield import has_shield

    task, preset, out, log = run.task, run.preset, run.out, run.log
    env_files = eval_env_files(run)
    # Every stage answers the prompts the stages were trained on, the pre-trained model too (a
    # model folder alone would be asked the paper's), so that stage against stage is paired.
    fmt = preset.prompt_format
    specs = [ModelSpec(ref, label=label, prompt_format=fmt) for label, ref in models]
    asked = list(specs)
    if preset.pretrained_paper and models[0][0] == "pre-trained" and fmt != "paper":
        asked.append(ModelSpec(models[0][1], label="pre-trained/paper-prompts", prompt_format="paper"))
    timings, _ = read_timings(out / "timings.json")
    notes = (
        *preset.notes,
        f"task {task}; stages timed (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()),
    )
    cfg = EvalConfig(decode=("greedy",), batch_size=preset.eval_batch, seed=run.seed, notes=notes)
    evaluate(asked, env_files, out / "eval", cfg, log=log)
    constrained = preset.constrained and has_grammar(task_named(task))
    if preset.constrained and not constrained:
        log(f"[{task}] constrained decoding: skipped, the task has no answer grammar")
    decodes = _final_decodes(preset.eval_k, constrained)
    if decodes:
        final = [ModelSpec(ref, label=label) for label, ref in models if label.startswith("sft+dpo")]
        cfg_k = replace(cfg, decode=decodes, k=max(preset.eval_k, 1), baselines=False)
        evaluate(final, env_files, out / "eval_best_of_k", cfg_k, log=log)
    shielded = preset.shielded and has_shield(task_named(task))
    if preset.shielded and not shielded:
        log(f"[{task}] shielded decoding: skipped, the task has no prefix feasibility")
    if shielded:
        # Every stage shielded: its intervention rate is how much safety it did not learn (the
        # pre-trained model on the paper's prompts too, where the preset asks it those).
        cfg_s = replace(cfg, decode=("shielded",), baselines=False)
        evaluate(asked, env_files, out / "eval_shielded", cfg_s, log=log)
    merge_report(out)


def _final_decodes(eval_k: int, constrained: bool) -> tuple[str, ...]:
    """The final stage's decodings beyond greedy: best-of-k when sampling, constrained when it can."""
    sampled = eval_k > 1  # best-of-1 would repeat greedy (constrained) decoding
    decodes: tuple[str, ...] = ("best-of-k",) if sampled else ()
    if constrained:
        decodes += ("constrained", "constrained-best-of-k") if sampled else ("constrained",)
    return decodes


def merge_report(out: Path) -> None:
    """One report from the greedy and best-of-k evaluations, with the stage timings."""
    from safenet_core.evaluation.report import merge_reports, read_report

    timings, machine = read_timings(out / "timings.json")
    # The evaluation is still running while its report is written: its time is in timings.json.
    timings.pop("evaluate", None)
    machine = machine or machine_info()
    notes = [
        *read_report(out / "eval")["notes"][:-1],
        "stages timed (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()) + f" on {cpu_text(machine)}",
    ]
    meta: dict[str, Any] = {"timings_s": timings, "machine": machine}
    diagnostics = _dpo_diagnostics(out)
    if diagnostics:
        meta["dpo_diagnostics"] = diagnostics
    collected = _shield_sft_samples(out)
    if collected:
        meta["shield_sft_samples"] = collected
        for label, c in collected.items():
            notes.append(
                f"{label}: trained on {c['kept']} distinct safe shielded answers of {c['envs_kept']} of "
                f"{c['envs']} D_DPO environments ({c['samples']} samples, {c['k']} per environment; "
                f"{c['not_safe']} shielded answers not safe by the reward machine, {c['cut']} cut by "
                f"their cap, {c['not_exact']} safe but not in the requested format; the shield overruled "
                f"{pct(c['intervention_rate'] or 0)} % of the sampled choices)"
            )
    parts = [out / "eval", out / "eval_best_of_k", out / "eval_shielded"]
    merge_reports(parts, out, notes=notes, meta=meta)


def _shield_sft_samples(out: Path) -> dict[str, Any]:
    """Each shield-sft stage's collection counts by stage label (``sft+shield-sft``, ``…_r8``)."""
    found: dict[str, Any] = {}
    for f in sorted((out / "runs").glob("shield_sft_data*.summary.json")):
        suffix = f.name[len("shield_sft_data") : -len(".summary.json")]
        try:
            found[f"sft+shield-sft{suffix}"] = json.loads(f.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            continue
    return found


def _dpo_diagnostics(out: Path) -> dict[str, Any]:
    """Each DPO stage's ``dpo_diagnostics.json`` by stage label (runs written before it have none)."""
    from safenet_core.training.diagnostics import DIAGNOSTICS_FILE

    found: dict[str, Any] = {}
    for f in sorted((out / "runs").glob(f"dpo*/{DIAGNOSTICS_FILE}")):
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
            stage = json.loads((f.parent / "run_config.json").read_text(encoding="utf-8")).get("stage")
        except (OSError, json.JSONDecodeError):
            continue
        found[str(stage or f.parent.name)] = doc
    return found
