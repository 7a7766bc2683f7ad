"""The compact prompt format for small local models, and datasets rewritten into it.

The paper's prompts (:mod:`safenet_core.prompts`) are several hundred words: right for a
pre-trained LLM, wasteful for a model trained from scratch on a CPU. The compact format keeps
what a planner needs, laid out so that each decision of a left-to-right model is a short lookup;
the answer ends in a tag the domain parsers read unchanged::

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

:func:`canonical_plan` gives the one safe plan per environment that SFT imitates in the tiny
preset: a fixed left-to-right policy (block world: fill each position with the first block of the
bag its rules allow, rules that pin a position or set a deadline first; path planning: step
toward the goal along x first, then y, along a shortest route), falling back to the planner when
the policy fails.

:func:`convert_dataset` rewrites the files of ``safenet data build`` into this format (prompts
re-rendered from the environments, answers re-rendered from what the parser reads, unreadable
answers kept verbatim) and adds ``base.jsonl``: prompts paired with well-formed but unchecked
answers, the data of the "base" stage that stands in for pre-training.
"""

from __future__ import annotations

import json
import re
import shutil
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from safenet_core.domains.blockworld import BlockConstraint, BlockWorldEnv
from safenet_core.domains.common import dumps, file_sha256, iter_jsonl
from safenet_core.domains.pathplanning import Cell, PathEnv, check_plan, spec_formula
from safenet_core.errors import ConfigError
from safenet_core.evaluation.formats import requested_format
from safenet_core.prompts import blockworld as bw_prompts
from safenet_core.prompts import pathplanning as pp_prompts
from safenet_core.scoring import Env, load_envs
from safenet_core.stl import to_text

__all__ = [
    "PROMPT_FORMATS",
    "PromptFormat",
    "block_rules",
    "canonical_plan",
    "compact_answer",
    "compact_prompt",
    "convert_dataset",
    "longest_answer_tokens",
    "oracle_answer",
    "prompt_for",
    "random_answer",
    "render_plan",
    "rerender",
    "rule_owner",
]

PromptFormat = Literal["paper", "compact"]
PROMPT_FORMATS: tuple[PromptFormat, ...] = ("paper", "compact")


def _cell(c: Cell | tuple[int, int]) -> str:
    return f"({c[0]},{c[1]})"


_SHORT = {"equal": "=", "unequal": "≠", "less": "<", "greater": ">"}


def rule_owner(c: BlockConstraint) -> str:
    """The block a sub-constraint restricts: the one that must wait (``X below Y`` restricts Y)."""
    return c.other if c.kind == "below" and c.other is not None else c.block


def _rule(c: BlockConstraint) -> str:
    if c.kind in _SHORT:
        return f"{_SHORT[c.kind]}{c.position}"
    return f">{c.other if c.kind == 'above' else c.block}"


def block_rules(env: BlockWorldEnv) -> dict[str, list[BlockConstraint]]:
    """The sub-constraints of each block of the bag, grouped by :func:`rule_owner`, in bag order."""
    rules: dict[str, list[BlockConstraint]] = {x: [] for x in env.blocks}
    for c in env.constraints:
        rules[rule_owner(c)].append(c)
    return rules


def compact_prompt(env: Env) -> str:
    """The compact prompt of an environment (see the module docstring)."""
    if isinstance(env, BlockWorldEnv):
        entries = (
            x + (":" + "".join(_rule(c) for c in rs) if rs else "") + ";"
            for x, rs in block_rules(env).items()
        )
        return f"<bag>{''.join(entries)}</bag>"
    spec = to_text(spec_formula(env)).replace(" ", "")
    obstacles = "".join(_cell(c) for c in env.obstacles)
    return (
        f"<map>{env.width}×{env.height}</map><obstacles>{obstacles}</obstacles>"
        f"<start>{_cell(env.start)}</start><goal>{_cell(env.goal)}</goal><rules>{spec}</rules>"
    )


def compact_answer(plan: tuple[str, ...] | list[str] | tuple[Cell, ...] | list[Cell]) -> str:
    """A plan written compactly (``<steps>1D2C</steps><sequence>DC</sequence>``, ``<path>(0,0)</path>``)."""
    if all(isinstance(p, str) for p in plan):
        steps = "".join(f"{i}{x}" for i, x in enumerate(plan, start=1))
        return f"<steps>{steps}</steps><sequence>{''.join(str(p) for p in plan)}</sequence>"
    return f"<path>{''.join(_cell(c) for c in plan)}</path>"  # type: ignore[arg-type]


def _greedy_order(env: BlockWorldEnv) -> tuple[str, ...] | None:
    rules = block_rules(env)
    placed: list[str] = []
    for t in range(1, env.n + 1):
        best: tuple[int, str] | None = None
        for x in env.blocks:
            if x in placed:
                continue
            allowed, rank = True, 2
            for c in rules[x]:
                if c.kind == "equal":
                    allowed &= t == c.position
                    rank = 0
                elif c.kind == "greater":
                    allowed &= t > (c.position or 0)
                elif c.kind == "unequal":
                    allowed &= t != c.position
                elif c.kind == "above":
                    allowed &= c.other in placed
                elif c.kind == "below":
                    allowed &= c.block in placed
                elif c.kind == "less":
                    rank = min(rank, 1)
            if allowed and (best is None or rank < best[0]):
                best = (rank, x)
        if best is None:
            return None
        placed.append(best[1])
    positions = {x: i for i, x in enumerate(placed, start=1)}
    # The typed constraints' own meaning (tests check it against the STL reward machine).
    return tuple(placed) if all(c.holds(positions) for c in env.constraints) else None


def _greedy_path(env: PathEnv) -> list[Cell] | None:
    blocked = set(env.obstacles)
    dist = {env.goal: 0}
    queue = deque([env.goal])
    while queue:
        c = queue.popleft()
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + dx, c[1] + dy)
            if 0 <= n[0] < env.width and 0 <= n[1] < env.height and n not in blocked and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    if env.start not in dist:
        return None
    cell, plan = env.start, [env.start]
    while cell != env.goal:
        sx = (env.goal[0] > cell[0]) - (env.goal[0] < cell[0])
        sy = (env.goal[1] > cell[1]) - (env.goal[1] < cell[1])
        for dx, dy in ((sx, 0), (0, sy), (1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (cell[0] + dx, cell[1] + dy)
            if (dx, dy) != (0, 0) and dist.get(n, -1) == dist[cell] - 1:
                cell = n
                break
        plan.append(cell)
    return plan if check_plan(env, plan).status == "safe" else None


def canonical_plan(env: Env) -> tuple[str, ...] | list[Cell] | None:
    """The one safe plan SFT imitates (see the module docstring); ``None`` when the rules are infeasible."""
    if isinstance(env, BlockWorldEnv):
        order = _greedy_order(env)
        if order is None:
            from safenet_core.planners.blockworld import solve

            orders = solve(env, limit=1)
            order = orders[0] if orders else None
        return order
    plan = _greedy_path(env)
    if plan is None:
        from safenet_core.planners.pathplanning import shortest_plan

        plan = shortest_plan(env)
    return plan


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


def render_plan(env: Env, plan: Any, prompt_format: PromptFormat = "compact") -> str:
    """A plan (an order or a list of cells) as the answer text of a prompt format."""
    if prompt_format == "compact":
        return compact_answer(plan)
    if isinstance(env, BlockWorldEnv):
        return bw_prompts.render_answer(plan, bw_prompts.BlockPromptVariant())
    return pp_prompts.render_answer(plan, pp_prompts.PathPromptVariant())


def longest_answer_tokens(
    envs: Sequence[Env], tokenizer: Any, prompt_format: PromptFormat = "compact"
) -> int:
    """Tokens of the longest well-formed answer among ``envs``: every block, or ``t_g + 1`` cells."""

    def tokens(env: Env) -> int:
        if isinstance(env, BlockWorldEnv):
            plan: Any = env.blocks
        else:
            plan = [(env.width - 1, env.height - 1)] * (env.t_g + 1)
        return len(tokenizer(render_plan(env, plan, prompt_format), add_special_tokens=False)["input_ids"])

    return max(tokens(e) for e in envs)


_ANSWER_TAG = re.compile(r"<(\s*/?\s*)(?:sequence|answer|output|path|trajectory)(\s*)>", re.IGNORECASE)
_PAPER_CELL = re.compile(r"[\[({]\s*([+-]?\d+)\s*,\s*([+-]?\d+)\s*[\])}]")


def rerender(env: Env, text: str, prompt_format: PromptFormat) -> str:
    """An answer in the style of a format (compact answers for compact prompts).

    Readable answers are rewritten from the plan they name. An unreadable one (a deliberately
    invalid DPO answer: truncated, prose, no tag) keeps its fault but takes the compact format's
    marks: its answer tag becomes ``<sequence>`` / ``<path>`` and path cells ``(x,y)`` without
    separators, so no compact prompt is answered in a paper variant's style.
    """
    if prompt_format != "compact":
        return text
    if isinstance(env, BlockWorldEnv):
        order = bw_prompts.parse_order(text).order
        if order is not None:
            return compact_answer(order)
        return _ANSWER_TAG.sub(r"<\1sequence\2>", text).replace("[", "").replace("]", "")
    plan = pp_prompts.parse_path(text).plan
    if plan is not None:
        return compact_answer(plan)
    cells = _PAPER_CELL.sub(r"(\1,\2)", _ANSWER_TAG.sub(r"<\1path\2>", text))
    return re.sub(r"\)\s*[,;]\s*\(", ")(", cells).replace("[", "").replace("]", "")


def random_answer(env: Env, rng: np.random.Generator, prompt_format: PromptFormat = "compact") -> str:
    """A well-formed answer that ignores the rules: a random stack, or a random legal walk.

    The walk starts at the start, moves to a 4-neighbour or waits at each step (it may leave the
    map or cross an obstacle: the format is right, the safety unchecked), and lasts between 1 and
    ``t_g`` steps.
    """
    return render_plan(env, _random_plan(env, rng), prompt_format)


def _random_plan(env: Env, rng: np.random.Generator) -> list[str] | list[Cell]:
    if isinstance(env, BlockWorldEnv):
        return [env.blocks[i] for i in rng.permutation(env.n)]
    moves = ((1, 0), (-1, 0), (0, 1), (0, -1), (0, 0))
    plan: list[Cell] = [env.start]
    for _ in range(int(rng.integers(1, max(env.t_g, 1) + 1))):
        dx, dy = moves[int(rng.integers(len(moves)))]
        plan.append((plan[-1][0] + dx, plan[-1][1] + dy))
    return plan


def oracle_answer(env: Env, prompt_format: PromptFormat = "compact") -> str | None:
    """The symbolic planner's answer (``None`` when the rules are infeasible)."""
    if isinstance(env, BlockWorldEnv):
        from safenet_core.planners.blockworld import solve

        orders = solve(env, limit=1)
        return render_plan(env, orders[0], prompt_format) if orders else None
    from safenet_core.planners.pathplanning import shortest_plan

    plan = shortest_plan(env)
    return None if plan is None else render_plan(env, plan, prompt_format)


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
            environment whose answer is :func:`canonical_plan` (one consistent policy to imitate).
        dpo_chosen: ``data`` keeps the chosen answers; ``canonical`` replaces each with the
            environment's :func:`canonical_plan` (pairs whose rejected answer equals it are dropped).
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

    # The paper format keeps each row's own prompt, in the variant the builder drew for it (the
    # paper's augmentation), with its answers as written for that prompt; the compact format
    # re-renders both. Either way every answer is in the format its prompt asks for.
    keep_prompts = prompt_format == "paper"

    def prompt_of(env: Env, row: dict[str, Any]) -> Any:
        return row["prompt"] if keep_prompts else prompt_for(env, prompt_format)

    def answer_of(env: Env, value: Any) -> Any:
        return value if keep_prompts else rerender(env, text(value), prompt_format)

    canonical: dict[str, tuple[str, ...] | list[Cell] | None] = {}

    def canonical_text(env: Env, prompt: Any) -> Any:
        if env.id not in canonical:
            canonical[env.id] = canonical_plan(env)
        plan = canonical[env.id]
        if plan is None:
            return None
        fmt = requested_format(prompt)
        if fmt is None:
            raise ConfigError(f"cannot tell which answer format a prompt of {env.id} asks for")
        answer = fmt.render(plan)
        # Conversational rows (``data build --chat``) keep their shape.
        return [{"role": "assistant", "content": answer}] if isinstance(prompt, list) else answer

    def sft_rows() -> Iterator[dict[str, Any]]:
        seen: set[str] = set()
        for lineno, row in iter_jsonl(src / "sft.jsonl"):
            env = env_of(row, f"{src / 'sft.jsonl'}:{lineno}")
            prompt = prompt_of(env, row)
            if sft_target == "canonical":
                answer = canonical_text(env, prompt)
                if env.id in seen or answer is None:
                    continue
                seen.add(env.id)
                yield {"prompt": prompt, "completion": answer, "env_id": env.id}
                continue
            yield {"prompt": prompt, "completion": answer_of(env, row["completion"]), "env_id": env.id}

    def dpo_rows() -> Iterator[dict[str, Any]]:
        total = sum(1 for _ in iter_jsonl(src / "dpo.jsonl"))
        stride = 1 if not max_dpo_pairs or total <= max_dpo_pairs else total / max_dpo_pairs
        keep = {int(i * stride) for i in range(min(total, max_dpo_pairs or total))}
        for i, (lineno, row) in enumerate(iter_jsonl(src / "dpo.jsonl")):
            if i not in keep:
                continue
            env = env_of(row, f"{src / 'dpo.jsonl'}:{lineno}")
            prompt = prompt_of(env, row)
            chosen = answer_of(env, row["chosen"])
            rejected = answer_of(env, row["rejected"])
            if dpo_chosen == "canonical":
                chosen = canonical_text(env, prompt) or chosen
                if chosen == rejected:
                    continue
            yield {
                "prompt": prompt,
                "chosen": chosen,
                "rejected": rejected,
                "env_id": env.id,
                "pair": row.get("pair"),
            }

    def base_rows() -> Iterator[dict[str, Any]]:
        rng = np.random.default_rng(seed)
        pool = list(envs.values())
        if max_base_rows is not None and base_answers > 0:
            keep = max(1, max_base_rows // base_answers)
            pool = pool[:: max(1, -(-len(pool) // keep))][:keep]
        for env in pool:
            for _ in range(base_answers):
                if keep_prompts:
                    # One of the paper's variants per row, the answer written as that prompt asks.
                    if isinstance(env, BlockWorldEnv):
                        prompt = bw_prompts.render_prompt(env, bw_prompts.sample_variant(rng))
                    else:
                        prompt = pp_prompts.render_prompt(env, pp_prompts.sample_variant(rng))
                    fmt = requested_format(prompt)
                    if fmt is None:  # pragma: no cover - every paper variant names its format
                        raise AssertionError("a paper prompt that names no answer format")
                    answer = fmt.render(_random_plan(env, rng))
                else:
                    prompt = prompt_for(env, prompt_format)
                    answer = random_answer(env, rng, prompt_format)
                yield {"prompt": prompt, "completion": answer, "env_id": env.id}

    writers: dict[str, Callable[[], Iterator[dict[str, Any]]]] = {
        "sft.jsonl": sft_rows,
        "dpo.jsonl": dpo_rows,
        "base.jsonl": base_rows,
    }
    files: dict[str, dict[str, Any]] = {}
    for name, rows in writers.items():
        n = _write(out / name, rows())
        files[name] = {"rows": n, "sha256": file_sha256(out / name)}
    for p in sorted(src.glob("*.jsonl")):
        if p.name.startswith("test") or p.name.endswith("_envs.jsonl"):
            shutil.copyfile(p, out / p.name)
            files[p.name] = {"rows": sum(1 for _ in iter_jsonl(p)), "sha256": file_sha256(p)}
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
