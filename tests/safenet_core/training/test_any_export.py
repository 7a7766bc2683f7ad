"""Issue 14: any export trains any model; half-finished run folders say so.

A session export is in the paper's format (1,700+ tokens a row for the task tokenizer); a model
with the task tokenizer gets it converted to the compact format, a model with a tokenizer of its
own gets the paper's prompts at a length measured from the data.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from session_support import planner_goldens

from safenet_core.annotation.export import export_session
from safenet_core.cli import main
from safenet_core.errors import ConfigError
from safenet_core.training.data import data_format, load_rows, prepare_data

pytestmark = pytest.mark.train


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("export")
    out = root / "export"
    export_session(planner_goldens(root / "sessions", "two", {"blockworld": 2}, seed=0), out)
    return out / "blockworld"


@pytest.fixture(scope="module")
def hub_style(export: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A micro Llama with a byte-level BPE tokenizer of its own (as a pre-trained hub model has)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import LlamaConfig, LlamaForCausalLM, PreTrainedTokenizerFast

    texts = [r["prompt"] + r["completion"] for r in load_rows(export / "sft.jsonl", "sft")]
    backend = Tokenizer(models.BPE())
    backend.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    backend.decoder = decoders.ByteLevel()
    backend.train_from_iterator(
        texts, trainers.BpeTrainer(vocab_size=400, special_tokens=["<pad>", "</s>"], show_progress=False)
    )
    tok = PreTrainedTokenizerFast(tokenizer_object=backend, eos_token="</s>", pad_token="<pad>")
    config = LlamaConfig(
        vocab_size=len(tok),
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        num_key_value_heads=2,
        intermediate_size=64,
        max_position_embeddings=4096,
        eos_token_id=tok.eos_token_id,
        pad_token_id=tok.pad_token_id,
    )
    out = tmp_path_factory.mktemp("hub") / "model"
    LlamaForCausalLM(config).save_pretrained(str(out))
    tok.save_pretrained(str(out))
    return out


def _train(kind: str, data: Path, model: Path, out: Path, *extra: str) -> int:
    """``safenet train KIND`` through the command line's own entry point."""
    return main(["train", kind, "--data", str(data), "--model", str(model), "--out", str(out), *extra])


def _summary(run: Path) -> dict[str, object]:
    return dict(json.loads((run / "summary.json").read_text()))


def test_a_session_export_trains_the_micro_model_then_dpo_from_its_run(
    export: Path, micro_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Before the fix: "2 of 2 rows ... longer than the model's context 1024" (and, at first, TRL's
    # `num_samples=0` traceback), then "run_sft is not a model folder".
    sft, dpo = tmp_path / "run_sft", tmp_path / "run_dpo"
    rc = _train("sft", export / "sft.jsonl", micro_model, sft, "--max-steps", "2", "--logging-steps", "1")
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "prompt format: compact" in out and "converting" in out
    summary = _summary(sft)
    assert summary["prompt_format"] == "compact" and summary["steps"] == 2
    converted = summary["data_converted"]
    assert isinstance(converted, dict) and converted["from"] == str((export / "sft.jsonl").resolve())
    # Evaluation reads the format from the run's config; the rows trained on are compact.
    assert json.loads((sft / "run_config.json").read_text())["prompt_format"] == "compact"
    assert data_format(load_rows(converted["to"], "sft"), "x") == "compact"
    manifest = json.loads((sft / "data_manifest.json").read_text())
    assert manifest["converted"] == converted and manifest["rows"] == 2

    rc = _train("dpo", export / "dpo.jsonl", sft, dpo, "--max-steps", "2", "--logging-steps", "1")
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "the format run_sft was trained in" in out
    assert _summary(dpo)["prompt_format"] == "compact" and _summary(dpo)["steps"] == 2


def test_a_hub_style_model_gets_the_papers_prompts_at_a_measured_length(
    export: Path, hub_style: Path, tmp_path: Path
) -> None:
    from transformers import AutoTokenizer

    from safenet_core.training.config import SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_sft

    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(export / "sft.jsonl"), "model": str(hub_style), "out": str(tmp_path / "r")},
        {"max_steps": 1, "batch_size": 2, "grad_accum": 1},
    )
    logs: list[str] = []
    summary = train_sft(cfg, log=logs.append)
    assert summary["prompt_format"] == "paper" and summary["data_converted"] is None
    tok = AutoTokenizer.from_pretrained(str(hub_style))
    rows = load_rows(export / "sft.jsonl", "sft")
    measured = max(len(tok(r["prompt"] + r["completion"])["input_ids"]) for r in rows)
    # TRL adds the EOS token; nothing is cut.
    assert summary["longest_row_tokens"] in (measured, measured + 1)
    assert any("2 rows fit" in line for line in logs)


def test_rows_past_the_context_are_counted_and_no_row_left_is_one_error_line(
    export: Path, hub_style: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import shutil

    short = tmp_path / "short"
    shutil.copytree(hub_style, short)
    config = json.loads((short / "config.json").read_text())
    config["max_position_embeddings"] = 64
    (short / "config.json").write_text(json.dumps(config))
    rc = _train("sft", export / "sft.jsonl", short, tmp_path / "r", "--max-steps", "1")
    err = capsys.readouterr().err.strip().splitlines()  # after the libraries' progress bars
    assert rc == 2 and "Traceback" not in "\n".join(err)
    assert [line for line in err if line.startswith("error:")] == [err[-1]]
    assert err[-1].startswith("error: 2 of 2 rows") and "0 rows left" in err[-1]
    assert "the model's context (max_position_embeddings) 64 tokens" in err[-1]


def test_a_half_finished_run_folder_says_so_and_how_to_resume(
    export: Path, micro_model: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The paper's rows do not fit the micro model: the run fails after writing its config.
    run = tmp_path / "run_sft"
    assert _train("sft", export / "sft.jsonl", micro_model, run, "--prompt-format", "paper") == 2
    err = capsys.readouterr().err
    assert "task tokenizer" in err and "--prompt-format" in err
    assert (run / "run_config.json").is_file() and not (run / "summary.json").exists()
    rc = _train("dpo", export / "dpo.jsonl", run, tmp_path / "d")
    err = capsys.readouterr().err
    assert rc == 2 and "not a model folder" not in err
    assert f"{run} is a run folder whose training did not finish: no summary.json and no weights" in err
    assert f"rerun `safenet train sft --data {export / 'sft.jsonl'} --model {micro_model} --out {run}`" in err


def test_formats_are_read_from_the_rows_and_compact_does_not_turn_back(
    export: Path, bw_compact: Path, micro_model: Path, tmp_path: Path
) -> None:
    from safenet_core.models.load import is_task_tokenizer, load_tokenizer
    from safenet_core.training.config import SFTRunConfig, resolve_config

    paper, compact = load_rows(export / "sft.jsonl", "sft"), load_rows(bw_compact / "sft.jsonl", "sft")
    assert data_format(paper, "p") == "paper" and data_format(compact, "c") == "compact"
    with pytest.raises(ConfigError, match="mixes compact and paper"):
        data_format(paper + compact, "m")
    tok = load_tokenizer(str(micro_model))
    assert is_task_tokenizer(tok)
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(bw_compact / "sft.jsonl"), "model": str(micro_model), "out": str(tmp_path)},
        {"prompt_format": "paper"},
    )
    with pytest.raises(ConfigError, match="cannot be turned back"):
        prepare_data(cfg, "sft", str(micro_model), tok, tmp_path, log=lambda s: None)
    # A file that is not a dataset folder's sft/dpo file does not convert silently.
    lone = tmp_path / "rows.jsonl"
    lone.write_text((export / "sft.jsonl").read_text())
    cfg = resolve_config(SFTRunConfig, {"data": str(lone), "model": str(micro_model), "out": str(tmp_path)})
    with pytest.raises(ConfigError, match=r"only the sft\.jsonl and dpo\.jsonl"):
        prepare_data(cfg, "sft", str(micro_model), tok, tmp_path, log=lambda s: None)
