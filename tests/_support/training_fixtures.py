"""Shared fixtures of the training and evaluation tests: a micro model and small built datasets."""

from __future__ import annotations

from pathlib import Path

import pytest

from safenet_core.datasets import build
from safenet_core.datasets.blockworld import BlockWorldDataConfig
from safenet_core.datasets.pathplanning import PathDataConfig
from safenet_core.tasks.blockworld import BLOCKWORLD
from safenet_core.tasks.pathplanning import PATHPLANNING
from safenet_core.training.compact import convert_dataset

__all__ = ["bw_compact", "bw_raw", "micro_base", "micro_model", "pp_raw"]


@pytest.fixture(scope="session")
def bw_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bw_raw")
    build(BLOCKWORLD, BlockWorldDataConfig(n_sft=8, n_dpo=6, n_test=6, seed=3), out)
    return out


@pytest.fixture(scope="session")
def pp_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pp_raw")
    build(PATHPLANNING, PathDataConfig(n_sft=6, n_dpo=4, n_test=3, seed=3), out)
    return out


@pytest.fixture(scope="session")
def bw_compact(bw_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bw_compact")
    convert_dataset(bw_raw, out, base_answers=2, max_dpo_pairs=24)
    return out


@pytest.fixture(scope="session")
def micro_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("trl")
    from safenet_core.models.build import init_model
    from safenet_core.tasks import tag_names

    out = tmp_path_factory.mktemp("micro") / "model"
    init_model("micro", out, tags=tag_names(), seed=0)
    return out


@pytest.fixture(scope="session")
def micro_base(micro_model: Path, bw_compact: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The micro model after a short base stage (full fine-tuning on format-only answers)."""
    from safenet_core.training.config import SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_sft

    out = tmp_path_factory.mktemp("runs") / "base"
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(bw_compact / "base.jsonl"), "model": str(micro_model), "out": str(out)},
        {"batch_size": 4, "grad_accum": 1, "logging_steps": 1, "warmup": 0, "max_steps": 20},
        {"learning_rate": 1e-2, "lora_r": 0, "prompt_format": "compact", "stage": "base"},
    )
    train_sft(cfg, log=lambda s: None)
    return out
