"""The paper's Table I presets and the 4-bit / 8-bit-AdamW substitutions of a machine without CUDA."""

from __future__ import annotations

import importlib.util
import re

import pytest

from safenet_core.models.hub import HUB_PRESETS, available_setup, resolve_model


def test_every_table_i_model_has_a_preset() -> None:
    titles = {p.title for p in HUB_PRESETS.values()}
    assert titles == {"Mistral-7B", "Mistral-Nemo", "Mistral-Small", "Llama-3.2-3B", "Llama-3.1-8B"}
    for p in HUB_PRESETS.values():
        assert re.fullmatch(r"[\w.-]+/[\w.-]+", p.repo), p.repo
        assert resolve_model(p.name) == p.repo


def test_the_paper_used_mistral_v0_3() -> None:
    assert HUB_PRESETS["mistral-7b-instruct-v0.3"].repo == "mistralai/Mistral-7B-Instruct-v0.3"


def test_other_references_pass_through() -> None:
    assert resolve_model("models/tiny") == "models/tiny"
    assert resolve_model("org/some-model") == "org/some-model"


def test_without_cuda_both_settings_are_substituted_and_said() -> None:
    s = available_setup(load_in_4bit=True, optimizer="adamw_8bit", cuda=False)
    assert (s.load_in_4bit, s.optimizer) == (False, "adamw")
    assert len(s.substitutions) == 2
    assert "4-bit" in s.substitutions[0] and "no CUDA" in s.substitutions[0]
    assert "8-bit AdamW" in s.substitutions[1] and "torch AdamW" in s.substitutions[1]


def test_nothing_requested_nothing_substituted() -> None:
    s = available_setup(load_in_4bit=False, optimizer="auto", cuda=False)
    assert (s.load_in_4bit, s.optimizer, s.substitutions) == (False, "auto", ())


def test_cuda_without_bitsandbytes_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "bitsandbytes" else real(name, *a)
    )
    s = available_setup(load_in_4bit=True, optimizer="adamw_8bit", cuda=True)
    assert not s.load_in_4bit and s.optimizer == "adamw"
    assert len(s.substitutions) == 2 and all("safenet[cuda]" in n for n in s.substitutions)


def test_cuda_with_bitsandbytes_keeps_the_paper_setup(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: object() if name == "bitsandbytes" else real(name, *a)
    )
    s = available_setup(load_in_4bit=True, optimizer="adamw_8bit", cuda=True)
    assert (s.load_in_4bit, s.optimizer, s.substitutions) == (True, "adamw_8bit", ())


def test_training_reads_the_same_availability(monkeypatch: pytest.MonkeyPatch) -> None:
    """`safenet train --optimizer adamw_8bit` is refused where available_setup would substitute."""
    pytest.importorskip("torch")
    from safenet_core.errors import ConfigError
    from safenet_core.models import hub
    from safenet_core.training.config import SFTRunConfig
    from safenet_core.training.trainers import _optimizer

    monkeypatch.setattr(hub, "_cuda_available", lambda: False)
    lines: list[str] = []
    assert _optimizer(SFTRunConfig(optimizer="auto"), lines.append) == "adamw_torch"
    assert "8-bit AdamW needs CUDA" in lines[0]
    with pytest.raises(ConfigError, match="adamw_8bit needs CUDA and bitsandbytes"):
        _optimizer(SFTRunConfig(optimizer="adamw_8bit"), lines.append)
