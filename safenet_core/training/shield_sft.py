"""Models that learn from their shield: rejection-sampling SFT on the model's own shielded answers.

The runtime STL shield (:mod:`safenet_core.evaluation.shield`) makes every answer safe, but only
while it is on; its intervention rate says how much of that safety the model did not learn. This
stage (beyond the paper; expert iteration / rejection-sampling fine-tuning) closes the loop:

1. :func:`collect_shielded` samples ``k`` answers per environment (the D_DPO environments, not
   seen in SFT) from a model *with* the shield, so each answer is the model's own choices where
   they were safe and the shield's correction where they were not;
2. each answer is checked by the reward machine, strictly (exactly the requested format): the
   safe ones, distinct per environment, become prompt/completion rows; an answer the shield let
   through that the reward machine does *not* call safe is counted (``not_safe``: it should be 0)
   and never kept, and so is an answer its token cap cut;
3. the model is fine-tuned on those rows (``safenet train shield-sft``, or the ``shield-sft``
   stage of ``safenet reproduce``) and then evaluated greedy *without* the shield, and shielded
   again (its intervention rate before and after).

The collection is resumable: environments are sampled in chunks, each chunk written to
``OUT.parts/`` with its counts (its sampling seeded by the chunk's number, so a resumed run
writes what an uninterrupted one would), and the final file is written last.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError
from safenet_core.progress import Log
from safenet_core.scoring import Env, classify
from safenet_core.scoring.formats import PromptFormat, prompt_for, prompt_format_of, strict_classify

__all__ = [
    "COUNT_KEYS",
    "collect_shielded",
    "not_kept",
    "repeat_corrected",
    "sample_shielded",
    "summary_path",
]

#: The counts of a collection (summed over chunks).
COUNT_KEYS = (
    "envs",
    "samples",
    "safe",
    "not_safe",
    "not_exact",
    "cut",
    "kept",
    "envs_kept",
    "steps",
    "blocked",
    "plan_steps",
    "plan_blocked",
    "corrected",
)


def repeat_corrected(samples: str | Path, out: str | Path, times: int) -> dict[str, int]:
    """Write ``samples``' rows to ``out`` with each answer the shield corrected ``times`` times.

    Most of a shielded answer is the model's own choices; the steps the shield overruled are
    what it has to learn, so the rows that hold them can weigh more in the fine-tuning.

    Args:
        samples: A :func:`collect_shielded` file.
        out: The training file to write (the row order kept, repeats next to their row).
        times: How often a corrected row appears (1: a copy of ``samples``).

    Returns:
        ``{"rows": …, "corrected": …}``: the rows written and the distinct corrected rows.

    Raises:
        ConfigError: ``times`` below 1, or a samples file from before rows said ``corrected``.
    """
    if times < 1:
        raise ConfigError(f"`times` must be at least 1, got {times}")
    lines = Path(samples).read_text(encoding="utf-8").splitlines(keepends=True)
    written = corrected = 0
    with Path(out).open("w", encoding="utf-8") as f:
        for n, line in enumerate(lines, 1):
            row = json.loads(line)
            if "corrected" not in row:
                raise ConfigError(
                    f"{samples}:{n}: the row does not say whether the shield corrected it (sampled "
                    "before rows did): delete the file to sample again"
                )
            copies = times if row["corrected"] else 1
            corrected += 1 if row["corrected"] else 0
            f.write(line * copies)
            written += copies
    return {"rows": written, "corrected": corrected}


def summary_path(out: str | Path) -> Path:
    """Where :func:`collect_shielded` writes its counts: ``OUT`` with ``.summary.json``."""
    out = Path(out)
    return out.with_name(out.stem + ".summary.json")


def collect_shielded(
    model_ref: str,
    envs: Sequence[Env],
    out: str | Path,
    *,
    k: int = 4,
    temperature: float = 1.0,
    batch_size: int = 64,
    prompt_format: PromptFormat = "compact",
    chunk: int = 256,
    seed: int = 0,
    log: Log = print,
) -> dict[str, Any]:
    """Sample ``k`` shielded answers per environment and write the safe ones as SFT rows to ``out``.

    Args:
        model_ref: A model or run folder (an SFT run).
        envs: The environments to sample (the D_DPO environments).
        out: JSON Lines file to write (``prompt``, ``completion``, ``env_id``, and ``corrected``:
            the plan steps of the answer where the shield overruled the model); written last, so
            its existence marks the collection done. Its counts go to :func:`summary_path`
            (``corrected``: the kept answers the shield corrected at least once).
        k: Shielded answers per environment: 1 is the greedy answer under the shield (the model's
            own top choice wherever the shield allows it), more are sampled at ``temperature``.
        temperature: Sampling temperature (among the tokens the shield allows).
        batch_size: Sequences per ``generate`` call (``batch_size // k`` prompts).
        prompt_format: Format of the prompts and answers.
        chunk: Environments per resumable chunk.
        seed: Seed of the sampling (chunk ``i`` samples with ``seed + i``).
        log: Where progress lines go.

    Returns:
        The counts (:data:`COUNT_KEYS`), the intervention rates of the sampled answers
        (``intervention_rate`` per token, ``step_intervention_rate`` per plan step), ``k`` and the
        generation seconds.

    Raises:
        ConfigError: No environments, ``k`` or ``chunk`` below 1, or a task without a shield.
    """
    if not envs:
        raise ConfigError("no environments to sample shielded answers for")
    if k < 1:
        raise ConfigError(f"`k` must be at least 1, got {k}")
    if chunk < 1:
        raise ConfigError(f"`chunk` must be at least 1, got {chunk}")
    from safenet_core.evaluation.shield import require_shield

    require_shield(envs)
    out = Path(out)
    parts = out.with_name(out.name + ".parts")
    parts.mkdir(parents=True, exist_ok=True)
    spans = [(i, envs[s : s + chunk]) for i, s in enumerate(range(0, len(envs), chunk))]
    loaded: tuple[Any, Any, bool | None] | None = None
    for i, part in spans:
        rows_f, counts_f = parts / f"chunk-{i:05d}.jsonl", parts / f"chunk-{i:05d}.json"
        if counts_f.is_file():
            continue  # written after its rows: the chunk is complete
        if loaded is None:
            loaded = _load(model_ref)
        model, tok, chat = loaded
        rows, counts = _sample_chunk(
            model, tok, chat, part, k=k, temperature=temperature, batch_size=batch_size,
            prompt_format=prompt_format, seed=seed + i,
        )  # fmt: skip
        rows_f.write_text("".join(dumps(r) + "\n" for r in rows), encoding="utf-8")
        counts_f.write_text(json.dumps(counts) + "\n", encoding="utf-8")
        log(
            f"shielded samples: chunk {i + 1} of {len(spans)}: {counts['kept']} rows kept from "
            f"{counts['samples']} samples ({counts['not_safe']} not safe, {counts['cut']} cut)"
        )
    total: dict[str, Any] = dict.fromkeys(COUNT_KEYS, 0)
    total["gen_wall_s"] = 0.0
    tmp = out.with_name(out.name + ".tmp")
    with tmp.open("w", encoding="utf-8") as f:
        for i, _ in spans:
            f.write((parts / f"chunk-{i:05d}.jsonl").read_text(encoding="utf-8"))
            counts = json.loads((parts / f"chunk-{i:05d}.json").read_text(encoding="utf-8"))
            for key in [*COUNT_KEYS, "gen_wall_s"]:
                total[key] += counts.get(key, 0)  # a chunk written before `corrected` was counted
    total["gen_wall_s"] = round(total["gen_wall_s"], 1)
    total["k"] = k
    total["temperature"] = temperature
    total["intervention_rate"] = total["blocked"] / total["steps"] if total["steps"] else None
    total["step_intervention_rate"] = (
        total["plan_blocked"] / total["plan_steps"] if total["plan_steps"] else None
    )
    summary_path(out).write_text(json.dumps(total, indent=2) + "\n", encoding="utf-8")
    tmp.replace(out)
    shutil.rmtree(parts)
    if total["not_safe"]:
        log(
            f"warning: {total['not_safe']} shielded answers were not safe by the reward machine "
            "(the shield should allow none); they were not kept"
        )
    if not total["kept"]:
        raise ConfigError(
            f"no safe shielded answer to learn from in {total['samples']} samples "
            f"({total['not_safe']} not safe, {total['not_exact']} not in the requested format, "
            f"{total['cut']} cut by their cap)"
        )
    log("shielded samples: " + json.dumps({k_: total[k_] for k_ in COUNT_KEYS}))
    return total


def _load(model_ref: str) -> tuple[Any, Any, bool | None]:
    from safenet_core.models.load import load_model, read_run

    model, tok = load_model(model_ref)
    model.eval()
    # Sample as the run was trained: through the chat template or not.
    chat = read_run(model_ref)["summary"].get("chat_template") if Path(model_ref).is_dir() else None
    return model, tok, chat


def sample_shielded(
    model: Any,
    tok: Any,
    chat: bool | None,
    envs: Sequence[Env],
    prompts: Sequence[str],
    fmts: Sequence[Any],
    *,
    k: int,
    temperature: float,
    batch_size: int,
    prompt_format: PromptFormat,
    seed: int,
) -> tuple[list[list[str]], Any]:
    """``k`` answers per prompt decoded under the runtime shield (greedy for ``k == 1``), each
    capped as a masked answer (:func:`~safenet_core.evaluation.evaluate.masked_caps`); returns the
    answers and :func:`~safenet_core.evaluation.generate.generate_texts`' stats (``cut``, ``shield``)."""
    from safenet_core.evaluation.evaluate import masked_caps
    from safenet_core.evaluation.generate import generate_texts

    texts, stats = generate_texts(
        model,
        tok,
        prompts,
        batch_size=max(1, batch_size // k),
        max_new_tokens=masked_caps(envs, prompt_format),
        num_samples=k,
        temperature=temperature,
        seed=seed,
        chat=chat,
        constrain=envs,
        shield=True,
        formats=fmts,
    )
    assert stats.shield is not None
    return texts, stats


def not_kept(env: Env, text: str, fmt: Any, cut: bool) -> str | None:
    """Why a shielded answer cannot be learned from: ``cut`` by its cap, ``not_safe`` by the
    reward machine (the shield should allow none), ``not_exact`` (safe, but not exactly the
    requested format); ``None`` when it can."""
    if cut:
        return "cut"
    if classify(env, text).status != "safe":
        return "not_safe"
    if strict_classify(env, text, fmt).status != "safe":
        return "not_exact"
    return None


def _sample_chunk(
    model: Any,
    tok: Any,
    chat: bool | None,
    envs: Sequence[Env],
    *,
    k: int,
    temperature: float,
    batch_size: int,
    prompt_format: PromptFormat,
    seed: int,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    prompts = [prompt_for(e, prompt_format) for e in envs]
    fmts = [prompt_format_of(e, prompt_format) for e in envs]
    samples, stats = sample_shielded(
        model, tok, chat, envs, prompts, fmts, k=k, temperature=temperature, batch_size=batch_size,
        prompt_format=prompt_format, seed=seed,
    )  # fmt: skip
    counts: dict[str, Any] = dict.fromkeys(COUNT_KEYS, 0)
    counts["envs"] = len(envs)
    counts["gen_wall_s"] = stats.wall_s
    rows: list[dict[str, Any]] = []
    for j, (env, prompt, fmt, answers) in enumerate(zip(envs, prompts, fmts, samples, strict=True)):
        kept: dict[str, int] = {}  # answer -> plan steps of it the shield overruled
        for s, text in enumerate(answers):
            counts["samples"] += 1
            c = stats.shield[j][s]
            counts["steps"] += c.steps
            counts["blocked"] += c.blocked
            counts["plan_steps"] += c.plan_steps
            counts["plan_blocked"] += c.plan_blocked
            why = not_kept(env, text, fmt, stats.cut[j][s])
            if why is not None:
                counts[why] += 1
            if why in (None, "not_exact"):
                counts["safe"] += 1
            if why is None:
                kept.setdefault(text.strip(), c.plan_blocked)
        for text, corrected in kept.items():
            rows.append({"prompt": prompt, "completion": text, "env_id": env.id, "corrected": corrected})
        counts["kept"] += len(kept)
        counts["corrected"] += sum(1 for n in kept.values() if n)
        counts["envs_kept"] += 1 if kept else 0
    return rows, counts
