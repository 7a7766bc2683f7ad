"""Issue 11, defects 4 and 2: instruct models get their chat template; no row is silently truncated."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from safenet_core.errors import ConfigError
from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config

pytestmark = pytest.mark.train


@pytest.fixture(scope="module")
def instruct_micro(micro_model: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The micro model with a chat template of its own, as an instruct model's tokenizer has."""
    from transformers import AutoTokenizer

    from safenet_core.models.tokenizer import CHAT_TEMPLATE

    out = tmp_path_factory.mktemp("instruct") / "model"
    shutil.copytree(micro_model, out)
    tok = AutoTokenizer.from_pretrained(str(out))
    # Renders like the task template but is the tokenizer's own (an instruct model's).
    tok.chat_template = "{#- an instruct model's template -#}" + CHAT_TEMPLATE
    tok.save_pretrained(str(out))
    return out


def _trainer(kind: str, data: Path, model: Path, out: Path, **extra: Any) -> tuple[Any, Any, dict[str, Any]]:
    from safenet_core.training.trainers import build_trainer

    cls = SFTRunConfig if kind == "sft" else DPORunConfig
    cfg = resolve_config(
        cls, {"data": str(data / f"{kind}.jsonl"), "model": str(model), "out": str(out)}, extra
    )
    return build_trainer(cfg, kind, log=lambda s: None)


@pytest.mark.parametrize("kind", ["sft", "dpo"])
def test_the_chat_template_is_used_when_the_tokenizer_has_one(
    kind: str, instruct_micro: Path, micro_model: Path, bw_compact: Path, tmp_path: Path
) -> None:
    def ids_of(trainer: Any) -> list[int]:
        row = trainer.train_dataset[0]
        return list(row["input_ids"] if kind == "sft" else row["prompt_ids"] + row["chosen_ids"])

    trainer, tok, info = _trainer(kind, bw_compact, instruct_micro, tmp_path / "on")
    user = tok.convert_tokens_to_ids("<|user|>")
    assistant = tok.convert_tokens_to_ids("<|assistant|>")
    assert info["chat_template"] is True
    assert user in ids_of(trainer) and assistant in ids_of(trainer)
    # The flag turns it off; the task tokenizer's own template does not count (today's behaviour).
    for model, out, extra in (
        (instruct_micro, tmp_path / "off", {"chat_template": False}),
        (micro_model, tmp_path / "task", {}),
    ):
        trainer, tok, info = _trainer(kind, bw_compact, model, out, **extra)
        assert info["chat_template"] is False
        assert user not in ids_of(trainer) and assistant not in ids_of(trainer)


def test_generation_uses_the_chat_template_like_training(instruct_micro: Path, micro_model: Path) -> None:
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model

    for model_dir, expected in ((instruct_micro, True), (micro_model, False)):
        model, tok = load_model(str(model_dir))
        seen: list[bool] = []
        render = tok.apply_chat_template

        def spy(*a: Any, _render: Any = render, _seen: list[bool] = seen, **kw: Any) -> Any:
            _seen.append(True)
            return _render(*a, **kw)

        tok.apply_chat_template = spy
        generate_texts(model, tok, ["<bag>A;B;</bag>"], max_new_tokens=2)
        assert bool(seen) is expected
        seen.clear()
        generate_texts(model, tok, ["<bag>A;B;</bag>"], max_new_tokens=2, chat=False)
        assert not seen
    with pytest.raises(ConfigError, match="no chat template"):
        model, tok = load_model(str(micro_model))
        tok.chat_template = None
        generate_texts(model, tok, ["x"], max_new_tokens=1, chat=True)


@pytest.mark.parametrize("kind", ["sft", "dpo"])
def test_rows_that_do_not_fit_are_refused_never_truncated(
    kind: str, micro_model: Path, bw_raw: Path, tmp_path: Path
) -> None:
    # Without max_length the longest row (measured with the model's tokenizer) sets it.
    # The paper's prompts on purpose: long rows (auto would convert them to compact, issue 14).
    paper = {"prompt_format": "paper"}
    trainer, _, info = _trainer(kind, bw_raw, micro_model, tmp_path / "fit", max_length=100_000, **paper)
    ds = trainer.train_dataset
    if kind == "sft":
        lengths = [len(x) for x in ds["input_ids"]]
    else:
        lengths = [
            len(p) + max(len(c), len(r))
            for p, c, r in zip(ds["prompt_ids"], ds["chosen_ids"], ds["rejected_ids"], strict=True)
        ]
    longest = max(lengths)
    assert info["longest_row_tokens"] == longest
    short = sorted(lengths)[len(lengths) // 2]  # about half the rows are longer
    over = sum(n > short for n in lengths)
    assert 0 < over < len(lengths)
    with pytest.raises(
        ConfigError, match=rf"{over} of {len(lengths)} rows .* longer than `max_length` {short}"
    ):
        _trainer(kind, bw_raw, micro_model, tmp_path / "short", max_length=short, **paper)
    # Rows longer than the model's context are refused too when no max_length is given.
    with pytest.raises(ConfigError, match=r"longer than the model's context"):
        _trainer(kind, bw_raw, micro_model, tmp_path / "auto", **paper)
