"""Loading a run folder that did not finish: the message names the right command and checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.models.load import resolve_ref


def _unfinished(tmp_path: Path, config: dict, checkpoints: tuple[int, ...]) -> str:
    run = tmp_path / "run"
    run.mkdir()
    (run / "run_config.json").write_text(json.dumps(config), encoding="utf-8")
    for step in checkpoints:
        (run / "checkpoints" / f"checkpoint-{step}").mkdir(parents=True)
    (run / "checkpoints" / "runs").mkdir(parents=True, exist_ok=True)  # not a checkpoint
    from safenet_core.models.load import load_tokenizer

    with pytest.raises(ConfigError) as e:
        load_tokenizer(resolve_ref(str(run)))
    return str(e.value)


@pytest.mark.parametrize(
    ("config", "kind"),
    [
        ({"data": "d.jsonl", "model": "m"}, "sft"),
        ({"data": "d.jsonl", "model": "m", "beta": 0.2}, "dpo"),
        # GRPO's options have a beta as well: it was told to resume with `train dpo`.
        ({"data": "d.jsonl", "model": "m", "beta": 0.0, "num_generations": 8}, "grpo"),
    ],
)
def test_an_unfinished_run_names_its_own_command(tmp_path: Path, config: dict, kind: str) -> None:
    msg = _unfinished(tmp_path, config, (40, 80, 120))
    assert f"rerun `safenet train {kind} --data d.jsonl --model m --out {tmp_path / 'run'}`" in msg
    # The last checkpoint by step: by name checkpoint-80 sorted after checkpoint-120.
    assert "its last checkpoint is checkpoint-120" in msg
