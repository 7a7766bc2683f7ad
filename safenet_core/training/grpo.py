"""GRPO with the reward machine as the reward: online RL over TRL's ``GRPOTrainer`` (beyond the paper).

The paper trains with SFT then DPO on fixed preference pairs. The reward machine is exact and
fast, which is what online reinforcement learning needs: :func:`train_grpo` samples
``num_generations`` answers per prompt from the policy (usually an SFT run), scores them all with
the specification of the prompt's environment, and moves the policy toward the answers that score
above their group's mean (GRPO's group-relative advantage). The reward is
:class:`~safenet_core.reward.TRLReward`'s: every safe answer above every unsafe one, every
unsafe one above every invalid one (:class:`PlanReward` only scores a batch in one call per
environment instead of one per answer, and counts the classes). Among block-world unsafe answers
:class:`PlanReward` orders as the DPO pairs do (:func:`unsafe_rank_reward`): the machine's
shaping of satisfied sub-constraints would reward how high a block ends up.

A run folder has the same contract as ``safenet train sft|dpo`` (:mod:`safenet_core.training.runs`):
``run_config.json``, ``data_manifest.json``, ``metrics.jsonl`` (one row per logged step with
``reward``, ``reward_std``, ``safe_fraction``, ``unsafe_fraction``, ``invalid_fraction`` and TRL's
own GRPO metrics), the adapter, the model card and ``summary.json``; rerunning the command resumes
from the last checkpoint.

Prompts come from the files the project writes: ``sft.jsonl`` or ``base.jsonl`` rows (``prompt``
and ``env_id``; the answer columns are ignored and repeated prompts count once), or environment
rows (``sft_envs.jsonl``, ``test.jsonl``), whose prompts are written in ``--prompt-format``.

The run's options, :class:`GRPORunConfig`, live beside this trainer in
:mod:`safenet_core.training.grpo_config` (as TRL keeps ``GRPOConfig`` beside ``GRPOTrainer``) and
are exported here too.
"""

from __future__ import annotations

import json
import math
import platform
import shutil
import time
from collections import Counter, defaultdict
from collections.abc import Mapping, Sequence
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.domains.common import file_sha256, iter_jsonl
from safenet_core.errors import ConfigError, NotFoundError
from safenet_core.progress import Log, quiet
from safenet_core.reward.machine import RewardConfig
from safenet_core.reward.trl import TRLReward, completion_text
from safenet_core.scoring import Env, env_from_json, load_envs, trl_decode
from safenet_core.scoring.formats import PromptFormat, prompt_for, requested_format
from safenet_core.stl import stack_traces
from safenet_core.stl.formula import Formula
from safenet_core.tasks import task_of
from safenet_core.training.distributed import check_launch, is_main_process, world_size
from safenet_core.training.grpo_config import (
    LOSS_TYPES,
    REWARD_KINDS,
    GRPORunConfig,
    config_from_file_and_flags,
    resolve_grpo_config,
)
from safenet_core.training.runs import data_manifest, is_complete, peak_memory_mb, write_model_card

__all__ = [
    "LOSS_TYPES",
    "OUTCOME_REWARDS",
    "REWARD_KINDS",
    "GRPORunConfig",
    "PlanReward",
    "build_grpo_trainer",
    "config_from_file_and_flags",
    "load_prompts",
    "prompt_style",
    "resolve_grpo_config",
    "strict_decode",
    "train_grpo",
    "unsafe_rank_reward",
]

# The rewards of reward_kind "outcome", by verdict.
OUTCOME_REWARDS = {"safe": 1.0, "unsafe": 0.0, "invalid": -1.0}
# Tasks whose unsafe answers rank by :meth:`Task.rank_unsafe`'s ``(-violated, margin)`` rather than by the
# reward machine's total (path planning and multi-robot rank by the total itself).
_RANKED_TASKS = frozenset({"blockworld"})


def unsafe_rank_reward(violated: float, margin: float, config: RewardConfig) -> float:
    """The reward of an unsafe answer ranked as the DPO pairs rank it: violations, then time margin.

    ``r_lo·violated + |r_lo| / (2·(1 + |margin| / scale))``: each violation costs ``|r_lo|``, and the
    margin (``<= 0``; :func:`~safenet_core.datasets.blockworld.rank_orders`) adds less than half of
    that, more the nearer it is to 0 (nothing at ``-inf``). So fewer violations always score higher
    whatever the margins, equal ranks score equally, and every value stays between the machine's
    bounds: below ``r_lo / 2 < 0 <= r_up`` (safe) and from ``violated·r_lo >= m·r_lo`` up, above
    an invalid answer's ``(m + 1)·r_lo``.

    Args:
        violated: Violated sub-constraints (at least 1).
        margin: Their summed robustness on the clock encoding (``<= 0``, may be ``-inf``).
        config: The reward configuration (``r_lo``, ``scale``).
    """
    bonus = -config.r_lo / (2.0 * (1.0 + abs(margin) / config.scale)) if math.isfinite(margin) else 0.0
    return config.r_lo * violated + bonus


class PlanReward(TRLReward):
    """:class:`~safenet_core.reward.TRLReward`, scoring a batch with one reward-machine call per environment.

    Values are TRLReward's (``(m + 1)·r_lo`` for an invalid answer, the machine's total reward
    otherwise: safe > unsafe > invalid); the G answers to one prompt share a specification, so their
    traces are stacked and scored together. Each call also reports the fraction of safe, unsafe
    and invalid answers and the seconds it took, through TRL's ``log_metric`` when given.

    With ``outcome=True`` the value is the verdict's alone (:data:`OUTCOME_REWARDS`).

    Given ``envs``, a block-world unsafe answer is instead scored by the key its task ranks unsafe
    answers with for the DPO pairs (:meth:`~safenet_core.tasks.base.Task.rank_unsafe`: fewer
    violated rules, then the time margin), through :func:`unsafe_rank_reward`: on the block-world
    trace the robustness of ``X ≠ 0`` is X's position, so the machine's tanh shaping of the
    satisfied sub-constraints would order unsafe answers of one violation class by how high a block
    ends up. Safe and invalid answers, and the other tasks' answers, keep the machine's values.

    Args:
        decode: ``decode(text, row) -> (formula, trace | None)`` as for TRLReward.
        config: Reward configuration shared by all specifications.
        outcome: Reward the verdict only (1 safe, 0 unsafe, −1 invalid).
        envs: The environments by id (the rows' ``env_id``), to rank block-world unsafe answers.
    """

    __name__ = "safenet_stl_reward"

    def __init__(
        self,
        decode: Any,
        config: RewardConfig | None = None,
        *,
        outcome: bool = False,
        envs: Mapping[str, Env] | None = None,
    ) -> None:
        super().__init__(decode, config)
        self.outcome = outcome
        self.envs = envs or {}
        self.seconds = 0.0
        self.calls = 0
        self.counts = {"safe": 0, "unsafe": 0, "invalid": 0}

    def classify(self, completions: Sequence[Any], **kwargs: Any) -> tuple[list[float], list[str]]:
        """Rewards and classes (``safe``/``unsafe``/``invalid``) of a batch of completions.

        Args:
            completions: Texts, or conversational ``[{"role", "content"}]`` completions.
            **kwargs: The dataset's other columns as lists, one value per completion.
        """
        n = len(completions)
        cols = {
            k: v
            for k, v in kwargs.items()
            if isinstance(v, Sequence) and not isinstance(v, str) and len(v) == n
        }
        rewards = np.empty(n, dtype=np.float64)
        status = ["invalid"] * n
        # Keyed by the formula object's id: the answers to one prompt share their environment's
        # formula object, and hashing a formula tree walks all of it (a tenth of the call's time).
        formulas: dict[int, Formula] = {}
        groups: dict[int, list[tuple[int, Mapping[str, Any]]]] = defaultdict(list)
        floors: dict[int, float] = {}
        for i, completion in enumerate(completions):
            row = {k: v[i] for k, v in cols.items()}
            formula, trace = self.decode(completion_text(completion), row)
            key = id(formula)
            formulas[key] = formula
            if trace is None:
                if key not in floors:
                    floors[key] = (len(self._machine(formula).constraints) + 1) * self.config.r_lo
                rewards[i] = floors[key]
                continue
            groups[key].append((i, trace))
        for key, items in groups.items():  # one pass per formula over answers of every length
            machine = self._machine(formulas[key])
            total, safe = machine.rewards(stack_traces([t for _, t in items], machine.signals))
            total = np.broadcast_to(total, (len(items),))
            safe = np.broadcast_to(safe, (len(items),))
            for (i, _), r, ok in zip(items, total, safe, strict=True):
                rewards[i] = r
                status[i] = "safe" if ok else "unsafe"
        if self.outcome:
            return [OUTCOME_REWARDS[s] for s in status], status
        if self.envs:
            self._rank_unsafe(rewards, status, completions, cols.get("env_id"))
        return rewards.tolist(), status

    def _rank_unsafe(
        self, rewards: np.ndarray, status: list[str], completions: Sequence[Any], env_ids: Any
    ) -> None:
        """Score the unsafe answers of ranked tasks by their rank (:func:`unsafe_rank_reward`), in place."""
        if env_ids is None:
            return
        by_env: dict[str, list[int]] = defaultdict(list)
        for i, s in enumerate(status):
            env = self.envs.get(str(env_ids[i])) if s == "unsafe" else None
            if env is not None and task_of(env).name in _RANKED_TASKS:
                by_env[env.id].append(i)
        for env_id, idx in by_env.items():
            env = self.envs[env_id]
            task = task_of(env)
            plans = [task.parse(completion_text(completions[i])).plan for i in idx]
            for i, (neg_violated, margin) in zip(idx, task.rank_unsafe(env, plans), strict=True):
                rewards[i] = unsafe_rank_reward(-neg_violated, margin, self.config)

    def __call__(self, completions: Sequence[Any], **kwargs: Any) -> list[float]:
        start = time.perf_counter()
        rewards, status = self.classify(completions, **kwargs)
        seconds = time.perf_counter() - start
        self.seconds += seconds
        self.calls += 1
        for s in status:
            self.counts[s] += 1
        log_metric = kwargs.get("log_metric")
        if callable(log_metric) and status:
            for s in ("safe", "unsafe", "invalid"):
                log_metric(f"{s}_fraction", status.count(s) / len(status))
            log_metric("reward_seconds", seconds)
        return rewards


def strict_decode(envs: Mapping[str, Env]) -> Any:
    """A ``decode`` that calls an answer invalid unless it is exactly in the format its prompt asks for
    (:func:`~safenet_core.scoring.trl_decode` with ``strict=True``).

    Args:
        envs: Environments by id.
    """
    return trl_decode(envs, strict=True)


def _load_envs(cfg: GRPORunConfig) -> dict[str, Env]:
    files = cfg.env_files()
    envs: dict[str, Env] = {}
    for f in files:
        if not f.is_file():
            raise NotFoundError(f"`--envs` {f}: no such file")
        for k, v in load_envs(f).items():
            envs.setdefault(k, v)
    return envs


def prompt_style(path: str | Path) -> PromptFormat | None:
    """The prompt format most ``prompt`` rows of a file ask for (``None``: no row has a known one).

    Args:
        path: A JSON Lines file of prompt rows or environments.
    """
    counts: Counter[str] = Counter()
    for _, obj in iter_jsonl(path):
        fmt = requested_format(obj["prompt"]) if "prompt" in obj else None
        if fmt is not None:
            counts[fmt.style] += 1
    style = counts.most_common(1)[0][0] if counts else None
    return "compact" if style == "compact" else "paper" if style == "paper" else None


def load_prompts(
    path: str | Path, envs: dict[str, Env], prompt_format: PromptFormat, *, strict: bool = True
) -> tuple[list[dict[str, Any]], int]:
    """The distinct ``{"prompt", "env_id"}`` rows of a prompts file, every prompt in ``prompt_format``.

    Rows with a ``prompt`` need an ``env_id`` found in ``envs``; a prompt in the other format (or,
    for strict rewards, in no format a task knows) is written again from its environment, which
    holds everything a prompt says. Environment rows (``task`` and its fields) get the prompt of
    ``prompt_format`` and are added to ``envs``.

    Args:
        path: A JSON Lines file (sft.jsonl, base.jsonl, or a file of environments).
        envs: Environments by id (extended in place by environment rows).
        prompt_format: ``paper`` or ``compact``: what the prompts ask for.
        strict: Rewards will be strict: every prompt must name an answer format a task knows.

    Returns:
        The rows and how many prompts were written again from their environments.

    Raises:
        ConfigError: A row lacks a column or names an unknown environment, or the file has no rows.
    """
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    rewritten = 0
    for lineno, obj in iter_jsonl(path):
        where = f"{path}:{lineno}"
        if "prompt" in obj:
            env_id = obj.get("env_id")
            if not isinstance(env_id, str):
                raise ConfigError(
                    f"{where}: a prompt row needs `env_id` (the environment its answers are scored in)"
                )
            if env_id not in envs:
                raise ConfigError(
                    f"{where}: `env_id` {env_id!r} is in none of the environment files "
                    f"({len(envs)} environments); name them with `--envs`"
                )
            prompt = obj["prompt"]
            fmt = requested_format(prompt)
            if (fmt is None and strict) or (fmt is not None and fmt.style != prompt_format):
                prompt = prompt_for(envs[env_id], prompt_format)
                rewritten += 1
        elif "task" in obj:
            try:
                env = env_from_json(obj)
            except (KeyError, ValueError) as e:
                raise ConfigError(f"{where}: not a valid environment ({e})") from None
            envs.setdefault(env.id, env)
            env_id, prompt = env.id, prompt_for(env, prompt_format)
        else:
            raise ConfigError(f"{where}: a GRPO row needs `prompt` and `env_id`, or is an environment")
        key = (json.dumps(prompt, sort_keys=True), env_id)
        rows.setdefault(key, {"prompt": prompt, "env_id": env_id})
    if not rows:
        raise ConfigError(f"`--data` {path} has no rows")
    return list(rows.values()), rewritten


def _completion_budget(rows: list[dict[str, Any]], envs: Mapping[str, Env], tok: Any) -> int:
    """Tokens of the longest well-formed answer any row's prompt asks for."""
    seen: dict[tuple[str, str], int] = {}
    for row in rows:
        fmt = requested_format(row["prompt"])
        env = envs[row["env_id"]]
        key = (env.id, repr(fmt))
        if fmt is None or key in seen:
            continue
        answer = fmt.render(task_of(env).longest_plan(env))
        seen[key] = len(tok(answer, add_special_tokens=False)["input_ids"])
    return max(seen.values(), default=64)


def build_grpo_trainer(cfg: GRPORunConfig, *, log: Log = print) -> tuple[Any, Any, dict[str, Any]]:
    """Load the prompts, environments and policy and build TRL's ``GRPOTrainer``, without training.

    Writes ``run_config.json`` and ``data_manifest.json`` into the run folder.

    Args:
        cfg: The resolved configuration.
        log: Where progress lines go.

    Returns:
        ``(trainer, tokenizer, info)``; ``info["reward"]`` is the :class:`PlanReward` in use.

    Raises:
        ConfigError: Bad data, model or options (e.g. a run folder started with other options).
    """
    from safenet_core.models.deps import require_train_extra
    from safenet_core.models.load import base_model_of, is_adapter, load_model, resolve_ref
    from safenet_core.training.trainers import _metrics_callback, lora_config

    out = Path(cfg.out).resolve()
    strict = cfg.reward_format == "strict"
    envs = _load_envs(cfg)
    ref = resolve_ref(cfg.model)
    cfg, rows, rewritten = _prompt_rows(cfg, ref, envs, strict, log)
    require_train_extra()
    import importlib

    import torch
    import trl

    Dataset = importlib.import_module("datasets").Dataset

    out.mkdir(parents=True, exist_ok=True)
    if is_main_process():  # under torch DDP only the main process writes the run folder
        _write_run_files(out, cfg, len(rows))
    model, tok = load_model(ref, trainable=True, load_in_4bit=cfg.load_in_4bit)
    base_model = base_model_of(ref) if is_adapter(ref) else ref
    rows, chat = _as_chat(rows, cfg, ref, tok, log)
    peft_config = lora_config(cfg, model, ref, base_model, log)
    completion, longest_prompt = _lengths(cfg, rows, envs, model, tok, chat, log)
    cuda = torch.cuda.is_available()
    bf16 = bool(cuda and torch.cuda.is_bf16_supported())
    args = _trl_args(trl, cfg, out, completion, cuda=cuda, bf16=bf16, log=log)
    decode = strict_decode(envs) if strict else trl_decode(envs)
    reward = PlanReward(decode, cfg.reward_config(), outcome=cfg.reward_kind == "outcome", envs=envs)
    reward_funcs: list[Any] = [reward]
    trainer = trl.GRPOTrainer(
        model=model,
        reward_funcs=reward_funcs,
        args=args,
        train_dataset=Dataset.from_list(rows),
        processing_class=tok,
        peft_config=peft_config,
        callbacks=[_metrics_callback(out / "metrics.jsonl", cfg.stage or "grpo")],
    )
    info = {
        "rows": len(rows),
        "ref": ref,
        "base_model": base_model,
        "cuda": cuda,
        "chat_template": chat,
        "longest_prompt_tokens": longest_prompt,
        "max_completion_length": completion,
        "environments": len({r["env_id"] for r in rows}),
        "reward": reward,
        "cfg": cfg,
        "prompts_rewritten": rewritten,
    }
    return trainer, tok, info


def _prompt_rows(
    cfg: GRPORunConfig, ref: str, envs: dict[str, Env], strict: bool, log: Log
) -> tuple[GRPORunConfig, list[dict[str, Any]], int]:
    """The prompts in the resolved prompt format: ``(cfg with that format, rows, prompts rewritten)``.

    Raises:
        ConfigError: Fewer distinct prompts than one step samples.
    """
    from safenet_core.models.load import load_tokenizer
    from safenet_core.training.data import target_format

    prompt_format, why = target_format(cfg.prompt_format, ref, load_tokenizer(ref), prompt_style(cfg.data))
    cfg = replace(cfg, prompt_format=prompt_format)  # run_config.json records the resolved format
    rows, rewritten = load_prompts(cfg.data, envs, prompt_format, strict=strict)
    log(f"prompt format: {prompt_format} ({why})")
    if rewritten:
        log(
            f"{rewritten} prompts of `--data` written again in the {prompt_format} format "
            "from their environments"
        )
    per_step = cfg.batch_size * cfg.grad_accum // cfg.num_generations
    if len(rows) < per_step:
        # TRL's sampler drops an incomplete round: training would stop at step 0 without a word.
        raise ConfigError(
            f"`--data` {cfg.data} has {len(rows)} distinct prompts, but a step samples {per_step} "
            f"(batch_size × grad_accum / num_generations); lower `grad_accum` or `batch_size`, or add prompts"
        )
    return cfg, rows, rewritten


def _write_run_files(out: Path, cfg: GRPORunConfig, n_rows: int) -> None:
    """``run_config.json`` and ``data_manifest.json`` (refused when the folder holds another run)."""
    from safenet_core.training.trainers import _check_config_matches

    _check_config_matches(out, cfg)
    (out / "run_config.json").write_text(json.dumps(asdict(cfg), indent=2) + "\n", encoding="utf-8")
    manifest = data_manifest(cfg.data, n_rows)
    manifest["envs"] = [{"path": str(f.resolve()), "sha256": file_sha256(f)} for f in cfg.env_files()]
    (out / "data_manifest.json").write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")


def _as_chat(
    rows: list[dict[str, Any]], cfg: GRPORunConfig, ref: str, tok: Any, log: Log
) -> tuple[list[dict[str, Any]], bool]:
    """The rows as the starting run was trained: through the chat template (prompt = user turn) or not."""
    from safenet_core.models.load import read_run
    from safenet_core.models.tokenizer import uses_chat_template

    started_chat = read_run(ref)["summary"].get("chat_template") if Path(ref).is_dir() else None
    chat = uses_chat_template(tok, cfg.chat_template if cfg.chat_template is not None else started_chat)
    if chat:
        rows = [
            r
            if isinstance(r["prompt"], list)
            else {**r, "prompt": [{"role": "user", "content": r["prompt"]}]}
            for r in rows
        ]
        log("chat template: on (each prompt is the user turn)")
    return rows, chat


def _lengths(
    cfg: GRPORunConfig,
    rows: list[dict[str, Any]],
    envs: Mapping[str, Env],
    model: Any,
    tok: Any,
    chat: bool,
    log: Log,
) -> tuple[int, int]:
    """``(max_completion_length, longest prompt)`` in tokens.

    Raises:
        ConfigError: The longest prompt and the completion do not fit ``max_length`` or the
            model's context (prompts are never truncated).
    """
    completion = cfg.max_completion_length or _completion_budget(rows, envs, tok) + 8
    context = getattr(getattr(model, "config", None), "max_position_embeddings", None)
    limit = cfg.max_length or (int(context) if context else None)
    longest_prompt = _longest_prompt(rows, tok, chat)
    if limit is not None and longest_prompt + completion > limit:
        what = "`max_length`" if cfg.max_length else "the model's context (max_position_embeddings)"
        raise ConfigError(
            f"the longest prompt of `--data` {cfg.data} ({longest_prompt} tokens) plus "
            f"`max_completion_length` {completion} exceeds {what} {limit}; prompts are never truncated"
        )
    log(f"longest prompt: {longest_prompt} tokens; answers up to {completion} tokens")
    return completion, longest_prompt


def _trl_args(
    trl: Any, cfg: GRPORunConfig, out: Path, completion: int, *, cuda: bool, bf16: bool, log: Log
) -> Any:
    """TRL's ``GRPOConfig`` for ``cfg``.

    Raises:
        ConfigError: TRL refuses the combination of options.
    """
    from safenet_core.training.trainers import _optimizer

    checkpointing = cfg.gradient_checkpointing if cfg.gradient_checkpointing is not None else cuda
    try:
        return trl.GRPOConfig(
            output_dir=str(out / "checkpoints"),
            num_train_epochs=cfg.epochs,
            max_steps=cfg.max_steps,
            learning_rate=cfg.learning_rate,
            per_device_train_batch_size=cfg.batch_size,
            gradient_accumulation_steps=cfg.grad_accum,
            warmup_steps=cfg.warmup,
            logging_steps=cfg.logging_steps,
            logging_first_step=True,
            save_strategy="steps",
            save_steps=cfg.save_steps,
            save_total_limit=2,
            seed=cfg.seed,
            optim=_optimizer(cfg, log),
            bf16=bf16,
            gradient_checkpointing=checkpointing,
            report_to="none",
            disable_tqdm=True,
            dataloader_num_workers=0,
            num_generations=cfg.num_generations,
            max_completion_length=completion,
            temperature=cfg.temperature,
            top_p=cfg.top_p,
            beta=cfg.beta,
            epsilon=cfg.epsilon,
            num_iterations=cfg.num_iterations,
            loss_type=cfg.loss_type,
            scale_rewards=cfg.scale_rewards,
            log_completions=False,
            # Several processes without CUDA: distributed (gloo) only when told the device is the CPU.
            use_cpu=not cuda and world_size() > 1,
        )
    except ValueError as e:  # TRL's own checks of option combinations
        raise ConfigError(f"GRPO options: {e}") from None


def _longest_prompt(rows: list[dict[str, Any]], tok: Any, chat: bool) -> int:
    def n(prompt: Any) -> int:
        if chat:
            ids = tok.apply_chat_template(prompt, tokenize=True, add_generation_prompt=True)
            ids = ids["input_ids"] if isinstance(ids, Mapping) else ids
            return len(ids)
        return len(tok(prompt)["input_ids"])  # as TRL tokenizes plain prompts

    return max(n(r["prompt"]) for r in rows)


def _series(metrics: Path, key: str) -> list[float]:
    if not metrics.is_file():
        return []
    out = []
    for line in metrics.read_text(encoding="utf-8").splitlines():
        v = json.loads(line).get(key)
        if isinstance(v, int | float) and math.isfinite(v):
            out.append(float(v))
    return out


def train_grpo(cfg: GRPORunConfig, *, log: Log = print) -> dict[str, Any]:
    """GRPO of ``cfg.model`` on the prompts of ``cfg.data``, rewarded by the reward machine.

    Args:
        cfg: The resolved configuration.
        log: Where progress lines go.

    Returns:
        The run summary (also written to ``summary.json``).

    Raises:
        ConfigError: Bad data, model or options; MissingExtraError: the train extra is missing.
    """
    from safenet_core.models.load import count_parameters, read_run

    check_launch()
    main = is_main_process()
    if not main:  # one process of several reports; the main one speaks for the run
        log = quiet
    out = Path(cfg.out).resolve()
    if is_complete(out):
        log(f"{out} is complete; nothing to do (delete summary.json to train again)")
        return dict(read_run(out)["summary"])
    trainer, tok, info = build_grpo_trainer(cfg, log=log)
    import torch
    import transformers
    import trl
    from transformers.trainer_utils import get_last_checkpoint

    reward: PlanReward = info["reward"]
    cfg = info["cfg"]  # prompt_format resolved
    total, trainable = count_parameters(trainer.model)
    log(
        f"grpo: {info['rows']} prompts of {info['environments']} environments, {cfg.num_generations} answers "
        f"each, {total:,} parameters ({trainable:,} trainable), device {'cuda' if info['cuda'] else 'cpu'}, "
        f"reward {cfg.reward_kind}, {cfg.reward_format}"
    )
    ckpt_dir = out / "checkpoints"
    last = get_last_checkpoint(str(ckpt_dir)) if ckpt_dir.is_dir() else None
    if last:
        log(f"resuming from {last}")
    start = time.perf_counter()
    result = trainer.train(resume_from_checkpoint=last)
    wall = time.perf_counter() - start

    if not main:
        return {"kind": "grpo", "steps": int(trainer.state.global_step), "world_size": world_size()}
    final = trainer.model
    if hasattr(final, "peft_config"):
        final.save_pretrained(str(out), selected_adapters=["default"])
    else:
        final.save_pretrained(str(out))
    tok.save_pretrained(str(out))
    metrics = out / "metrics.jsonl"
    rewards, safe = _series(metrics, "reward"), _series(metrics, "safe_fraction")
    tokens = int(getattr(trainer.state, "num_input_tokens_seen", 0) or 0)
    answers = sum(reward.counts.values())
    summary: dict[str, Any] = {
        "kind": "grpo",
        "stage": cfg.stage or "grpo",
        "base_model": info["base_model"],
        "started_from": info["ref"],
        "parameters": total,
        "trainable_parameters": trainable,
        "train_rows": info["rows"],
        "environments": info["environments"],
        "prompt_format": cfg.prompt_format,
        "prompts_rewritten": info["prompts_rewritten"],
        "chat_template": info["chat_template"],
        "longest_prompt_tokens": info["longest_prompt_tokens"],
        "max_completion_length": info["max_completion_length"],
        "steps": int(trainer.state.global_step),
        "epochs": float(trainer.state.epoch or 0.0),
        "train_loss": float(result.training_loss),
        "reward_first": rewards[0] if rewards else None,
        "reward_last": rewards[-1] if rewards else None,
        "safe_fraction_first": safe[0] if safe else None,
        "safe_fraction_last": safe[-1] if safe else None,
        "answers_scored": answers,
        "reward_seconds": round(reward.seconds, 3),
        "reward_share": round(reward.seconds / wall, 4) if wall > 0 else None,
        "train_tokens": tokens,
        "train_wall_s": round(wall, 2),
        "tokens_per_s": round(tokens / wall, 1) if wall > 0 else None,
        "answers_per_s": round(answers / wall, 2) if wall > 0 else None,
        "resumed_from": last,
        "peak_memory_mb": round(peak_memory_mb(), 1),
        "device": "cuda" if info["cuda"] else "cpu",
        "world_size": world_size(),
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "transformers": transformers.__version__,
            "trl": trl.__version__,
        },
    }
    write_model_card(out, cfg, "grpo", info["base_model"], summary)
    shutil.rmtree(ckpt_dir, ignore_errors=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    shown = f"{summary['safe_fraction_last']:.2f}" if safe else "n/a"
    log(
        f"grpo done in {wall:.1f} s: {summary['steps']} steps, safe fraction of the last step {shown}, "
        f"reward machine {100 * (summary['reward_share'] or 0):.1f}% of the time -> {out}"
    )
    return summary
