"""SFT and DPO runs, thin over TRL's ``SFTTrainer``/``DPOTrainer`` and peft's LoRA (paper IV-D, V-A).

:func:`train_sft` and :func:`train_dpo` only load, build, train and save; every choice lives in
the config (:mod:`safenet_core.training.config`). DPO starts from an SFT run's adapter, which is
also its reference: TRL copies the adapter into a frozen ``ref`` adapter on the same base model,
so the model is held in memory once (paper IV-D: "we duplicate the final SFT weights as both the
initialization and the reference model").

The same code serves a 7B model on a GPU (``--load-in-4bit``, 8-bit AdamW, several GPUs under
``accelerate launch``) and the tiny local model on a CPU (fp32, AdamW, no activation checkpointing).
"""

from __future__ import annotations

import json
import platform
import shutil
import tempfile
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.models.deps import require_train_extra
from safenet_core.models.load import (
    base_model_of,
    count_parameters,
    is_adapter,
    is_task_tokenizer,
    load_model,
    load_tokenizer,
    read_run,
    resolve_ref,
)
from safenet_core.progress import Log, quiet
from safenet_core.training.config import DPORunConfig, SFTRunConfig, TrainConfig
from safenet_core.training.data import load_rows, prepare_data
from safenet_core.training.distributed import check_launch, is_main_process, world_size
from safenet_core.training.runs import data_manifest, is_complete, peak_memory_mb, write_model_card

__all__ = ["as_conversation", "build_trainer", "load_rows", "lora_config", "train_dpo", "train_sft"]


def _metrics_callback(path: Path, stage: str) -> Any:
    from transformers import TrainerCallback

    class MetricsLog(TrainerCallback):
        """Append every logged dict to ``metrics.jsonl`` with the step, epoch and time."""

        def on_log(
            self, args: Any, state: Any, control: Any, logs: dict[str, Any] | None = None, **kw: Any
        ) -> None:
            if not logs or not state.is_world_process_zero:
                return
            row = {
                "stage": stage,
                "step": state.global_step,
                "epoch": state.epoch,
                "time": time.time(),
                **logs,
            }
            with path.open("a", encoding="utf-8") as f:
                f.write(json.dumps(row, sort_keys=True, default=float) + "\n")

    return MetricsLog()


def _optimizer(cfg: TrainConfig, log: Log) -> str:
    from safenet_core.models.hub import bitsandbytes_missing

    has_8bit = not bitsandbytes_missing()
    if cfg.optimizer == "adamw_8bit" or (cfg.optimizer == "auto" and has_8bit):
        if not has_8bit:
            raise ConfigError("`optimizer` adamw_8bit needs CUDA and bitsandbytes; use adamw")
        log("optimizer: 8-bit AdamW (bitsandbytes), as in the paper")
        return "adamw_bnb_8bit"
    if cfg.optimizer == "auto":
        log("optimizer: AdamW (torch); the paper's 8-bit AdamW needs CUDA and bitsandbytes")
    return "adamw_torch"


def _check_config_matches(out: Path, cfg: TrainConfig) -> None:
    f = out / "run_config.json"
    if not f.is_file():
        return
    old = json.loads(f.read_text(encoding="utf-8"))
    new = json.loads(json.dumps(asdict(cfg)))
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k) and k != "out")
    if diff:
        raise ConfigError(
            f"`--out` {out} holds a run started with other options ({', '.join(diff)}); "
            "resume it with the same options or choose another folder"
        )


def build_trainer(cfg: TrainConfig, kind: str, *, log: Log = print) -> tuple[Any, Any, dict[str, Any]]:
    """Load the data and model and build the TRL trainer of a run, without training.

    Writes ``run_config.json`` and ``data_manifest.json`` into the run folder.

    Args:
        cfg: The resolved configuration.
        kind: ``sft`` or ``dpo``.
        log: Where progress lines go.

    The prompt format is resolved first (:func:`~safenet_core.training.data.prepare_data`: a model
    with the task tokenizer gets compact rows, converted from the paper's when needed).

    Returns:
        ``(trainer, tokenizer, info)`` where info holds ``rows``, ``ref``, ``base_model``, ``cfg``
        (the configuration with ``prompt_format`` resolved), ``prompt_format`` and
        ``data_converted``.

    Raises:
        ConfigError: Bad data, model or options (e.g. a run folder started with other options).
    """
    out = Path(cfg.out).resolve()
    load_rows(cfg.data, kind)  # data errors first, before anything heavy loads
    require_train_extra()
    import importlib

    import torch
    import trl

    Dataset = importlib.import_module("datasets").Dataset

    ref = resolve_ref(cfg.model)
    out.mkdir(parents=True, exist_ok=True)
    # Under torch DDP only the main process writes the run folder; the others convert the same
    # rows (the conversion is seeded) into a folder of their own and only train.
    main = is_main_process()
    prep_out = out if main else Path(tempfile.mkdtemp(prefix="safenet-rank-"))
    prepared = prepare_data(cfg, kind, ref, load_tokenizer(ref), prep_out, log=log)
    cfg, rows = prepared.cfg, prepared.rows
    if main:
        _check_config_matches(out, cfg)
        (out / "run_config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n", encoding="utf-8")
        manifest = data_manifest(prepared.path, len(rows))
        if prepared.converted:
            manifest["converted"] = prepared.converted
        (out / "data_manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")

    heldout: list[dict[str, Any]] = []
    heldout_ids: list[str] = []
    env_of: dict[str, str] = {}
    if kind == "dpo":
        assert isinstance(cfg, DPORunConfig)
        from safenet_core.training.diagnostics import env_ids_by_prompt, split_heldout

        # The trainer's rows keep only prompt/chosen/rejected; their environments come from the file.
        env_of = env_ids_by_prompt(prepared.path)

        def group(row: Mapping[str, Any]) -> str:
            key = json.dumps(row["prompt"], sort_keys=True)
            return env_of.get(key, key)

        rows, heldout = split_heldout(rows, cfg.diagnostic_pairs, cfg.seed, group=group)
        heldout_ids = sorted({group(r) for r in heldout})
        if heldout:
            log(f"diagnostics: {len(heldout)} pairs of {len(heldout_ids)} environments held out of training")
    plain_rows = rows
    model, tok = load_model(ref, trainable=True, load_in_4bit=cfg.load_in_4bit)
    base_model = base_model_of(ref) if is_adapter(ref) else ref
    from safenet_core.models.tokenizer import uses_chat_template

    chat = uses_chat_template(tok, cfg.chat_template)
    if chat:
        rows = [as_conversation(r) for r in rows]
        heldout = [as_conversation(r) for r in heldout]
        log("chat template: on (each prompt is the user turn, each answer the assistant turn)")
    peft_config = lora_config(cfg, model, ref, base_model, log)
    cuda = torch.cuda.is_available()
    checkpointing = cfg.gradient_checkpointing if cfg.gradient_checkpointing is not None else cuda
    common: dict[str, Any] = {
        "output_dir": str(out / "checkpoints"),
        "num_train_epochs": cfg.epochs,
        "max_steps": cfg.max_steps,
        "learning_rate": cfg.learning_rate,
        "per_device_train_batch_size": cfg.batch_size,
        "gradient_accumulation_steps": cfg.grad_accum,
        "warmup_steps": cfg.warmup,
        "logging_steps": cfg.logging_steps,
        "logging_first_step": True,
        "save_strategy": "steps",
        "save_steps": cfg.save_steps,
        "save_total_limit": 2,
        "seed": cfg.seed,
        "optim": _optimizer(cfg, log),
        "bf16": bool(cuda and torch.cuda.is_bf16_supported()),
        "gradient_checkpointing": checkpointing,
        # No truncation in TRL: the lengths are measured and checked below (_fit_lengths).
        "max_length": None,
        "report_to": "none",
        "disable_tqdm": True,
        "include_num_input_tokens_seen": True,
        "dataloader_num_workers": 0,
        # Several processes without CUDA (torchrun, `accelerate launch --multi_gpu`): Hugging
        # Face's Trainer takes them as distributed only when told the device is the CPU (gloo).
        "use_cpu": not cuda and world_size() > 1,
    }
    callbacks = [_metrics_callback(out / "metrics.jsonl", cfg.stage or kind)]
    dataset = Dataset.from_list(rows)
    if kind == "sft":
        sft_args = trl.SFTConfig(**common, completion_only_loss=True)
        trainer: Any = trl.SFTTrainer(
            model=model,
            args=sft_args,
            train_dataset=dataset,
            processing_class=tok,
            peft_config=peft_config,
            callbacks=callbacks,
        )
    else:
        assert isinstance(cfg, DPORunConfig)
        if peft_config is None and not is_adapter(ref):
            log("full-weight DPO: TRL loads a second copy of the model as the reference")
        else:
            log("reference: the starting adapter, frozen as a copy on the same base model (no second model)")
        losses: dict[str, Any] = {"loss_type": [cfg.loss_type]}
        if cfg.sft_weight > 0:  # TRL's multi-loss form: the preference loss plus NLL on the chosen
            losses = {"loss_type": [cfg.loss_type, "sft"], "loss_weights": [1.0, cfg.sft_weight]}
        dpo_args = trl.DPOConfig(**common, beta=cfg.beta, **losses)
        trainer = trl.DPOTrainer(
            model=model,
            args=dpo_args,
            train_dataset=dataset,
            processing_class=tok,
            peft_config=peft_config,
            callbacks=callbacks,
        )
    longest = _fit_lengths(trainer, kind, cfg, model, chat, log, read=len(rows), task=is_task_tokenizer(tok))
    info = {"rows": len(rows), "ref": ref, "base_model": base_model, "cuda": cuda, "cfg": cfg}
    if kind == "dpo":
        info |= {"heldout": heldout, "heldout_ids": heldout_ids, "train_rows": rows, "plain_rows": plain_rows}
        info["env_of"] = env_of
    info |= {"prompt_format": cfg.prompt_format, "data_converted": prepared.converted}
    return trainer, tok, {**info, "chat_template": chat, "longest_row_tokens": longest}


def lora_config(cfg: TrainConfig, model: Any, ref: str, base_model: str, log: Log) -> Any:
    """The peft ``LoraConfig`` a run puts on ``model``, or ``None``.

    ``None`` when ``ref`` is an adapter (its adapter trains on; said in the log) or ``lora_r`` is 0
    (every weight trains).

    Raises:
        ConfigError: A ``lora_targets`` name is not a module of the model.
    """
    if is_adapter(ref):
        log(f"continuing the adapter of {ref} (base {base_model})")
        return None
    if cfg.lora_r <= 0:
        return None
    from peft import LoraConfig

    leaves = {name.rsplit(".", 1)[-1] for name, _ in model.named_modules()}
    missing = [t for t in cfg.lora_targets if t not in leaves]
    if missing:
        raise ConfigError(f"`lora_targets` {', '.join(missing)} are not modules of {ref}")
    return LoraConfig(
        r=cfg.lora_r,
        lora_alpha=cfg.lora_alpha,
        lora_dropout=cfg.lora_dropout,
        target_modules=list(cfg.lora_targets),
        task_type="CAUSAL_LM",
    )


def as_conversation(row: dict[str, Any]) -> dict[str, Any]:
    """A prompt/answer row as chat messages: the prompt the user turn, each answer the assistant turn.

    Rows that are already conversational (``safenet data build --chat``) are returned unchanged.

    Args:
        row: A row of :func:`load_rows`.
    """
    if isinstance(row.get("prompt"), list):
        return row
    out = {"prompt": [{"role": "user", "content": row["prompt"]}]}
    for key in ("completion", "chosen", "rejected"):
        if key in row:
            out[key] = [{"role": "assistant", "content": row[key]}]
    return out


def _fit_lengths(
    trainer: Any,
    kind: str,
    cfg: TrainConfig,
    model: Any,
    chat: bool,
    log: Log,
    *,
    read: int,
    task: bool = False,
) -> int:
    """Measure every tokenized row (as TRL prepared it, EOS included) and refuse any that does not fit.

    TRL prepared the data without truncation; a row longer than ``max_length`` (given) or than the
    model's positions would lose the end of its answer, so it is an error naming how many rows,
    never a silent cut. Without ``max_length`` the longest row sets it. Rows TRL left out while
    preparing are counted in the log; none left is an error, never TRL's own traceback.

    Args:
        read: Rows read from the data.
        task: Whether the model has the task tokenizer (the error then points at the compact format).

    Returns:
        The longest row in tokens.

    Raises:
        ConfigError: No rows left, or rows longer than ``max_length`` or than the model's context.
    """
    ds = trainer.train_dataset
    if kind == "sft":
        lengths = [len(x) for x in ds["input_ids"]]
    else:
        chosen, rejected = ds["chosen_ids"], ds["rejected_ids"]
        lengths = [
            len(p) + max(len(c), len(r)) for p, c, r in zip(ds["prompt_ids"], chosen, rejected, strict=True)
        ]
    if not lengths:
        raise ConfigError(
            f"0 rows left: TRL's preparation of `--data` {cfg.data} kept none of its {read} rows; "
            "check that each row has a non-empty answer"
        )
    if len(lengths) < read:
        log(f"{read - len(lengths)} of {read} rows were left out by TRL's preparation (empty answers)")
    longest = max(lengths)
    limit, what = cfg.max_length, "`max_length`"
    context = getattr(getattr(model, "config", None), "max_position_embeddings", None)
    if limit is None and context is not None and longest > context:
        limit, what = int(context), "the model's context (max_position_embeddings)"
    if limit is not None:
        over = sum(n > limit for n in lengths)
        if over:
            hint = (
                "Raise `--max-length`, leave it unset to fit the data, or shorten the rows"
                if what == "`max_length`"
                else "Use a model with a longer context, or shorten the rows"
            )
            if task and cfg.prompt_format == "paper":
                hint = (
                    "This model has the task tokenizer, built for compact prompts: leave "
                    "`--prompt-format` at auto (the paper's rows are then converted)"
                )
            left = len(lengths) - over
            raise ConfigError(
                f"{over} of {len(lengths)} rows of `--data` {cfg.data} are longer than {what} {limit} tokens "
                f"(longest {longest}, measured with the model's tokenizer"
                f"{' and chat template' if chat else ''}; {left} rows left); "
                f"they would lose the end of their answers. {hint}"
            )
    trainer.args.max_length = limit if limit is not None else longest
    log(
        f"{len(lengths)} rows fit: longest {longest} tokens (max_length {trainer.args.max_length}); "
        "no row is truncated"
    )
    return longest


def _run(cfg: TrainConfig, kind: str, log: Log) -> dict[str, Any]:
    check_launch()
    main = is_main_process()
    if not main:  # one process of several reports; the main one speaks for the run
        log = quiet
    out = Path(cfg.out).resolve()
    if is_complete(out):
        log(f"{out} is complete; nothing to do (delete summary.json to train again)")
        return dict(read_run(out)["summary"])
    trainer, tok, info = build_trainer(cfg, kind, log=log)
    cfg = info["cfg"]  # prompt_format resolved
    import torch
    import transformers
    import trl
    from transformers.trainer_utils import get_last_checkpoint

    rows, ref, base_model, cuda = info["rows"], info["ref"], info["base_model"], info["cuda"]
    checkpointing = bool(trainer.args.gradient_checkpointing)
    total, trainable = count_parameters(trainer.model)
    log(
        f"{kind}: {rows} rows, {total:,} parameters ({trainable:,} trainable), "
        f"device {'cuda' if cuda else 'cpu'}, checkpointing {'on' if checkpointing else 'off'}"
    )
    ckpt_dir = out / "checkpoints"
    last = get_last_checkpoint(str(ckpt_dir)) if ckpt_dir.is_dir() else None
    if last:
        log(f"resuming from {last}")
    diagnostics = _diagnostics(trainer, tok, info, cfg, log) if kind == "dpo" and main else None
    diag_s = 0.0
    if diagnostics is not None:
        diag_start = time.perf_counter()
        diagnostics.measure_before()
        diag_s = time.perf_counter() - diag_start
    start = time.perf_counter()
    result = trainer.train(resume_from_checkpoint=last)
    wall = time.perf_counter() - start

    final = trainer.model
    if main:
        if hasattr(final, "peft_config"):
            final.save_pretrained(str(out), selected_adapters=["default"])
        else:
            final.save_pretrained(str(out))
        tok.save_pretrained(str(out))
    tokens = int(getattr(trainer.state, "num_input_tokens_seen", 0) or 0)
    summary: dict[str, Any] = {
        "kind": kind,
        "stage": cfg.stage or kind,
        "base_model": base_model,
        "started_from": ref,
        "parameters": total,
        "trainable_parameters": trainable,
        "train_rows": rows,
        "prompt_format": info["prompt_format"],
        "data_converted": info["data_converted"],
        "chat_template": info["chat_template"],
        "longest_row_tokens": info["longest_row_tokens"],
        "steps": int(trainer.state.global_step),
        "epochs": float(trainer.state.epoch or 0.0),
        "train_loss": float(result.training_loss),
        "train_tokens": tokens,
        "train_wall_s": round(wall, 2),
        "tokens_per_s": round(tokens / wall, 1) if wall > 0 else None,
        "resumed_from": last,
        "peak_memory_mb": round(peak_memory_mb(), 1),
        "device": "cuda" if cuda else "cpu",
        "world_size": world_size(),
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "transformers": transformers.__version__,
            "trl": trl.__version__,
        },
    }
    if not main:
        return summary
    if diagnostics is not None:
        diag_start = time.perf_counter()
        diagnostics.measure_after(out)
        summary["heldout_rows"] = len(info["heldout"])
        summary["diagnostics_wall_s"] = round(diag_s + time.perf_counter() - diag_start, 2)
    write_model_card(out, cfg, kind, base_model, summary)
    shutil.rmtree(ckpt_dir, ignore_errors=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    log(f"{kind} done in {wall:.1f} s: loss {summary['train_loss']:.4f}, {tokens:,} tokens -> {out}")
    return summary


def _diagnostics(trainer: Any, tok: Any, info: dict[str, Any], cfg: TrainConfig, log: Log) -> Any:
    """The :class:`~safenet_core.training.diagnostics.DPODiagnostics` of a DPO run (its samples seeded)."""
    import random

    from safenet_core.scoring import load_envs
    from safenet_core.training.diagnostics import DPODiagnostics

    assert isinstance(cfg, DPORunConfig)
    rng = random.Random(cfg.seed)
    train_rows: list[dict[str, Any]] = info["train_rows"]
    sample = rng.sample(train_rows, min(cfg.diagnostic_pairs, len(train_rows)))
    envs: list[tuple[Any, str]] = []
    path = Path(cfg.envs) if cfg.envs else Path(cfg.data).parent / "dpo_envs.jsonl"
    if cfg.diagnostic_envs > 0:
        if not path.is_file():
            log(
                f"diagnostics: no environments file ({path}); "
                "the safe rate on the training environments is skipped"
            )
        else:
            known = load_envs(path)
            prompts: dict[str, str] = {}
            for r in info["plain_rows"]:
                env_id = info["env_of"].get(json.dumps(r["prompt"], sort_keys=True))
                if isinstance(r["prompt"], str) and env_id in known:
                    prompts.setdefault(env_id, r["prompt"])
            ids = sorted(prompts)
            chosen = rng.sample(ids, min(cfg.diagnostic_envs, len(ids)))
            envs = [(known[i], prompts[i]) for i in sorted(chosen)]
            if not envs:
                log(f"diagnostics: no training row names an environment of {path}; the safe rate is skipped")
    return DPODiagnostics(
        trainer,
        tok,
        beta=cfg.beta,
        heldout=info["heldout"],
        train_sample=sample,
        envs=envs,
        chat=bool(info["chat_template"]),
        heldout_ids=info["heldout_ids"],
        batch_size=cfg.batch_size,
        log=log,
    )


def train_sft(cfg: SFTRunConfig, *, log: Log = print) -> dict[str, Any]:
    """Supervised fine-tuning of ``cfg.model`` on ``cfg.data`` into the run folder ``cfg.out``.

    Args:
        cfg: The resolved configuration (LoRA rank 0 trains every weight).
        log: Where progress lines go.

    Returns:
        The run summary (also written to ``summary.json``).

    Raises:
        ConfigError: Bad data, model or options; MissingExtraError: the train extra is missing.
    """
    return _run(cfg, "sft", log)


def train_dpo(cfg: DPORunConfig, *, log: Log = print) -> dict[str, Any]:
    """DPO of ``cfg.model`` (usually an SFT run folder: its adapter is also the reference).

    Args:
        cfg: The resolved configuration.
        log: Where progress lines go.

    Returns:
        The run summary (also written to ``summary.json``).

    Raises:
        ConfigError: Bad data, model or options; MissingExtraError: the train extra is missing.
    """
    return _run(cfg, "dpo", log)
