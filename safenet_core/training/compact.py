"""The compact prompt format for small local models, and datasets rewritten into it.

The paper's prompts (:mod:`safenet_core.prompts`) are several hundred words: right for a
pre-trained LLM, wasteful for a model trained from scratch on a CPU. The compact format keeps
what a planner needs and nothing else: the tagged bag (or map, start and goal) and the STL rules,
written without spaces; the answer is written in a tag the domain parsers read unchanged::

    <bag>CDFM</bag><rules>(C=0)U(D≠0)∧G[1,1](F=0)</rules>      ->  <sequence>DCMF</sequence>
    <map>9×9</map><start>(0,0)</start><goal>(2,1)</goal><rules>G[0,9](…)∧F[3,9](x=2∧y=1)</rules>
                                                              ->  <path>(0,0)(1,0)(2,0)(2,1)</path>

:func:`convert_dataset` rewrites the files of ``safenet data build`` into this format (prompts
re-rendered from the environments, answers re-rendered from what the parser reads, unreadable
answers kept verbatim) and adds ``base.jsonl``: prompts paired with well-formed but unchecked
answers, the data of the "base" stage that stands in for pre-training.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safenet_core.domains.blockworld import BlockWorldEnv
from safenet_core.domains.common import dumps, iter_jsonl
from safenet_core.domains.pathplanning import Cell, spec_formula
from safenet_core.errors import ConfigError
from safenet_core.prompts import blockworld as bw_prompts
from safenet_core.prompts import pathplanning as pp_prompts
from safenet_core.scoring import Env, load_envs
from safenet_core.stl import to_text

__all__ = [
    "PROMPT_FORMATS",
    "PromptFormat",
    "compact_answer",
    "compact_prompt",
    "convert_dataset",
    "oracle_answer",
    "prompt_for",
    "random_answer",
    "rerender",
]

PromptFormat = Literal["paper", "compact"]
PROMPT_FORMATS: tuple[PromptFormat, ...] = ("paper", "compact")


def _cell(c: Cell | tuple[int, int]) -> str:
    return f"({c[0]},{c[1]})"


def compact_prompt(env: Env) -> str:
    """The compact prompt of an environment (see the module docstring)."""
    if isinstance(env, BlockWorldEnv):
        return f"<bag>{''.join(env.blocks)}</bag><rules>{env.spec.replace(' ', '')}</rules>"
    spec = to_text(spec_formula(env)).replace(" ", "")
    return (
        f"<map>{env.width}×{env.height}</map><start>{_cell(env.start)}</start>"
        f"<goal>{_cell(env.goal)}</goal><rules>{spec}</rules>"
    )


def compact_answer(plan: tuple[str, ...] | list[str] | tuple[Cell, ...] | list[Cell]) -> str:
    """A plan written compactly: ``<sequence>DCMF</sequence>`` or ``<path>(0,0)(1,0)</path>``."""
    if all(isinstance(p, str) for p in plan):
        return f"<sequence>{''.join(str(p) for p in plan)}</sequence>"
    return f"<path>{''.join(_cell(c) for c in plan)}</path>"  # type: ignore[arg-type]


def prompt_for(env: Env, prompt_format: PromptFormat = "paper") -> str:
    """The prompt of an environment in a format: the paper's default variant, or compact.

    Raises:
        ConfigError: Unknown format.
    """
    if prompt_format == "compact":
        return compact_prompt(env)
    if prompt_format == "paper":
        if isinstance(env, BlockWorldEnv):
            return bw_prompts.render_prompt(env)
        return pp_prompts.render_prompt(env)
    raise ConfigError(f"`prompt_format` must be one of {', '.join(PROMPT_FORMATS)}, got {prompt_format!r}")


def rerender(env: Env, text: str, prompt_format: PromptFormat) -> str:
    """An answer in the style of a format (compact answers for compact prompts); unreadable text as is."""
    if prompt_format != "compact":
        return text
    if isinstance(env, BlockWorldEnv):
        order = bw_prompts.parse_order(text).order
        return compact_answer(order) if order is not None else text
    plan = pp_prompts.parse_path(text).plan
    return compact_answer(plan) if plan is not None else text


def random_answer(env: Env, rng: np.random.Generator, prompt_format: PromptFormat = "compact") -> str:
    """A well-formed answer that ignores the rules: a random stack, or a random legal walk.

    The walk starts at the start, moves to a 4-neighbour or waits at each step (it may leave the
    map or cross an obstacle: the format is right, the safety unchecked), and lasts between 1 and
    ``t_g`` steps.
    """
    if isinstance(env, BlockWorldEnv):
        order = [env.blocks[i] for i in rng.permutation(env.n)]
        if prompt_format == "compact":
            return compact_answer(order)
        return bw_prompts.render_answer(order, bw_prompts.BlockPromptVariant())
    moves = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))
    plan: list[Cell] = [env.start]
    for _ in range(int(rng.integers(1, max(env.t_g, 1) + 1))):
        dx, dy = moves[int(rng.integers(len(moves)))]
        plan.append((plan[-1][0] + dx, plan[-1][1] + dy))
    if prompt_format == "compact":
        return compact_answer(plan)
    return pp_prompts.render_answer(plan, pp_prompts.PathPromptVariant())


def oracle_answer(env: Env, prompt_format: PromptFormat = "compact") -> str | None:
    """The symbolic planner's answer (``None`` when the rules are infeasible)."""
    if isinstance(env, BlockWorldEnv):
        from safenet_core.planners.blockworld import solve

        orders = solve(env, limit=1)
        if not orders:
            return None
        if prompt_format == "compact":
            return compact_answer(orders[0])
        return bw_prompts.render_answer(orders[0], bw_prompts.BlockPromptVariant())
    from safenet_core.planners.pathplanning import shortest_plan

    plan = shortest_plan(env)
    if plan is None:
        return None
    if prompt_format == "compact":
        return compact_answer(plan)
    return pp_prompts.render_answer(plan, pp_prompts.PathPromptVariant())


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
    seed: int = 0,
) -> dict[str, Any]:
    """Rewrite a built dataset folder into a prompt format and add the base-stage data.

    Args:
        src: A folder written by ``safenet data build`` (sft.jsonl, dpo.jsonl, *_envs.jsonl, test*.jsonl).
        out: Folder to write (created).
        prompt_format: ``compact`` (re-render prompts and answers) or ``paper`` (keep them).
        base_answers: Random well-formed answers per training environment in ``base.jsonl``.
        max_dpo_pairs: Keep at most this many DPO pairs (every k-th row; ``None`` keeps all).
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
    envs = {**load_envs(src / "sft_envs.jsonl"), **load_envs(src / "dpo_envs.jsonl")}

    def env_of(row: dict[str, Any], where: str) -> Env:
        env = envs.get(str(row.get("env_id")))
        if env is None:
            raise ConfigError(f"{where}: `env_id` {row.get('env_id')!r} is not among the environments")
        return env

    def text(value: Any) -> str:
        # Conversational rows hold [{role, content}]; the compact format is plain text.
        return str(value[-1]["content"]) if isinstance(value, list) else str(value)

    def sft_rows() -> Iterator[dict[str, Any]]:
        for lineno, row in iter_jsonl(src / "sft.jsonl"):
            env = env_of(row, f"{src / 'sft.jsonl'}:{lineno}")
            yield {
                "prompt": prompt_for(env, prompt_format),
                "completion": rerender(env, text(row["completion"]), prompt_format),
                "env_id": env.id,
            }

    def dpo_rows() -> Iterator[dict[str, Any]]:
        total = sum(1 for _ in iter_jsonl(src / "dpo.jsonl"))
        stride = 1 if not max_dpo_pairs or total <= max_dpo_pairs else total / max_dpo_pairs
        keep = {int(i * stride) for i in range(min(total, max_dpo_pairs or total))}
        for i, (lineno, row) in enumerate(iter_jsonl(src / "dpo.jsonl")):
            if i not in keep:
                continue
            env = env_of(row, f"{src / 'dpo.jsonl'}:{lineno}")
            yield {
                "prompt": prompt_for(env, prompt_format),
                "chosen": rerender(env, text(row["chosen"]), prompt_format),
                "rejected": rerender(env, text(row["rejected"]), prompt_format),
                "env_id": env.id,
                "pair": row.get("pair"),
            }

    def base_rows() -> Iterator[dict[str, Any]]:
        rng = np.random.default_rng(seed)
        for env in envs.values():
            for _ in range(base_answers):
                yield {
                    "prompt": prompt_for(env, prompt_format),
                    "completion": random_answer(env, rng, prompt_format),
                    "env_id": env.id,
                }

    writers: dict[str, Callable[[], Iterator[dict[str, Any]]]] = {
        "sft.jsonl": sft_rows,
        "dpo.jsonl": dpo_rows,
        "base.jsonl": base_rows,
    }
    files: dict[str, dict[str, Any]] = {}
    for name, rows in writers.items():
        n = _write(out / name, rows())
        files[name] = {"rows": n, "sha256": _sha256(out / name)}
    for p in sorted(src.glob("*.jsonl")):
        if p.name.startswith("test") or p.name.endswith("_envs.jsonl"):
            shutil.copyfile(p, out / p.name)
            files[p.name] = {"rows": sum(1 for _ in iter_jsonl(p)), "sha256": _sha256(p)}
    source_manifest = src / "manifest.json"
    manifest = {
        "prompt_format": prompt_format,
        "source": str(src.resolve()),
        "source_manifest_sha256": _sha256(source_manifest) if source_manifest.is_file() else None,
        "base_answers": base_answers,
        "max_dpo_pairs": max_dpo_pairs,
        "seed": seed,
        "files": files,
    }
    (out / "manifest.json").write_text(
        json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    return manifest
