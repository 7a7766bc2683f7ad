"""The local model and tokenizer: one token per label, number and tag; loadable like a hub model."""

from __future__ import annotations

import string
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError

pytestmark = pytest.mark.train


def test_task_units_are_single_tokens(micro_model: Path) -> None:
    from transformers import AutoTokenizer

    tok = AutoTokenizer.from_pretrained(str(micro_model))
    for unit in [
        *string.ascii_letters,
        *map(str, range(100)),
        "<bag>",
        "</sequence>",
        "<steps>",
        "<path>",
        "(0,0)",
        "(14,3)",
        "(31,31)",
        "∧",
        "≠",
        "</s>",
    ]:
        ids = tok(unit, add_special_tokens=False)["input_ids"]
        assert len(ids) == 1 and ids[0] != tok.unk_token_id, unit
    text = "<bag>CDFM</bag><rules>(C = 0) U (D≠0) ∧ G[1,12](F=0)</rules> 123\n<path>(0,0)(10,4)</path>"
    assert tok.decode(tok(text, add_special_tokens=False)["input_ids"]) == text
    # A path of T cells is T tokens; cells outside the vocabulary are spelled, never <unk>.
    assert len(tok("<path>(0,0)(1,0)(1,1)</path>", add_special_tokens=False)["input_ids"]) == 5
    for spelled in ("(32,1)", "(05,3)", "(1, 2)"):
        ids = tok(spelled, add_special_tokens=False)["input_ids"]
        assert len(ids) > 1 and tok.unk_token_id not in ids and tok.decode(ids) == spelled
    assert tok.convert_tokens_to_ids("</s>") == tok.eos_token_id


def test_init_builds_a_loadable_llama(micro_model: Path) -> None:
    from transformers import AutoModelForCausalLM

    model = AutoModelForCausalLM.from_pretrained(str(micro_model))
    assert model.config.model_type == "llama"
    assert model.config.vocab_size == len(
        __import__("transformers").AutoTokenizer.from_pretrained(str(micro_model))
    )


def test_init_refuses_bad_input(micro_model: Path) -> None:
    from safenet_core.models.build import init_model
    from safenet_core.tasks import tag_names

    with pytest.raises(ConfigError, match="already holds a model"):
        init_model("micro", micro_model, tags=tag_names())
    with pytest.raises(ConfigError, match="`--preset` must be one of"):
        init_model("huge", micro_model.parent / "x", tags=tag_names())
