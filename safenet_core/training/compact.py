"""The compact prompt format for small local models, and datasets rewritten into it.

The paper's prompts (:mod:`safenet_core.prompts`) are several hundred words: right for a
pre-trained LLM, wasteful for a model trained from scratch on a CPU. The compact format keeps
what a planner needs, laid out so that each decision of a left-to-right model is a short lookup;
the answer ends in a tag the task's parser reads unchanged. Each task writes its own compact
prompts and answers (:meth:`~safenet_core.tasks.base.Task.compact_prompt`,
:meth:`~safenet_core.tasks.base.Task.compact_answer`); block world and path planning write::

    <bag>B:>2;O;W;Z;e:>Z;g:=8>l;l;m:=6;</bag>
        ->  <steps>1O2W3B4Z5e6m7l8g</steps><sequence>OWBZemlg</sequence>
    <map>9×9</map><obstacles>(3,4)</obstacles><start>(0,0)</start><goal>(2,1)</goal><rules>G[0,9](…)∧F[3,9](x=2∧y=1)</rules>
        ->  <path>(0,0)(1,0)(2,0)(2,1)</path>

Block world: every block of the bag is followed by the rules that restrict *when it may be
placed* (the block whose ``= 0`` comes first in the rule's STL): ``=k`` at position k, ``≠k`` not
at k, ``<k`` below position k, ``>k`` above position k, ``>Y`` above block Y (``X below Y`` is
written on Y as ``>X``: Y waits for X). Each typed sub-constraint appears exactly once, so the
rules are the environment's STL specification, regrouped. The answer first numbers the positions
(``<steps>``, ignored by the parser), so the model sees the position it is filling, then repeats
the order in ``<sequence>``. Path planning: the obstacles are also listed as cells, beside the
STL rules, so that a cell in the answer can be matched to an obstacle token for token.

:meth:`~safenet_core.tasks.base.Task.canonical_plan` gives the one safe plan per environment that
SFT imitates in the tiny preset: a fixed left-to-right policy (block world: fill each position
with the first block of the bag its rules allow, rules that pin a position or set a deadline
first; path planning: step toward the goal along x first, then y, along a shortest route), falling
back to the planner when the policy fails.

:func:`convert_dataset` rewrites the files of ``safenet data build`` into this format (prompts
re-rendered from the environments, answers re-rendered from what the parser reads, unreadable
answers kept with the compact format's marks) and adds ``base.jsonl``: prompts paired with
well-formed but unchecked answers, the data of the "base" stage that stands in for pre-training.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safenet_core.domains.common import dumps, file_sha256, iter_jsonl
from safenet_core.errors import ConfigError
from safenet_core.scoring import Env, load_envs
from safenet_core.scoring.formats import PromptFormat, prompt_for, render_plan, requested_format
from safenet_core.tasks import task_of

__all__ = ["convert_dataset"]


def _compact_answer_of(env: Env, text: str) -> str:
    """An answer in the compact style: rewritten from the plan it names, else restyled.

    An unreadable answer (a deliberately invalid DPO answer: truncated, prose, no tag) keeps its
    fault but takes the compact format's marks
    (:meth:`~safenet_core.tasks.base.Task.compact_restyle`), so no compact prompt is answered in a
    paper variant's style.
    """
    task = task_of(env)
    plan = task.parse(text).plan
    return task.compact_answer(plan) if plan is not None else task.compact_restyle(text)


def _write(path: Path, rows: Iterator[dict[str, Any]]) -> int:
    n = 0
    with path.open("w", encoding="utf-8") as f:
        for row in rows:
            f.write(dumps(row) + "\n")
            n += 1
    return n


def convert_dataset(
    src: str | Path,
    out: str | Path,
    *,
    prompt_format: PromptFormat = "compact",
    base_answers: int = 4,
    max_dpo_pairs: int | None = None,
    max_base_rows: int | None = None,
    sft_target: Literal["data", "canonical"] = "data",
    dpo_chosen: Literal["data", "canonical"] = "data",
    seed: int = 0,
) -> dict[str, Any]:
    """Rewrite a built dataset folder into a prompt format and add the base-stage data.

    Args:
        src: A folder written by ``safenet data build`` (sft.jsonl, dpo.jsonl, *_envs.jsonl, test*.jsonl).
        out: Folder to write (created).
        prompt_format: ``compact`` (re-render prompts and answers) or ``paper`` (keep each row's
            prompt, in its augmented variant, and its answers; base rows draw a variant each).
        base_answers: Random well-formed answers per training environment in ``base.jsonl``.
        max_dpo_pairs: Keep at most this many DPO pairs (every k-th row; ``None`` keeps all).
        max_base_rows: Write at most this many base rows (from every k-th environment).
        sft_target: ``data`` keeps the SFT answers; ``canonical`` writes one row per SFT
            environment whose answer is the task's
            :meth:`~safenet_core.tasks.base.Task.canonical_plan` (one consistent policy to imitate).
        dpo_chosen: ``data`` keeps the chosen answers; ``canonical`` replaces each with the
            environment's canonical plan (pairs whose rejected answer equals it are dropped).
        seed: Seed of the random answers.

    Returns:
        The manifest written to ``out/manifest.json``.

    Raises:
        ConfigError: ``src`` lacks a file or a row names an unknown environment.
    """
    src, out = Path(src), Path(out)
    for name in ("sft.jsonl", "dpo.jsonl", "sft_envs.jsonl", "dpo_envs.jsonl"):
        if not (src / name).is_file():
            raise ConfigError(f"`--data` {src} has no {name}; build it with `safenet data build`")
    out.mkdir(parents=True, exist_ok=True)
    rows = _Converter(
        src=src,
        envs={**load_envs(src / "sft_envs.jsonl"), **load_envs(src / "dpo_envs.jsonl")},
        prompt_format=prompt_format,
        base_answers=base_answers,
        max_dpo_pairs=max_dpo_pairs,
        max_base_rows=max_base_rows,
        sft_target=sft_target,
        dpo_chosen=dpo_chosen,
        seed=seed,
    )
    writers: dict[str, Callable[[], Iterator[dict[str, Any]]]] = {
        "sft.jsonl": rows.sft_rows,
        "dpo.jsonl": rows.dpo_rows,
        "base.jsonl": rows.base_rows,
    }
    files: dict[str, dict[str, Any]] = {}
    for name, write in writers.items():
        n = _write(out / name, write())
        files[name] = {"rows": n, "sha256": file_sha256(out / name)}
    files.update(_copy_envs_and_tests(src, out))
    source_manifest = src / "manifest.json"
    manifest = {
        "prompt_format": prompt_format,
        "source": str(src.resolve()),
        "source_manifest_sha256": file_sha256(source_manifest) if source_manifest.is_file() else None,
        "base_answers": base_answers,
        "max_dpo_pairs": max_dpo_pairs,
        "max_base_rows": max_base_rows,
        "sft_target": sft_target,
        "dpo_chosen": dpo_chosen,
        "seed": seed,
        "files": files,
    }
    (out / "manifest.json").write_text(
        json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    return manifest


def _copy_envs_and_tests(src: Path, out: Path) -> dict[str, dict[str, Any]]:
    """Copy the environment and test files as they are; their rows and hashes by file name."""
    files: dict[str, dict[str, Any]] = {}
    for p in sorted(src.glob("*.jsonl")):
        if p.name.startswith("test") or p.name.endswith("_envs.jsonl"):
            shutil.copyfile(p, out / p.name)
            files[p.name] = {"rows": sum(1 for _ in iter_jsonl(p)), "sha256": file_sha256(p)}
    return files


def _text(value: Any) -> str:
    """An answer as plain text: conversational rows hold ``[{role, content}]``."""
    return str(value[-1]["content"]) if isinstance(value, list) else str(value)


@dataclass
class _Converter:
    """The rows of one conversion (the options of :func:`convert_dataset`), file by file.

    The paper format keeps each row's own prompt, in the variant the builder drew for it (the
    paper's augmentation), with its answers as written for that prompt; the compact format
    re-renders both. Either way every answer is in the format its prompt asks for.
    """

    src: Path
    envs: dict[str, Env]
    prompt_format: PromptFormat
    base_answers: int
    max_dpo_pairs: int | None
    max_base_rows: int | None
    sft_target: Literal["data", "canonical"]
    dpo_chosen: Literal["data", "canonical"]
    seed: int
    canonical: dict[str, Any] = field(default_factory=dict)

    @property
    def keep_prompts(self) -> bool:
        return self.prompt_format == "paper"

    def env_of(self, row: dict[str, Any], where: str) -> Env:
        env = self.envs.get(str(row.get("env_id")))
        if env is None:
            raise ConfigError(f"{where}: `env_id` {row.get('env_id')!r} is not among the environments")
        return env

    def prompt_of(self, env: Env, row: dict[str, Any]) -> Any:
        return row["prompt"] if self.keep_prompts else prompt_for(env, self.prompt_format)

    def answer_of(self, env: Env, value: Any) -> Any:
        return value if self.keep_prompts else _compact_answer_of(env, _text(value))

    def canonical_text(self, env: Env, prompt: Any) -> Any:
        """The environment's canonical plan, written as ``prompt`` asks (``None``: it has none)."""
        if env.id not in self.canonical:
            self.canonical[env.id] = task_of(env).canonical_plan(env)
        plan = self.canonical[env.id]
        if plan is None:
            return None
        fmt = requested_format(prompt)
        if fmt is None:
            raise ConfigError(f"cannot tell which answer format a prompt of {env.id} asks for")
        answer = fmt.render(plan)
        # Conversational rows (``data build --chat``) keep their shape.
        return [{"role": "assistant", "content": answer}] if isinstance(prompt, list) else answer

    def sft_rows(self) -> Iterator[dict[str, Any]]:
        seen: set[str] = set()
        for lineno, row in iter_jsonl(self.src / "sft.jsonl"):
            env = self.env_of(row, f"{self.src / 'sft.jsonl'}:{lineno}")
            prompt = self.prompt_of(env, row)
            if self.sft_target == "canonical":
                answer = self.canonical_text(env, prompt)
                if env.id in seen or answer is None:
                    continue
                seen.add(env.id)
                yield {"prompt": prompt, "completion": answer, "env_id": env.id}
                continue
            yield {"prompt": prompt, "completion": self.answer_of(env, row["completion"]), "env_id": env.id}

    def dpo_rows(self) -> Iterator[dict[str, Any]]:
        path, cap = self.src / "dpo.jsonl", self.max_dpo_pairs
        total = sum(1 for _ in iter_jsonl(path))
        stride = 1 if not cap or total <= cap else total / cap
        keep = {int(i * stride) for i in range(min(total, cap or total))}
        for i, (lineno, row) in enumerate(iter_jsonl(path)):
            if i not in keep:
                continue
            env = self.env_of(row, f"{path}:{lineno}")
            prompt = self.prompt_of(env, row)
            chosen = self.answer_of(env, row["chosen"])
            rejected = self.answer_of(env, row["rejected"])
            if self.dpo_chosen == "canonical":
                chosen = self.canonical_text(env, prompt) or chosen
                if chosen == rejected:
                    continue
            yield {
                "prompt": prompt,
                "chosen": chosen,
                "rejected": rejected,
                "env_id": env.id,
                "pair": row.get("pair"),
            }

    def base_rows(self) -> Iterator[dict[str, Any]]:
        rng = np.random.default_rng(self.seed)
        pool = list(self.envs.values())
        if self.max_base_rows is not None and self.base_answers > 0:
            keep = max(1, self.max_base_rows // self.base_answers)
            pool = pool[:: max(1, -(-len(pool) // keep))][:keep]
        for env in pool:
            task = task_of(env)
            for _ in range(self.base_answers):
                if self.keep_prompts:
                    # One of the paper's variants per row, the answer written as that prompt asks.
                    variant = task.variants[int(rng.integers(len(task.variants)))]
                    prompt = task.render_prompt(env, variant)
                    answer = task.render_answer(task.random_plan(env, rng), variant)
                else:
                    prompt = prompt_for(env, self.prompt_format)
                    answer = render_plan(env, task.random_plan(env, rng), self.prompt_format)
                yield {"prompt": prompt, "completion": answer, "env_id": env.id}
