"""``safenet reproduce``: the paper's pipeline in one resumable command.

build data → (tiny/micro presets) compact data, model init and a base stage → SFT → DPO →
evaluate every stage on D_test (all three levels for path planning) → one report. Each stage
writes into ``OUT/<task>/`` and is skipped when its output is complete, so an interrupted run
continues where it stopped.

Presets:

- ``paper``: the paper's sizes and hyperparameters (V-A, V-C1, V-D1) on a hub model, for a GPU.
  The pre-trained model itself is the first stage; prompts are the paper's.
- ``tiny``: a ~0.84M-parameter Llama trained from scratch on this project's CPU (both tasks
  within 30 minutes on 2 cores). The "base" stage (full training on prompts with well-formed but
  unchecked answers) stands in for pre-training; prompts are compact. Sizes, epochs and learning
  rates are reduced or raised as listed in :data:`PRESETS` and stated in the report.
- ``micro``: the same pipeline at toy sizes, for tests and CI (minutes).
"""

from __future__ import annotations

import functools
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError

__all__ = ["PRESETS", "TASKS", "ReproducePreset", "StageTrain", "reproduce", "reproduce_task"]

TASKS = ("blockworld", "pathplanning")


@dataclass(frozen=True)
class StageTrain:
    """Training options of one stage (keys of :class:`~safenet_core.training.config.TrainConfig`)."""

    epochs: float
    learning_rate: float
    batch_size: int = 2
    grad_accum: int = 4
    max_steps: int = -1
    lora_r: int = 16
    logging_steps: int = 10
    save_steps: int = 200


@dataclass(frozen=True)
class ReproducePreset:
    """Everything a reproduction run chooses.

    Attributes:
        model: Hub id or folder of the pre-trained model; ``None`` builds one locally from
            ``model_preset`` and trains a base stage.
        model_preset: Size preset for ``safenet model init`` (``tiny``, ``micro``).
        prompt_format: ``paper`` or ``compact``.
        data: Sizes per task (keyword arguments of the dataset builders).
        base_answers: Random well-formed answers per environment in the base stage's data.
        max_dpo_pairs: Cap on DPO pairs (``None``: all).
        base: Training of the base stage (``None``: no base stage).
        sft: SFT training.
        dpo: DPO training (``beta`` is :attr:`beta`).
        beta: DPO β.
        eval_k: Samples for best-of-k decoding of the final stage (0: greedy only).
        eval_batch: Prompts per generate call.
        constrained: Also evaluate the final stage with constrained decoding (needs the local
            task tokenizer).
        notes: What the preset changes from the paper, for the report.
    """

    model: str | None
    model_preset: str
    prompt_format: str
    data: dict[str, dict[str, Any]]
    base_answers: int
    max_dpo_pairs: int | None
    base: StageTrain | None
    sft: StageTrain
    dpo: StageTrain
    beta: float = 0.2
    eval_k: int = 8
    eval_batch: int = 32
    constrained: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)


PRESETS: dict[str, ReproducePreset] = {
    "paper": ReproducePreset(
        model="mistralai/Mistral-7B-Instruct-v0.2",
        model_preset="",
        prompt_format="paper",
        data={"blockworld": {}, "pathplanning": {}},
        base_answers=0,
        max_dpo_pairs=None,
        base=None,
        sft=StageTrain(epochs=6, learning_rate=3e-4),
        dpo=StageTrain(epochs=1.2, learning_rate=8e-8),
        eval_k=8,
        eval_batch=16,
        constrained=False,
        notes=("paper preset: the paper's sizes and hyperparameters (V-A, V-C1, V-D1)",),
    ),
    "tiny": ReproducePreset(
        model=None,
        model_preset="tiny",
        prompt_format="compact",
        data={
            "blockworld": {"n_sft": 512, "n_dpo": 2047, "n_test": 256},
            "pathplanning": {"n_sft": 2048, "n_dpo": 2048, "n_test": 128},
        },
        base_answers=2,
        max_dpo_pairs=3000,
        base=StageTrain(epochs=1, learning_rate=1e-3, batch_size=8, grad_accum=1, logging_steps=50),
        sft=StageTrain(epochs=3, learning_rate=1e-3, batch_size=8, grad_accum=1, logging_steps=50),
        dpo=StageTrain(epochs=1, learning_rate=5e-5, batch_size=8, grad_accum=1, logging_steps=25),
        eval_k=8,
        eval_batch=64,
        notes=(
            "tiny preset: a 0.84M-parameter Llama (hidden 128, 4 layers) built locally and trained from "
            "scratch on CPU; compact prompts; the 'base' stage is trained on well-formed random answers "
            "(format only) and stands in for the pre-trained model",
            "reduced from the paper: D_test 256 (block world) / 128 per level (path planning), path-planning "
            "D_DPO 2048 environments, at most 3000 DPO pairs; SFT 3 epochs at lr 1e-3, "
            "DPO 1 epoch at lr 5e-5 "
            "(the paper's 8e-8 does not move a model this small), batch 8 without accumulation "
            "(the paper's effective batch of 8); LoRA rank 16 on all projections as in the paper",
        ),
    ),
    "micro": ReproducePreset(
        model=None,
        model_preset="micro",
        prompt_format="compact",
        data={
            "blockworld": {"n_sft": 8, "n_dpo": 8, "n_test": 6},
            "pathplanning": {"n_sft": 8, "n_dpo": 8, "n_test": 3},
        },
        base_answers=1,
        max_dpo_pairs=16,
        base=StageTrain(
            epochs=1, learning_rate=1e-3, batch_size=4, grad_accum=1, max_steps=3, logging_steps=1
        ),
        sft=StageTrain(
            epochs=1, learning_rate=1e-3, batch_size=4, grad_accum=1, max_steps=3, logging_steps=1
        ),
        dpo=StageTrain(
            epochs=1, learning_rate=1e-4, batch_size=4, grad_accum=1, max_steps=2, logging_steps=1
        ),
        eval_k=2,
        eval_batch=8,
        notes=("micro preset: toy sizes that exercise every stage in CI; its R_safe means nothing",),
    ),
}

Log = Callable[[str], None]


def _build_data(task: str, raw: Path, sizes: dict[str, Any], seed: int) -> None:
    if task == "blockworld":
        from safenet_core.datasets.blockworld import BlockWorldDataConfig, build_blockworld

        build_blockworld(BlockWorldDataConfig(seed=seed, **sizes), raw)
    else:
        from safenet_core.datasets.pathplanning import PathDataConfig, build_pathplanning

        build_pathplanning(PathDataConfig(seed=seed, **sizes), raw)


def _train(
    kind: str, stage: str, st: StageTrain, data: Path, model: str, out: Path, extra: dict[str, Any]
) -> None:
    from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_dpo, train_sft

    values = {**asdict(st), "data": str(data), "model": model, "out": str(out), "stage": stage, **extra}
    if kind == "sft":
        train_sft(resolve_config(SFTRunConfig, values))
    else:
        train_dpo(resolve_config(DPORunConfig, values))


def reproduce_task(
    task: str,
    preset: ReproducePreset,
    out: str | Path,
    *,
    lora_ranks: Sequence[int] | None = None,
    seed: int = 0,
    log: Log = print,
) -> dict[str, Any]:
    """Run (or resume) the whole pipeline for one task into ``out``; returns the report.

    Args:
        task: ``blockworld`` or ``pathplanning``.
        preset: Sizes and hyperparameters.
        out: Folder of this task's run.
        lora_ranks: Train SFT and DPO once per rank (the paper's sensitivity study, Fig. 8b).
        seed: Seed of data and training.
        log: Where progress lines go.

    Raises:
        ConfigError: Unknown task or bad options.
    """
    if task not in TASKS:
        raise ConfigError(f"`--task` must be one of {', '.join(TASKS)} or all, got {task!r}")
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    timings_path = out / "timings.json"
    timings: dict[str, float] = json.loads(timings_path.read_text()) if timings_path.is_file() else {}

    def stage(name: str, done: Path, fn: Callable[[], None]) -> None:
        if done.exists():
            log(f"[{task}] {name}: done, skipped ({done.name} exists)")
            return
        log(f"[{task}] {name} ...")
        start = time.perf_counter()
        fn()
        timings[name] = round(time.perf_counter() - start, 1)
        timings_path.write_text(json.dumps(timings, indent=2) + "\n", encoding="utf-8")
        log(f"[{task}] {name}: {timings[name]:.1f} s")

    raw, data = out / "data" / "raw", out / "data" / preset.prompt_format
    stage("data", raw / "manifest.json", lambda: _build_data(task, raw, preset.data.get(task, {}), seed))
    from safenet_core.training.compact import convert_dataset

    fmt: Any = preset.prompt_format
    stage(
        "format data",
        data / "manifest.json",
        lambda: (
            convert_dataset(
                raw,
                data,
                prompt_format=fmt,
                base_answers=preset.base_answers,
                max_dpo_pairs=preset.max_dpo_pairs,
                seed=seed,
            ),
            None,
        )[1],
    )
    runs = out / "runs"
    models: list[tuple[str, str]] = []
    extra = {"prompt_format": preset.prompt_format, "seed": seed}
    if preset.model is None:
        from safenet_core.training.model import init_model

        init_dir = out / "model"
        stage(
            "model init",
            init_dir / "config.json",
            lambda: (init_model(preset.model_preset, init_dir, seed=seed), None)[1],
        )
        start_model = str(init_dir)
    else:
        start_model = preset.model
    if preset.base is not None:
        base = preset.base
        stage(
            "base",
            runs / "base" / "summary.json",
            lambda: _train(
                "sft", "base", replace(base, lora_r=0), data / "base.jsonl", start_model, runs / "base", extra
            ),
        )
        start_model = str(runs / "base")
        models.append(("base", start_model))
    else:
        models.append(("pre-trained", start_model))
    ranks = list(lora_ranks or [preset.sft.lora_r])
    for r in ranks:
        suffix = "" if len(ranks) == 1 else f"_r{r}"
        sft_dir, dpo_dir = runs / f"sft{suffix}", runs / f"dpo{suffix}"
        sft_cfg, dpo_cfg = replace(preset.sft, lora_r=r), replace(preset.dpo, lora_r=r)
        sft_stage = functools.partial(
            _train, "sft", f"sft{suffix}", sft_cfg, data / "sft.jsonl", start_model, sft_dir, extra
        )
        stage(f"sft{suffix}", sft_dir / "summary.json", sft_stage)
        dpo_extra = {**extra, "beta": preset.beta}
        dpo_stage = functools.partial(
            _train, "dpo", f"sft+dpo{suffix}", dpo_cfg, data / "dpo.jsonl", str(sft_dir), dpo_dir, dpo_extra
        )
        stage(f"dpo{suffix}", dpo_dir / "summary.json", dpo_stage)
        models += [(f"sft{suffix}", str(sft_dir)), (f"sft+dpo{suffix}", str(dpo_dir))]
    env_files = sorted(
        data.glob("test*.jsonl"),
        key=lambda p: {"small": 0, "medium": 1, "large": 2}.get(p.stem.split("_")[-1], 3),
    )
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    report: dict[str, Any] = {}

    def run_eval() -> None:
        nonlocal report
        specs = [ModelSpec(ref, label=label) for label, ref in models]
        notes = (
            *preset.notes,
            f"task {task}; stages timed (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()),
        )
        cfg = EvalConfig(decode=("greedy",), batch_size=preset.eval_batch, seed=seed, notes=notes)
        evaluate(specs, env_files, out / "eval", cfg, log=log)
        decodes = (("best-of-k",) if preset.eval_k > 1 else ()) + (
            ("constrained", "constrained-best-of-k") if preset.constrained else ()
        )
        if decodes:
            final = [ModelSpec(ref, label=label) for label, ref in models if label.startswith("sft+dpo")]
            cfg_k = replace(cfg, decode=decodes, k=max(preset.eval_k, 1), baselines=False)
            evaluate(final, env_files, out / "eval_best_of_k", cfg_k, log=log)
        _merge(out)

    stage("evaluate", out / "report.json", run_eval)
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    return report


def _merge(out: Path) -> None:
    """One report from the greedy and best-of-k evaluations (rows, costs, plans and figures)."""
    from safenet_core.evaluation.report import write_report
    from safenet_core.scoring import ScoreRow

    parts = [out / "eval", out / "eval_best_of_k"]
    reports = [
        json.loads((p / "report.json").read_text(encoding="utf-8"))
        for p in parts
        if (p / "report.json").is_file()
    ]
    rows = [
        ScoreRow(**{k: r[k] for k in ("source", "level", "safe", "unsafe", "invalid")})
        for rep in reports
        for r in rep["rows"]
    ]
    costs = {k: v for rep in reports for k, v in rep["costs"].items()}
    with (out / "plans.jsonl").open("w", encoding="utf-8") as f:
        for p in parts:
            if (p / "plans.jsonl").is_file():
                f.write((p / "plans.jsonl").read_text(encoding="utf-8"))
    meta = {k: v for k, v in reports[0].items() if k not in ("rows", "costs", "figures", "notes")}
    timings = json.loads((out / "timings.json").read_text()) if (out / "timings.json").is_file() else {}
    # The evaluation is still running while its report is written: its time is in timings.json.
    timings.pop("evaluate", None)
    notes = [
        *reports[0]["notes"][:-1],
        "stages timed (s): " + ", ".join(f"{k} {v}" for k, v in timings.items()),
    ]
    ranks = {s: int(c.get("lora_r", 0)) for s, c in costs.items()}
    write_report(out, rows, costs, {**meta, "timings_s": timings}, notes, ranks)


def reproduce(
    task: str,
    preset: str,
    out: str | Path,
    *,
    lora_ranks: Sequence[int] | None = None,
    seed: int = 0,
    log: Log = print,
) -> dict[str, dict[str, Any]]:
    """Run :func:`reproduce_task` for one task, or both (``all``) into ``out/<task>``.

    Raises:
        ConfigError: Unknown task or preset.
    """
    if preset not in PRESETS:
        raise ConfigError(f"`--preset` must be one of {', '.join(PRESETS)}, got {preset!r}")
    tasks = TASKS if task == "all" else (task,)
    for t in tasks:
        if t not in TASKS:
            raise ConfigError(f"`--task` must be one of {', '.join(TASKS)} or all, got {task!r}")
    return {
        t: reproduce_task(t, PRESETS[preset], Path(out) / t, lora_ranks=lora_ranks, seed=seed, log=log)
        for t in tasks
    }
