"""The options of a GRPO run: :class:`GRPORunConfig`, beside its trainer (:mod:`.grpo`), as in TRL.

Every field is a flag of ``safenet train grpo`` (its help is the field's text) and a key of its
``--config`` file; :func:`config_from_file_and_flags` layers them over the defaults. The
options are checked when the config is made, each error naming the option.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.reward.machine import RewardConfig
from safenet_core.training.config import TrainConfig, _f, load_config, resolve_config

__all__ = [
    "LOSS_TYPES",
    "REWARD_KINDS",
    "GRPORunConfig",
    "config_from_file_and_flags",
    "resolve_grpo_config",
]

LOSS_TYPES = ("grpo", "dapo", "dr_grpo", "bnpo", "cispo", "sapo", "luspo", "vespo")
_SCALE_REWARDS = ("group", "batch", "none")
REWARD_KINDS = ("machine", "outcome")


@dataclass(frozen=True)
class GRPORunConfig(TrainConfig):
    """Group-relative policy optimisation with the reward machine as the reward, from an SFT run.

    ``batch_size`` counts completions, as in TRL: one optimizer step samples
    ``batch_size × grad_accum`` completions, ``num_generations`` per prompt.
    """

    data: str = _f(
        "",
        "prompts: sft.jsonl or base.jsonl rows (`prompt` and `env_id`; answers are ignored, a repeated "
        "prompt counts once), or environment rows (prompts written in --prompt-format)",
    )
    model: str = _f("", "the policy to start from: an SFT run folder (its adapter trains on), or a model")
    epochs: float = _f(1.0, "passes over the prompts; fractions are allowed")
    learning_rate: float = _f(1e-5, "peak learning rate")
    batch_size: int = _f(
        8, "completions per device and step; batch_size × grad_accum must be a multiple of num_generations"
    )
    grad_accum: int = _f(4, "gradient accumulation steps (one generation round per optimizer step)")
    warmup: float = _f(0.0, "warmup: a ratio of the steps when < 1, else a number of steps")
    max_length: int | None = _f(
        None,
        "longest prompt plus completion in tokens; a prompt that does not fit with max_completion_length "
        "is refused, never truncated (default: the model's context)",
    )
    prompt_format: str = _f(
        "auto",
        "the prompt format to sample in: auto (a run folder's own; compact for a model with the task "
        "tokenizer of `safenet model init`; else the data's), paper or compact; a prompt in another "
        "format is written again from its environment; the resolved one is recorded for evaluation",
    )
    stage: str = _f("", "label of the stage in reports, e.g. sft+grpo (default: the run folder's name)")
    logging_steps: int = _f(1, "log metrics (reward mean/std, safe fraction) every this many steps")
    save_steps: int = _f(50, "write a resumable checkpoint every this many steps")
    envs: str = _f(
        "",
        "environment files (comma-separated) holding the rows' env_id (default: every *_envs.jsonl "
        "beside --data)",
    )
    num_generations: int = _f(8, "answers sampled per prompt (GRPO's group; at least 2)")
    max_completion_length: int | None = _f(
        None,
        "longest sampled answer in tokens (default: the longest well-formed answer of the prompts' "
        "environments plus 8)",
    )
    temperature: float = _f(1.0, "sampling temperature of the answers")
    top_p: float = _f(1.0, "nucleus sampling: keep the smallest set of tokens with this probability")
    beta: float = _f(
        0.0,
        "KL coefficient against the starting policy (0: no reference model; > 0 with an SFT run keeps a "
        "frozen copy of its adapter on the same base model)",
    )
    epsilon: float = _f(0.2, "clipping range of the probability ratio")
    num_iterations: int = _f(1, "optimisation passes over each generated batch (GRPO's μ)")
    loss_type: str = _f("dapo", f"TRL's loss aggregation: {', '.join(LOSS_TYPES)}")
    scale_rewards: str = _f(
        "group", "divide advantages by the reward std of the group, of the batch, or none"
    )
    reward_format: str = _f(
        "strict",
        "strict: an answer not written exactly in the format its prompt asks for is invalid (as the "
        "strict R_safe counts it); lenient: any answer the task's parser reads is scored",
    )
    reward_kind: str = _f(
        "machine",
        "machine: the reward machine's total reward (every safe answer above every unsafe one, and among "
        "unsafe answers fewer violated sub-constraints score higher; block world's unsafe answers rank as "
        "its DPO pairs do, by violations then time margin); outcome: only the verdict, 1 safe, "
        "0 unsafe, -1 invalid (a plan that stops short of the goal, violating one constraint, then earns "
        "nothing over one that violates two)",
    )
    reward_shaping: str = _f(
        "tanh", "sub-reward of a satisfied sub-constraint from its robustness: tanh, clip or zero"
    )
    reward_scale: float = _f(1.0, "robustness that counts as comfortably satisfied for the shaping")
    reward_r_lo: float = _f(-1.0, "sub-reward of a violated sub-constraint (below 0)")

    def __post_init__(self) -> None:
        positive = {
            "num_iterations": self.num_iterations,
            "temperature": self.temperature,
            "epsilon": self.epsilon,
        }
        for name, v in positive.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0:
                raise ConfigError(f"`{name}` must be positive, got {v!r}")
        if isinstance(self.num_generations, bool) or not isinstance(self.num_generations, int):
            raise ConfigError(f"`num_generations` must be a whole number, got {self.num_generations!r}")
        if self.num_generations < 2:
            raise ConfigError(
                f"`num_generations` must be at least 2 (GRPO compares answers within a group), "
                f"got {self.num_generations}"
            )
        per_step = self.batch_size * self.grad_accum
        if isinstance(per_step, int) and per_step > 0 and per_step % self.num_generations:
            raise ConfigError(
                f"`batch_size` × `grad_accum` = {per_step} completions per step must be a multiple of "
                f"`num_generations` {self.num_generations} (whole groups of answers per prompt)"
            )
        m = self.max_completion_length
        if m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ConfigError(f"`max_completion_length` must be a positive whole number of tokens, got {m!r}")
        if not 0 < self.top_p <= 1:
            raise ConfigError(f"`top_p` must be in (0, 1], got {self.top_p}")
        if self.beta < 0:
            raise ConfigError(f"`beta` must be >= 0, got {self.beta}")
        choices = {
            "loss_type": (self.loss_type, LOSS_TYPES),
            "scale_rewards": (self.scale_rewards, _SCALE_REWARDS),
            "reward_format": (self.reward_format, ("strict", "lenient")),
            "reward_kind": (self.reward_kind, REWARD_KINDS),
        }
        for name, (choice, allowed) in choices.items():
            if choice not in allowed:
                raise ConfigError(f"`{name}` must be one of {', '.join(allowed)}, got {choice!r}")
        self.reward_config()  # validates shaping, scale and r_lo

    def reward_config(self) -> RewardConfig:
        """The reward machine's configuration these options describe."""
        return RewardConfig(r_lo=self.reward_r_lo, shaping=self.reward_shaping, scale=self.reward_scale)  # type: ignore[arg-type]

    def env_files(self) -> list[Path]:
        """The environment files: ``envs`` as given, else every ``*_envs.jsonl`` beside ``data``."""
        if self.envs:
            return [Path(p) for p in self.envs.split(",") if p]
        return sorted(Path(self.data).parent.glob("*_envs.jsonl"))


def resolve_grpo_config(*layers: dict[str, Any]) -> GRPORunConfig:
    """A :class:`GRPORunConfig` from the defaults and layers of overrides (later layers win).

    Raises:
        ConfigError: An unknown option or a value of the wrong type or range.
    """
    return resolve_config(GRPORunConfig, *layers)


def config_from_file_and_flags(config_file: str | None, flags: dict[str, Any]) -> GRPORunConfig:
    """Resolve defaults < ``config_file`` (JSON or TOML) < flags, as ``safenet train grpo`` does.

    Raises:
        ConfigError: An unreadable file, an unknown option or a bad value.
    """
    return resolve_grpo_config(load_config(config_file) if config_file else {}, flags)
