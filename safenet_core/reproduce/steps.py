"""What the training stages of a run do: build and format the data, train, sample pairs.

Each function is the work of one :class:`~safenet_core.reproduce.stages.Stage` (or of several:
:func:`train` trains the base, SFT, DPO, GRPO and shield-sft stages). They write only into the
folders they are given; :mod:`safenet_core.reproduce.pipeline` says which, and in what order.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.progress import Log
from safenet_core.reproduce.presets import ReproducePreset
from safenet_core.tasks import Task, get_task, task_names
from safenet_core.training.config import DPORunConfig, SFTRunConfig
from safenet_core.training.grpo_config import GRPORunConfig

__all__ = ["build_data", "dpo_pairs", "format_data", "shield_samples", "task_named", "train"]


def task_named(name: str) -> Task[Any, Any, Any]:
    """The registered task ``name``.

    Raises:
        ConfigError: No task has that name (the message names ``--task``).
    """
    if name not in task_names():
        raise ConfigError(f"`--task` must be one of {', '.join(task_names())} or all, got {name!r}")
    return get_task(name)


def build_data(task: str, preset: ReproducePreset, raw: Path, *, seed: int = 0) -> None:
    """The "data" stage: ``safenet data build`` of the preset's sizes for ``task`` into ``raw``.

    Args:
        task: A registered task's name.
        preset: Its ``data[task]`` gives the builder's sizes; a task it does not list gets
            ``default_data``, the options its data config has.
        raw: Folder to write.
        seed: Seed of the data.

    Raises:
        ConfigError: Unknown task, or sizes its data config does not take.
    """
    t = task_named(task)
    if task in preset.data:
        sizes = dict(preset.data[task])
    else:
        known = {f.name for f in fields(t.data_config)}
        sizes = {k: v for k, v in preset.default_data.items() if k in known}
    try:
        config = t.data_config(seed=seed, **sizes)
    except TypeError as e:
        raise ConfigError(
            f"the {task} data sizes of the preset do not fit {t.data_config.__name__}: {e}"
        ) from None
    t.build_datasets(config, raw)


def format_data(preset: ReproducePreset, raw: Path, data: Path, *, seed: int = 0) -> None:
    """The "format data" stage: the built data in the preset's prompt format, plus the base rows.

    Every row answers in the format its prompt asks for: the paper format keeps each row's
    augmented prompt and its answers; the compact format re-renders both.

    Args:
        preset: Prompt format, base answers, caps and targets.
        raw: A folder of ``safenet data build``.
        data: Folder to write.
        seed: Seed of the random base answers.
    """
    from safenet_core.training.compact import convert_dataset

    convert_dataset(
        raw,
        data,
        prompt_format=preset.prompt_format,
        base_answers=preset.base_answers,
        max_dpo_pairs=preset.max_dpo_pairs,
        max_base_rows=preset.max_base_rows,
        sft_target=preset.sft_target,
        dpo_chosen=preset.dpo_chosen,
        seed=seed,
    )


def train(
    options: SFTRunConfig | DPORunConfig | GRPORunConfig,
    stage: str,
    data: Path,
    model: str,
    out: Path,
    extra: Mapping[str, Any],
) -> None:
    """Train one stage: the preset's options for it, completed with its data, model and folder.

    GRPO's prompts are environments: ``data`` is an ``*_envs.jsonl``, also its ``envs``.
    """
    from safenet_core.training.config import resolve_config
    from safenet_core.training.trainers import train_dpo, train_sft

    values = {"data": str(data), "model": model, "out": str(out), "stage": stage, **extra}
    if isinstance(options, GRPORunConfig):
        from safenet_core.training.grpo import train_grpo
        from safenet_core.training.grpo_config import resolve_grpo_config

        train_grpo(resolve_grpo_config(asdict(options), {**values, "envs": str(data)}))
    elif isinstance(options, DPORunConfig):
        train_dpo(resolve_config(DPORunConfig, asdict(options), values))
    else:
        train_sft(resolve_config(SFTRunConfig, asdict(options), values))


def dpo_pairs(preset: ReproducePreset, data: Path, sft: str, out: Path, seed: int, log: Log) -> None:
    """Write the DPO data of the preset's ``dpo_source`` to ``out`` atomically (it marks the stage done)."""
    from safenet_core.scoring import load_envs
    from safenet_core.training.onpolicy import Chosen, sample_pairs

    envs = list(load_envs(data / "dpo_envs.jsonl").values())
    tmp = out.with_suffix(".tmp")
    chosen: dict[str, Chosen] = {
        "": "canonical",
        "nearest": "repaired",
        "canonical": "repaired-canonical",
        "shielded": "shielded",
    }
    sample_pairs(
        sft,
        envs,
        tmp,
        k=preset.dpo_samples,
        prompt_format=preset.prompt_format,
        pairs=preset.dpo_pairs,
        chosen=chosen[preset.dpo_repair],
        seed=seed,
        log=log,
    )
    if preset.dpo_source == "both":
        with tmp.open("a", encoding="utf-8") as f:
            f.write((data / "dpo.jsonl").read_text(encoding="utf-8"))
    tmp.replace(out)


def shield_samples(preset: ReproducePreset, data: Path, sft: str, out: Path, seed: int, log: Log) -> None:
    """The shield-sft stage's data: the SFT model's safe shielded samples on the D_DPO environments
    (and the first ``preset.shield_sft_envs`` SFT environments)."""
    from itertools import islice

    from safenet_core.scoring import load_envs
    from safenet_core.tasks.envs import iter_envs
    from safenet_core.training.shield_sft import collect_shielded

    envs = list(load_envs(data / "dpo_envs.jsonl").values())
    if preset.shield_sft_envs:
        envs += islice(iter_envs(data / "sft_envs.jsonl"), preset.shield_sft_envs)
    collect_shielded(
        sft,
        envs,
        out,
        k=preset.shield_samples,
        batch_size=preset.eval_batch,
        prompt_format=preset.prompt_format,
        seed=seed,
        log=log,
    )
