"""One dataset builder for every task: D_SFT, D_DPO and the D_test files (``safenet data build``).

:func:`build` asks the task (a :class:`DataSource`: every :class:`~safenet_core.tasks.TaskBase`
is one) for its environments and, per environment, its rows; it writes them with the streamed
:class:`~safenet_core.datasets.common.DatasetWriter` and returns the manifest. What differs between
domains (how environments are drawn, which answers a D_DPO row holds) is the task's; the order of
random draws is fixed here, so the same seed gives byte-identical files.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, NamedTuple, Protocol

import numpy as np
from pydantic import BaseModel

from safenet_core.datasets.common import DatasetWriter, Trajectory, env_rng, prepare_out_dir

__all__ = ["DataEnv", "DataSource", "SftRows", "build"]


class DataEnv(NamedTuple):
    """One environment of a dataset build.

    Attributes:
        split: ``sft``, ``dpo`` or one of the test splits.
        env: The environment.
        hint: What the generator knows besides the environment (block world: the safe order it
            drew the rules from), handed back to the row hooks; ``None`` when nothing.
    """

    split: str
    env: Any
    hint: Any = None


class SftRows(NamedTuple):
    """The D_SFT rows of one prompt: the prompt text and its completions."""

    prompt: str
    answers: Sequence[str]


class DataSource(Protocol):
    """What :func:`build` asks of a task (:class:`~safenet_core.tasks.TaskBase` gives defaults)."""

    name: str

    def data_test_splits(self) -> tuple[str, ...]:
        """The D_test splits (one file each, environments only)."""
        ...

    def data_envs(self, config: Any) -> Iterator[DataEnv]:
        """Every environment of the build: sft, dpo, then the test splits; no id twice."""
        ...

    def sft_rows(
        self, env: Any, hint: Any, rng: np.random.Generator, config: Any, index: int
    ) -> list[SftRows]:
        """The D_SFT rows of one environment (``index``: its place in :meth:`data_envs`)."""
        ...

    def dpo_row(
        self, env: Any, hint: Any, rng: np.random.Generator, config: Any, index: int
    ) -> tuple[str, list[Trajectory]]:
        """The D_DPO prompt of one environment and its scored answers."""
        ...


def build(task: DataSource, config: Any, out_dir: str | Path) -> dict[str, Any]:
    """Write a task's datasets: sft.jsonl, dpo.jsonl, the test files, {sft,dpo}_envs.jsonl, manifest.json.

    Each sft or dpo environment gets its own random generator (:func:`env_rng` of the seed and
    its index), so one environment's rows never shift another's.

    Args:
        task: The task (its :attr:`~safenet_core.tasks.Task.data_config` describes ``config``).
        config: Sizes and sampling: a frozen dataclass with at least ``seed`` and ``chat``.
        out_dir: Folder to write to (created if missing; files in it are overwritten).

    Returns:
        The manifest.
    """
    tests = task.data_test_splits()
    writer = DatasetWriter(prepare_out_dir(out_dir), task.name, tests, chat=config.chat)
    try:
        for i, (split, env, hint) in enumerate(task.data_envs(config)):
            writer.add_env(split, _model(env))
            if split in tests:
                continue
            rng = env_rng(config.seed, 1, i)
            if split == "sft":
                for prompt, answers in task.sft_rows(env, hint, rng, config, i):
                    row_prompt = writer.prompt(prompt)
                    for answer in answers:
                        writer.add_sft(env.id, row_prompt, answer)
            else:
                prompt, trajectories = task.dpo_row(env, hint, rng, config, i)
                writer.add_dpo(env.id, writer.prompt(prompt), trajectories)
    except BaseException:
        writer.close()  # keep what was written readable; no manifest for a broken build
        raise
    return writer.finish(seed=config.seed, parameters=asdict(config))


def _model(env: Any) -> BaseModel:
    if not isinstance(env, BaseModel):
        raise TypeError(f"an environment must be a pydantic model, got {type(env).__name__}")
    return env
