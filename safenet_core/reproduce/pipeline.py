"""One task's run as a list of stages: data → model → base → SFT → DPO (and GRPO, shield-sft) → evaluate.

:func:`task_stages` says which stages a preset has, in order, and where each writes;
:class:`~safenet_core.reproduce.stages.StageRunner` runs them. :func:`reproduce_task` is the two
together, behind the check that a run whose report is written is finished. A caller (a test, a
study) passes its own ``stages`` to swap one: ``replace(s, run=...)`` for the stage it names.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Generator, Iterable, Sequence
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

from safenet_core.progress import Log
from safenet_core.reproduce.machine import machine_setup
from safenet_core.reproduce.presets import ReproducePreset
from safenet_core.reproduce.report import evaluate_stages
from safenet_core.reproduce.stages import Stage, StageRunner, TaskRun
from safenet_core.reproduce.steps import build_data, dpo_pairs, format_data, shield_samples, task_named, train
from safenet_core.training.config import TrainConfig

__all__ = ["StageList", "reproduce_task", "task_stages"]

StageList = Callable[[TaskRun], Iterable[Stage]]
"""What builds a run's stages: :func:`task_stages`, or a caller's list with one swapped."""

Models = list[tuple[str, str]]
"""``(label, model)`` of each trained (or pre-trained) stage, in the report's order."""

_C = TypeVar("_C", bound=TrainConfig)


def reproduce_task(
    task: str,
    preset: ReproducePreset,
    out: str | Path,
    *,
    lora_ranks: Sequence[int] | None = None,
    seed: int = 0,
    log: Log = print,
    stages: StageList | None = None,
) -> dict[str, Any]:
    """Run (or resume) the whole pipeline for one task into ``out``; returns the report.

    Args:
        task: A registered task's name.
        preset: Sizes and hyperparameters.
        out: Folder of this task's run.
        lora_ranks: Train SFT and DPO once per rank (the paper's sensitivity study, Fig. 8b).
        seed: Seed of data and training.
        log: Where progress lines go.
        stages: The run's stages (default :func:`task_stages`); the last one must write
            ``report.json``.

    Raises:
        ConfigError: Unknown task or bad options.
    """
    task_named(task)
    preset = replace(preset, **preset.per_task.get(task, {}))
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    runner = StageRunner(task, out / "timings.json", log)
    if (out / "report.json").is_file():
        return _finished(task, preset, out, lora_ranks, log)
    preset = machine_setup(preset, out, task, log)
    run = TaskRun(task=task, preset=preset, out=out, seed=seed, lora_ranks=lora_ranks, log=log)
    runner.run((stages or task_stages)(run))
    report: dict[str, Any] = json.loads((out / "report.json").read_text(encoding="utf-8"))
    return report


def _finished(
    task: str, preset: ReproducePreset, out: Path, lora_ranks: Sequence[int] | None, log: Log
) -> dict[str, Any]:
    """The report of an evaluated run, whose stages are all skipped; says which stages it lacks.

    A stage trained now (its folder deleted to save disk, or a seed kept as its report only)
    would never reach the report that is already written.
    """
    from safenet_core.evaluation.report import read_report

    written = read_report(out)
    log(
        f"[{task}] evaluated: {out / 'report.json'} exists, every stage skipped "
        "(delete it to train what is missing and evaluate again)"
    )
    reported = {str(row["source"]) for row in written.get("rows", [])}
    ranks_done: list[int | None] = [*lora_ranks] if lora_ranks else [None]
    for name, cfg in (("grpo", preset.grpo), ("shield-sft", preset.shield_sft)):
        for r in ranks_done if cfg is not None else []:
            suffix = "" if len(ranks_done) == 1 else f"_r{r}"
            if f"sft+{name}{suffix}" not in reported:
                log(
                    f"[{task}] {name}{suffix}: skipped, the run was evaluated before this stage "
                    f"existed; delete {out / 'report.json'} to train it and evaluate every stage again"
                )
    return dict(written)


def task_stages(run: TaskRun) -> Generator[Stage, None, None]:
    """The stages of ``run``, in order, each with the path that marks it done.

    A generator: a stage's work is built when the stage before it has run, and a note on a
    stage the task cannot have (shield-sft without a shield) comes at its place in the log.
    """
    start, models = yield from _start_stages(run)
    for rank in run.ranks:
        models += yield from _rank_stages(run, rank, start)
    yield Stage("evaluate", run.out / "report.json", partial(evaluate_stages, run, models))


def _start_stages(run: TaskRun) -> Generator[Stage, None, tuple[str, Models]]:
    """Data, formatted data, the local model and the base stage; returns the model SFT starts from."""
    task, preset, seed = run.task, run.preset, run.seed
    yield Stage("data", run.raw / "manifest.json", partial(build_data, task, preset, run.raw, seed=seed))
    format_stage = partial(format_data, preset, run.raw, run.data, seed=seed)
    yield Stage("format data", run.data / "manifest.json", format_stage)
    if preset.model is None:
        from safenet_core.models.build import init_model
        from safenet_core.tasks import tag_names

        init_dir = run.out / "model"
        init_stage = partial(init_model, preset.model_preset, init_dir, tags=tag_names(), seed=seed)
        yield Stage("model init", init_dir / "config.json", init_stage)
        start = str(init_dir)
    else:
        start = preset.model
    if preset.base is None:
        return start, [("pre-trained", start)]
    base_dir = run.runs / "base"
    base = replace(preset.base, lora_r=0)
    base_stage = partial(train, base, "base", run.data / "base.jsonl", start, base_dir, run.train_extra)
    yield Stage("base", base_dir / "summary.json", base_stage)
    return str(base_dir), [("base", str(base_dir))]


def _ranked(cfg: _C, rank: int | None) -> _C:
    """``cfg`` at LoRA rank ``rank`` (``None``: its own rank)."""
    return cfg if rank is None else replace(cfg, lora_r=rank)


def _rank_stages(run: TaskRun, rank: int | None, start: str) -> Generator[Stage, None, Models]:
    """SFT from ``start`` at ``rank``, then DPO (with its pairs), GRPO and shield-sft from SFT."""
    preset, data, sfx, extra = run.preset, run.data, run.suffix(rank), run.train_extra
    sft_dir, dpo_dir = run.runs / f"sft{sfx}", run.runs / f"dpo{sfx}"
    sft_stage = partial(
        train, _ranked(preset.sft, rank), f"sft{sfx}", data / "sft.jsonl", start, sft_dir, extra
    )
    yield Stage(f"sft{sfx}", sft_dir / "summary.json", sft_stage)
    pairs = data / "dpo.jsonl"
    if preset.dpo_source != "data":
        pairs = run.runs / f"dpo_pairs{sfx}.jsonl"
        pairs_stage = partial(dpo_pairs, preset, data, str(sft_dir), pairs, run.seed, run.log)
        yield Stage(f"dpo pairs{sfx}", pairs, pairs_stage)
    # The D_DPO environments, for the diagnostics' safe rate on the training environments.
    dpo_extra = {**extra, "envs": str(data / "dpo_envs.jsonl")}
    dpo_cfg = _ranked(preset.dpo, rank)
    dpo_stage = partial(train, dpo_cfg, f"sft+dpo{sfx}", pairs, str(sft_dir), dpo_dir, dpo_extra)
    yield Stage(f"dpo{sfx}", dpo_dir / "summary.json", dpo_stage)
    models: Models = [(f"sft{sfx}", str(sft_dir)), (f"sft+dpo{sfx}", str(dpo_dir))]
    if preset.grpo is not None:
        # GRPO from the same SFT stage, on the D_DPO environments' prompts (not seen in SFT).
        grpo_dir = run.runs / f"grpo{sfx}"
        grpo_cfg, envs = _ranked(preset.grpo, rank), data / "dpo_envs.jsonl"
        grpo_stage = partial(train, grpo_cfg, f"sft+grpo{sfx}", envs, str(sft_dir), grpo_dir, extra)
        yield Stage(f"grpo{sfx}", grpo_dir / "summary.json", grpo_stage)
        models.append((f"sft+grpo{sfx}", str(grpo_dir)))
    models += yield from _shield_sft_stages(run, rank, sft_dir)
    return models


def _shield_sft_stages(run: TaskRun, rank: int | None, sft_dir: Path) -> Generator[Stage, None, Models]:
    """Expert iteration on the shield: SFT's shielded answers on the D_DPO environments, SFT on them."""
    from safenet_core.evaluation.shield import has_shield

    preset, sfx = run.preset, run.suffix(rank)
    if preset.shield_sft is None:
        return []
    if not has_shield(task_named(run.task)):
        run.log(f"[{run.task}] shield-sft{sfx}: skipped, the task has no prefix feasibility (no shield)")
        return []
    samples = run.runs / f"shield_sft_data{sfx}.jsonl"
    samples_stage = partial(shield_samples, preset, run.data, str(sft_dir), samples, run.seed, run.log)
    yield Stage(f"shield-sft samples{sfx}", samples, samples_stage)
    ss_dir, ss_cfg = run.runs / f"shield_sft{sfx}", _ranked(preset.shield_sft, rank)
    ss_stage = partial(train, ss_cfg, f"sft+shield-sft{sfx}", samples, str(sft_dir), ss_dir, run.train_extra)
    yield Stage(f"shield-sft{sfx}", ss_dir / "summary.json", ss_stage)
    return [(f"sft+shield-sft{sfx}", str(ss_dir))]
