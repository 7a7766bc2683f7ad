"""Training configs: the paper's defaults, file and flag layering, and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.training.config import LORA_TARGETS, DPORunConfig, SFTRunConfig, load_config, resolve_config

REQ = {"data": "d.jsonl", "model": "m", "out": "o"}


def test_defaults_are_the_papers() -> None:
    sft = resolve_config(SFTRunConfig, REQ)
    dpo = resolve_config(DPORunConfig, REQ)
    assert (sft.learning_rate, sft.epochs, sft.lora_r) == (3e-4, 6.0, 16)
    assert (dpo.learning_rate, dpo.epochs, dpo.beta) == (8e-8, 1.2, 0.2)
    for c in (sft, dpo):
        assert (c.batch_size, c.grad_accum, c.warmup) == (2, 4, 0.05)
        assert c.lora_targets == LORA_TARGETS


def test_flags_override_the_file(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[train]\nepochs = 2\nlearning_rate = 0.001\nlora_targets = ["q_proj"]\n', encoding="utf-8")
    cfg = resolve_config(SFTRunConfig, REQ, load_config(f), {"epochs": 3, "learning_rate": None})
    assert cfg.epochs == 3.0 and cfg.learning_rate == 0.001 and cfg.lora_targets == ("q_proj",)
    j = tmp_path / "c.json"
    j.write_text(json.dumps({"beta": 0.5, "lora-r": 4}), encoding="utf-8")
    d = resolve_config(DPORunConfig, REQ, load_config(j))
    assert d.beta == 0.5 and d.lora_r == 4


@pytest.mark.parametrize(
    ("layer", "needle"),
    [
        ({"epoch": 1}, "unknown option `epoch`"),
        ({"epochs": "many"}, "`epochs` must be a number"),
        ({"batch_size": 0}, "`batch_size` must be positive"),
        ({"lora_r": -1}, "`lora_r` must be >= 0"),
        ({"optimizer": "sgd"}, "`optimizer`"),
        ({"load_in_4bit": "yes"}, "`load_in_4bit` must be true or false"),
    ],
)
def test_bad_values_name_the_option(layer: dict[str, object], needle: str) -> None:
    with pytest.raises(ConfigError, match=needle.replace("[", r"\[")):
        resolve_config(SFTRunConfig, REQ, layer)


def test_required_paths() -> None:
    with pytest.raises(ConfigError, match="`--data` is required"):
        resolve_config(SFTRunConfig, {"model": "m", "out": "o"})
    with pytest.raises(ConfigError, match="does not parse"):
        p = Path("/tmp/safenet-bad-config.json")
        p.write_text("{", encoding="utf-8")
        load_config(p)
