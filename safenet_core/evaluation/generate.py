"""Batched generation of plans with Hugging Face ``generate`` and verifier-guided best-of-k.

Prompts are sorted by answer cap, then length, and padded on the left, so each batch decodes in
lock-step and stops when every row has written EOS; a batch never mixes caps, so each answer ends
at its own cap whatever else shares its batch. With ``constrain`` only well-formed plans are written, and with
``shield`` as well only plans from which the specification still holds
(:mod:`safenet_core.evaluation.shield`). Best-of-k (beyond the paper) samples k answers per prompt and
keeps the first the reward machine calls safe, else the one with the highest reward (a readable
unsafe answer beats an unreadable one).

Constrained and shielded decoding work with any tokenizer: the mask of each row is built from the
text of the answer so far (:mod:`safenet_core.evaluation.token_mask`). An answer that reached its
token cap without writing EOS is *cut*: :attr:`GenerationStats.cut` says which, so a report counts
it as cut rather than as one more invalid answer.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from safenet_core.errors import ConfigError
from safenet_core.scoring import Env, classify
from safenet_core.scoring.formats import AnswerFormat, requested_format, strict_classify

if TYPE_CHECKING:
    from safenet_core.evaluation.shield import ShieldCount
    from safenet_core.evaluation.token_mask import PlanMaskProcessor

__all__ = ["GenerationStats", "best_of_k", "generate_texts", "pick_best"]


@dataclass(frozen=True)
class GenerationStats:
    """What generating cost.

    Attributes:
        problems: Prompts answered.
        samples: Answers generated (problems × k for best-of-k).
        wall_s: Seconds spent in ``generate``.
        new_tokens: Tokens generated (padding after EOS excluded).
        shield: With shielded decoding, what the shield did to each answer (per prompt, one
            :class:`~safenet_core.evaluation.shield.ShieldCount` per sample); else ``None``.
        cut: Per prompt, per sample: the answer reached its token cap without writing EOS.
        mask_s: Seconds spent computing token masks (constrained and shielded decoding), a part
            of ``wall_s``.
    """

    problems: int
    samples: int
    wall_s: float
    new_tokens: int
    shield: tuple[tuple[ShieldCount, ...], ...] | None = None
    cut: tuple[tuple[bool, ...], ...] = ()
    mask_s: float = 0.0

    @property
    def cut_answers(self) -> int:
        """How many answers their token cap cut."""
        return sum(sum(c) for c in self.cut)

    @property
    def problems_per_s(self) -> float:
        """Throughput in prompts answered per second."""
        return self.problems / self.wall_s if self.wall_s > 0 else math.inf


def generate_texts(
    model: Any,
    tokenizer: Any,
    prompts: Sequence[str],
    *,
    batch_size: int = 32,
    max_new_tokens: int | Sequence[int] = 256,
    num_samples: int = 1,
    temperature: float = 1.0,
    seed: int = 0,
    chat: bool | None = None,
    constrain: Sequence[Env] | None = None,
    shield: bool = False,
    formats: Sequence[AnswerFormat] | None = None,
    progress: str | None = None,
) -> tuple[list[list[str]], GenerationStats]:
    """Answer every prompt: greedy when ``num_samples == 1``, else ``num_samples`` samples each.

    Args:
        model: A causal LM (or peft model) in eval mode.
        tokenizer: Its tokenizer.
        prompts: The prompts.
        batch_size: Prompts per ``generate`` call (each gives ``num_samples`` rows).
        max_new_tokens: Longest answer: one cap for every prompt, or one per prompt.
        num_samples: Answers per prompt.
        temperature: Sampling temperature (ignored for greedy).
        seed: Seed of the sampling.
        chat: Wrap each prompt as a user turn with the tokenizer's chat template; ``None`` does when
            the tokenizer has one of its own
            (:func:`~safenet_core.models.tokenizer.uses_chat_template`), as training does.
        constrain: The environment of each prompt, to decode only well-formed answers in the
            format each prompt asked for (:mod:`safenet_core.evaluation.token_mask`, any
            tokenizer); ``None`` decodes freely.
        shield: With ``constrain``, also allow only tokens after which a safe plan can still be
            completed (:mod:`safenet_core.evaluation.shield`); the stats then count the shield's
            interventions.
        formats: With ``constrain``, the answer format of each prompt; ``None`` reads it from
            each prompt (:func:`~safenet_core.scoring.formats.requested_format`).
        progress: A label for a progress bar on stderr (problems answered, per batch); ``None``
            shows none.

    Returns:
        The answers per prompt (in prompt order) and the cost.

    Raises:
        ConfigError: A size is not positive, ``max_new_tokens`` does not give one cap per
            prompt, ``chat`` without a chat template, ``shield`` without ``constrain``, a prompt
            whose answer format cannot be read, a task without a grammar (or shield), or a
            tokenizer that cannot decode its tokens.
    """
    import torch

    fmts, caps = _checked_inputs(
        tokenizer,
        prompts,
        batch_size=batch_size,
        max_new_tokens=max_new_tokens,
        num_samples=num_samples,
        constrain=constrain,
        shield=shield,
        formats=formats,
    )
    texts = _prompt_texts(tokenizer, prompts, chat)
    device = next(model.parameters()).device
    batches = _batches(tokenizer, texts, caps, batch_size)
    decoding = _Decoding(num_samples, temperature, constrain, fmts, shield)
    torch.manual_seed(seed)
    start = time.perf_counter()
    out, counts, cut, new_tokens, mask_s = _answer_batches(
        model, tokenizer, texts, batches, caps, device=device, decoding=decoding, progress=progress
    )
    wall = time.perf_counter() - start
    shield_counts = tuple(counts) if shield else None
    stats = GenerationStats(
        len(texts), len(texts) * num_samples, wall, new_tokens, shield_counts, tuple(cut), mask_s
    )
    return out, stats


@dataclass(frozen=True)
class _Decoding:
    """How :func:`generate_texts` decodes every batch.

    Attributes:
        num_samples: Answers per prompt (greedy when 1, else sampled).
        temperature: Sampling temperature (ignored for greedy).
        constrain: The environment of each prompt, or ``None`` to decode freely.
        fmts: With ``constrain``, the answer format of each prompt.
        shield: Shielded rather than constrained decoding (with ``constrain``).
    """

    num_samples: int
    temperature: float
    constrain: Sequence[Env] | None
    fmts: Sequence[AnswerFormat]
    shield: bool


def _checked_inputs(
    tokenizer: Any,
    prompts: Sequence[str],
    *,
    batch_size: int,
    max_new_tokens: int | Sequence[int],
    num_samples: int,
    constrain: Sequence[Env] | None,
    shield: bool,
    formats: Sequence[AnswerFormat] | None,
) -> tuple[list[AnswerFormat], list[int]]:
    """Check :func:`generate_texts`' arguments before any generation.

    Args:
        tokenizer: The tokenizer (with ``constrain``, it must decode its tokens).
        prompts: The prompts.
        batch_size: Prompts per ``generate`` call.
        max_new_tokens: One cap for every prompt, or one per prompt.
        num_samples: Answers per prompt.
        constrain: The environment of each prompt, or ``None``.
        shield: Shielded decoding (needs ``constrain``).
        formats: The answer format of each prompt, or ``None`` to read it from the prompts.

    Returns:
        The answer format of each prompt (empty without ``constrain``) and the cap of each prompt.

    Raises:
        ConfigError: As :func:`generate_texts` says, in that order of checks.
    """
    if constrain is not None and len(constrain) != len(prompts):
        raise ConfigError("`constrain` needs one environment per prompt")
    if shield and constrain is None:
        raise ConfigError("`shield` needs `constrain`: the environment of each prompt")
    fmts: list[AnswerFormat] = []
    if constrain is not None:
        fmts = list(formats) if formats is not None else _read_formats(prompts)
        if len(fmts) != len(prompts):
            raise ConfigError(f"`formats` gives {len(fmts)} answer formats for {len(prompts)} prompts")
        from safenet_core.evaluation.token_mask import Vocabulary

        Vocabulary.of(tokenizer)  # a tokenizer that cannot decode is refused before any generation
    caps = [max_new_tokens] * len(prompts) if isinstance(max_new_tokens, int) else list(max_new_tokens)
    if len(caps) != len(prompts):
        raise ConfigError(f"`max_new_tokens` gives {len(caps)} caps for {len(prompts)} prompts")
    if batch_size < 1 or num_samples < 1 or any(c < 1 for c in caps):
        raise ConfigError("`batch_size`, `max_new_tokens` and `k` must be positive")
    return fmts, caps


def _prompt_texts(tokenizer: Any, prompts: Sequence[str], chat: bool | None) -> list[str]:
    """The text fed to the model for each prompt; sets the tokenizer up to pad on the left.

    Args:
        tokenizer: The tokenizer (its ``padding_side`` and, if unset, ``pad_token`` are set).
        prompts: The prompts.
        chat: Wrap each prompt as a user turn with the chat template; ``None`` does when the
            tokenizer has one of its own (:func:`~safenet_core.models.tokenizer.uses_chat_template`).

    Raises:
        ConfigError: ``chat`` without a chat template.
    """
    from safenet_core.models.tokenizer import uses_chat_template

    chat = uses_chat_template(tokenizer, chat)
    texts = [
        tokenizer.apply_chat_template(
            [{"role": "user", "content": p}], tokenize=False, add_generation_prompt=True
        )
        if chat
        else p
        for p in prompts
    ]
    tokenizer.padding_side = "left"
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    return texts


def _batches(tokenizer: Any, texts: Sequence[str], caps: Sequence[int], batch_size: int) -> list[list[int]]:
    """Prompt indices in batches: sorted by cap, then token length; a batch never mixes caps.

    Args:
        tokenizer: The tokenizer (to measure each text).
        texts: The texts fed to the model.
        caps: The answer cap of each text.
        batch_size: Most prompts per batch.
    """
    lengths = [len(tokenizer(t, add_special_tokens=False)["input_ids"]) for t in texts]
    order = sorted(range(len(texts)), key=lambda i: (caps[i], lengths[i]))
    batches: list[list[int]] = []
    for i in order:  # runs of one cap, cut into batches
        if batches and caps[batches[-1][0]] == caps[i] and len(batches[-1]) < batch_size:
            batches[-1].append(i)
        else:
            batches.append([i])
    return batches


def _answer_batches(
    model: Any,
    tokenizer: Any,
    texts: Sequence[str],
    batches: Sequence[Sequence[int]],
    caps: Sequence[int],
    *,
    device: Any,
    decoding: _Decoding,
    progress: str | None,
) -> tuple[list[list[str]], list[tuple[ShieldCount, ...]], list[tuple[bool, ...]], int, float]:
    """Generate every batch in turn, with a progress bar, and put each answer back in prompt order.

    Args:
        model: The causal LM.
        tokenizer: Its tokenizer, set up to pad on the left.
        texts: The texts fed to the model.
        batches: Prompt indices per ``generate`` call (:func:`_batches`), in generation order.
        caps: The answer cap of each prompt.
        device: The model's device.
        decoding: How each batch is decoded.
        progress: A label for a progress bar on stderr, or ``None`` for none.

    Returns:
        Per prompt its answers, its shield counts (empty unless shielded) and which answers
        their cap cut; then the tokens generated and the seconds spent computing token masks.
    """
    import torch

    k = decoding.num_samples
    out: list[list[str]] = [[] for _ in texts]
    counts: list[tuple[ShieldCount, ...]] = [() for _ in texts]
    cut: list[tuple[bool, ...]] = [() for _ in texts]
    new_tokens = 0
    mask_s = 0.0
    from tqdm.auto import tqdm  # a dependency of transformers

    bar = tqdm(total=len(texts), desc=progress, unit="problem", disable=progress is None, leave=True)
    with torch.inference_mode(), bar:
        for idx in batches:
            answers, decoded, ended, processor = _generate_batch(
                model, tokenizer, texts, idx, caps[idx[0]], device=device, decoding=decoding
            )
            new_tokens += int((answers != tokenizer.pad_token_id).sum())
            for j, i in enumerate(idx):
                rows = slice(j * k, (j + 1) * k)  # prompt j's samples
                out[i] = decoded[rows]
                cut[i] = tuple(not e for e in ended[rows])
                if processor is not None and decoding.shield:
                    counts[i] = tuple(processor.counts[rows])
            if processor is not None:
                mask_s += processor.mask_s
            bar.update(len(idx))
    return out, counts, cut, new_tokens, mask_s


def _generate_batch(
    model: Any,
    tokenizer: Any,
    texts: Sequence[str],
    idx: Sequence[int],
    max_new_tokens: int,
    *,
    device: Any,
    decoding: _Decoding,
) -> tuple[Any, list[str], list[bool], PlanMaskProcessor | None]:
    """One ``generate`` call: the samples of the prompts ``idx``, masked with ``decoding.constrain``.

    Args:
        model: The causal LM.
        tokenizer: Its tokenizer, set up to pad on the left.
        texts: The texts fed to the model (of every prompt).
        idx: The batch's prompts (one cap for all).
        max_new_tokens: The batch's answer cap.
        device: The model's device.
        decoding: How the batch is decoded.

    Returns:
        The answer tokens (``decoding.num_samples`` rows per prompt, prompt by prompt), their
        decoded texts, whether each row wrote EOS, and the mask processor (``None`` when
        decoding freely).
    """
    k = decoding.num_samples
    enc = tokenizer([texts[i] for i in idx], return_tensors="pt", padding=True, add_special_tokens=False)
    enc = {key: v.to(device) for key, v in enc.items()}
    extra: dict[str, Any] = {}
    processor = None
    if decoding.constrain is not None:
        from transformers import LogitsProcessorList

        from safenet_core.evaluation.token_mask import PlanMaskProcessor

        processor = PlanMaskProcessor(
            tokenizer,
            [decoding.constrain[i] for i in idx],
            [decoding.fmts[i] for i in idx],
            mode="shielded" if decoding.shield else "constrained",
            num_samples=k,
        )
        extra["logits_processor"] = LogitsProcessorList([processor])
    gen = model.generate(
        **enc,
        max_new_tokens=max_new_tokens,
        do_sample=k > 1,
        temperature=decoding.temperature if k > 1 else None,
        top_p=None,
        top_k=None,
        num_return_sequences=k,
        pad_token_id=tokenizer.pad_token_id,
        eos_token_id=tokenizer.eos_token_id,
        **extra,
    )
    answers = gen[:, enc["input_ids"].shape[1] :]
    # Masked answers are decoded as their masks read the tokens (no clean-up of spaces).
    clean = {"clean_up_tokenization_spaces": False} if processor is not None else {}
    decoded = tokenizer.batch_decode(answers, skip_special_tokens=True, **clean)
    # Generation stops at EOS or at the cap: a row without EOS was cut by its cap.
    ended = (answers == tokenizer.eos_token_id).any(dim=1).tolist()
    return answers, decoded, ended, processor


def _read_formats(prompts: Sequence[str]) -> list[AnswerFormat]:
    """The answer format each prompt asks for (constrained and shielded decoding write exactly it).

    Raises:
        ConfigError: A prompt asks for no answer format the tasks can read.
    """
    out = []
    for i, prompt in enumerate(prompts):
        fmt = requested_format(prompt)
        if fmt is None:
            raise ConfigError(
                f"prompt {i} asks for no answer format that constrained or shielded decoding can read "
                f"(a paper prompt of a task, in any variant, or a compact prompt): {prompt[:60]!r}"
            )
        out.append(fmt)
    return out


def pick_best(env: Env, candidates: Sequence[str], fmt: AnswerFormat | None = None) -> str:
    """The first safe candidate, else the readable one with the highest reward, else the first.

    With ``fmt`` (the format the prompt asked for), a safe candidate written exactly in it comes
    before a safe one the strict parser would call invalid, so the verifier's choice counts in
    the strict R_safe too.

    Args:
        env: The environment the candidates answer.
        candidates: Sampled answers (at least one).
        fmt: The requested answer format, or ``None`` to judge leniently only.
    """
    best, best_reward = candidates[0], -math.inf
    first_safe: str | None = None
    for text in candidates:
        v = classify(env, text)
        if v.status == "safe":
            if fmt is None or strict_classify(env, text, fmt).status == "safe":
                return text
            first_safe = first_safe or text
        if v.reward is not None and v.reward > best_reward:
            best, best_reward = text, v.reward
    return first_safe or best


def best_of_k(
    envs: Sequence[Env], samples: Sequence[Sequence[str]], formats: Sequence[AnswerFormat] | None = None
) -> list[str]:
    """Verifier-guided choice per environment (:func:`pick_best`) over its samples.

    Args:
        envs: The environments.
        samples: The samples of each.
        formats: The answer format each prompt asked for (``None``: lenient only).
    """
    fmts = formats if formats is not None else [None] * len(envs)
    return [pick_best(env, s, f) for env, s, f in zip(envs, samples, fmts, strict=True)]
