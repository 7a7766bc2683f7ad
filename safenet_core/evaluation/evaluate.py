"""``safenet evaluate``: plans from models and baselines, classified and reported (paper V-B).

For each model (a hub id, a model folder, or a run folder of ``safenet train``) the test prompts
are answered in batches; every answer is classified by its task's parser and reward machine.
Two reference sources appear in every report for scale: ``random`` (well-formed random plans, the
floor) and ``planner`` (the symbolic planners, the ceiling: always safe on generated tests).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError, SafenetError
from safenet_core.models.load import is_adapter, read_run
from safenet_core.progress import Log
from safenet_core.scoring import Env, iter_envs, read_plans, score_plans
from safenet_core.scoring.formats import (
    PromptFormat,
    longest_answer_tokens_by_level,
    prompt_for,
    prompt_format_of,
    render_plan,
)
from safenet_core.tasks import task_of

if TYPE_CHECKING:
    from safenet_core.evaluation.generate import GenerationStats

__all__ = [
    "DECODES",
    "EvalConfig",
    "ModelSpec",
    "evaluate",
    "load_test_envs",
    "masked_caps",
    "oracle_answer",
    "random_answer",
]

# "constrained" decodes only well-formed answers (safenet_core.evaluation.answer_grammar, masked over
# any tokenizer by safenet_core.evaluation.token_mask); "shielded" only well-formed answers from
# which the specification still holds (safenet_core.evaluation.shield).
DECODES = (
    "greedy",
    "best-of-k",
    "constrained",
    "constrained-best-of-k",
    "shielded",
    "shielded-best-of-k",
)


@dataclass(frozen=True)
class ModelSpec:
    """A model to evaluate.

    Attributes:
        ref: Hub id, model folder or run folder.
        label: Its name in the report (default: the run's stage, or the folder name).
        prompt_format: ``paper`` or ``compact`` (default: the run's, else paper).
    """

    ref: str
    label: str | None = None
    prompt_format: PromptFormat | None = None


@dataclass(frozen=True)
class EvalConfig:
    """How to generate.

    Attributes:
        decode: Any of :data:`DECODES` (each gives its own rows): ``greedy``, ``best-of-k``
            (verifier-guided), both again with constrained decoding (always well-formed), and
            both with the runtime shield (``shielded``: always safe on a feasible environment;
            its plan rows and costs count the shield's interventions).
        k: Samples per prompt for best-of-k.
        temperature: Sampling temperature for best-of-k.
        batch_size: Prompts per generate call.
        max_new_tokens: Longest answer (``None``: enough for the longest plan of each level; for
            constrained and shielded decoding its length in characters, which no tokenization
            of it exceeds, so no masked answer is cut).
        limit: Evaluate at most this many environments per file.
        seed: Seed of sampling and of the random baseline.
        chat: Wrap prompts in the tokenizer's chat template (``None``: as the run was trained, else
            when the tokenizer has a template of its own).
        baselines: Add the random and planner rows.
    """

    decode: tuple[str, ...] = ("greedy",)
    k: int = 8
    temperature: float = 1.0
    batch_size: int = 32
    max_new_tokens: int | None = None
    limit: int | None = None
    seed: int = 0
    chat: bool | None = None
    baselines: bool = True
    notes: tuple[str, ...] = field(default_factory=tuple)


def load_test_envs(files: Sequence[str | Path], limit: int | None = None) -> list[Env]:
    """The environments of the test files, in file order (``limit`` per file).

    Raises:
        ConfigError: A file is missing, invalid or empty.
    """
    envs: list[Env] = []
    for f in files:
        got: list[Env] = []
        for env in iter_envs(f):
            if limit is not None and len(got) >= limit:
                break
            got.append(env)
        if not got:
            raise ConfigError(f"`--envs` {f} has no environments")
        envs.extend(got)
    return envs


def random_answer(env: Env, rng: np.random.Generator, prompt_format: PromptFormat = "compact") -> str:
    """The ``random`` baseline: a well-formed answer that ignores the rules (the task's random plan).

    Args:
        env: The environment.
        rng: The random generator.
        prompt_format: The format the answer is written in.
    """
    return render_plan(env, task_of(env).random_plan(env, rng), prompt_format)


def oracle_answer(env: Env, prompt_format: PromptFormat = "compact") -> str | None:
    """The ``planner`` baseline: the symbolic planner's answer (``None`` when the rules are infeasible).

    Args:
        env: The environment.
        prompt_format: The format the answer is written in.
    """
    plan = task_of(env).solve(env)
    return None if plan is None else render_plan(env, plan, prompt_format)


def _max_new_tokens(envs: Sequence[Env], fmt: PromptFormat, tokenizer: Any) -> list[int]:
    """Each environment's answer cap: its level's longest well-formed answer and a margin.

    A compact answer is what the model was trained to write, so a few tokens spare are enough; a
    pre-trained model answering a paper prompt may write words around the answer, so it gets half
    as much again and 24 tokens. A cap per level, not one for all: a runaway answer to a small map
    stops at the small maps' longest plan, not the large maps'.
    """
    return [
        n + 8 if fmt == "compact" else n + n // 2 + 24
        for n in longest_answer_tokens_by_level(envs, tokenizer, fmt)
    ]


def masked_caps(envs: Sequence[Env], fmt: PromptFormat) -> list[int]:
    """Each environment's answer cap under a token mask: its level's longest answer in characters
    and one for EOS. Every allowed token writes at least one character, so the mask can spell an
    answer in any tokenization (SmolLM2 may write ``<sequence>`` in one token or in ten) and
    still end it before the cap."""
    longest: dict[str, int] = {}
    for env in envs:
        n = len(render_plan(env, task_of(env).longest_plan(env), fmt))
        longest[str(env.level)] = max(longest.get(str(env.level), 0), n)
    return [longest[str(env.level)] + 1 for env in envs]


def _resolve(spec: ModelSpec) -> tuple[str, PromptFormat, dict[str, Any]]:
    run = read_run(spec.ref) if Path(spec.ref).is_dir() else {"config": {}, "summary": {}}
    label = spec.label or run["config"].get("stage") or Path(spec.ref).name
    fmt = spec.prompt_format or run["config"].get("prompt_format") or _built_for(spec.ref)
    return label, fmt, run


def _unique_labels(
    models: Sequence[ModelSpec], resolved: list[tuple[str, PromptFormat, dict[str, Any]]], baselines: bool
) -> list[tuple[str, PromptFormat, dict[str, Any]]]:
    """Each model's source name, one of its own: two runs of one stage (two rounds of
    shield-sft) are told apart by their folders' names, then by their place in the list.

    Raises:
        ConfigError: The same ``--label`` given twice, or a label the baselines use.
    """
    taken = {"random", "planner"} if baselines else set()
    given = [m.label for m in models if m.label]
    for label in given:
        if given.count(label) > 1:
            raise ConfigError(
                f"two models are both labelled {label!r} (`--label`): give each a name of its own"
            )
        if label in taken:
            raise ConfigError(f"the label {label!r} is a baseline's name in the report: choose another")
    labels = [label for label, _, _ in resolved]
    counts = Counter(labels)
    for i, (spec, label) in enumerate(zip(models, labels, strict=True)):
        if spec.label is None and (counts[label] > 1 or label in taken):
            labels[i] = f"{label} ({Path(spec.ref).name})"
    counts = Counter(labels)
    seen: Counter[str] = Counter()
    for i, label in enumerate(labels):
        if counts[label] > 1 or label in taken:  # the same folder name twice: number them
            seen[label] += 1
            labels[i] = f"{label} #{seen[label]}"
    return [(label, fmt, run) for label, (_, fmt, run) in zip(labels, resolved, strict=True)]


def _built_for(ref: str) -> PromptFormat:
    """The format a model folder without a run config answers in: compact for the task tokenizer of
    ``safenet model init`` (what it was built and trained for, as ``train`` resolves it), else the
    paper's prompt (pre-trained models, hub ids)."""
    if not Path(ref).is_dir():
        return "paper"
    from safenet_core.models.load import is_task_tokenizer, load_tokenizer

    try:
        tokenizer = load_tokenizer(ref)
    except SafenetError:
        return "paper"  # loading the model says what is wrong with the folder
    return "compact" if is_task_tokenizer(tokenizer) else "paper"


def _interventions(envs: Sequence[Env], counts: Sequence[Any]) -> dict[str, Any]:
    """A shielded source's intervention rate per level (and ``all``) and the counts behind it.

    The rate is blocked choice points over all choice points
    (:func:`~safenet_core.evaluation.shield.intervention_rate`), and beside it intervened plan
    steps over plan steps (``step_intervention_rate``, the same for every tokenizer); ``None``
    where a level had none.
    """
    from safenet_core.evaluation.shield import ShieldCount, intervention_rate, step_intervention_rate

    by_level: dict[str, list[ShieldCount]] = {}
    for env, c in zip(envs, counts, strict=True):
        by_level.setdefault(str(env.level), []).append(c)
    if len(by_level) > 1:
        by_level["all"] = list(counts)
    rates = {lv: intervention_rate(cs) for lv, cs in by_level.items()}
    per_step = {lv: step_intervention_rate(cs) for lv, cs in by_level.items()}
    return {
        "intervention_rate": {lv: None if r is None else round(r, 4) for lv, r in rates.items()},
        "step_intervention_rate": {lv: None if r is None else round(r, 4) for lv, r in per_step.items()},
        "shield": {
            lv: {
                "steps": sum(c.steps for c in cs),
                "blocked": sum(c.blocked for c in cs),
                "unshielded": sum(c.unshielded for c in cs),
                "plan_steps": sum(c.plan_steps for c in cs),
                "plan_blocked": sum(c.plan_blocked for c in cs),
            }
            for lv, cs in by_level.items()
        },
    }


def evaluate(
    models: Sequence[ModelSpec],
    env_files: Sequence[str | Path],
    out: str | Path,
    config: EvalConfig | None = None,
    *,
    log: Log = print,
    progress: bool = False,
) -> dict[str, Any]:
    """Generate, classify and report; writes plans.jsonl, report.json, report.md and PNG figures.

    Args:
        models: Models to evaluate (may be empty: then only the baselines).
        env_files: Test environment files (``test.jsonl``, ``test_small.jsonl``, …).
        out: Folder to write (created).
        config: Generation options.
        log: Where progress lines go.
        progress: Show a progress bar on stderr while each model and decoding answers.

    Returns:
        The JSON report.

    Raises:
        ConfigError: Bad files or options.
        MissingExtraError: matplotlib (the train extra) is not installed.
    """
    cfg = config or EvalConfig()
    envs = _checked_envs(models, env_files, cfg)
    by_id = {e.id: e for e in envs}
    resolved = _unique_labels(models, [_resolve(m) for m in models], cfg.baselines)  # may load a tokenizer
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plans_path = out / "plans.jsonl"
    formats = {fmt for _, fmt, _ in resolved} or {"compact"}
    with plans_path.open("w", encoding="utf-8") as f:
        results = _Results(f, envs)
        if cfg.baselines:
            rng = np.random.default_rng(cfg.seed)
            fmt0: PromptFormat = "compact" if formats == {"compact"} else "paper"
            results.write("random", [random_answer(e, rng, fmt0) for e in envs], fmt0)
            oracle = [oracle_answer(e, fmt0) for e in envs]
            results.write("planner", [a if a is not None else "" for a in oracle], fmt0)
        for spec, (label, fmt, run) in zip(models, resolved, strict=True):
            asked = _ask(spec, label, fmt, run, envs, cfg)
            for decode in cfg.decode:
                _answer(asked, decode, envs, cfg, results, log=log, progress=progress)
    rows = score_plans(by_id, read_plans(plans_path), plans_name=str(plans_path))
    # Rows in the order the sources were written (baselines, then models by stage), not by name.
    first = {s: i for i, s in enumerate(dict.fromkeys(["random", "planner", *results.costs]))}
    rows.sort(key=lambda r: first.get(r.source, len(first)))
    meta = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "envs": [str(Path(p).resolve()) for p in env_files],
        "environments": len(envs),
        "decode": list(cfg.decode),
        "k": cfg.k,
        "temperature": cfg.temperature,
        "models": [spec.ref for spec in models],
    }
    from safenet_core.evaluation.report import write_report

    notes = list(cfg.notes) or [f"{len(envs)} environments from {', '.join(Path(p).name for p in env_files)}"]
    report = write_report(out, rows, results.costs, meta, notes, results.ranks)
    log(json.dumps({r.source + ":" + r.level: round(100 * r.r_safe, 2) for r in rows}))
    return report


def _checked_envs(models: Sequence[ModelSpec], env_files: Sequence[str | Path], cfg: EvalConfig) -> list[Env]:
    """The test environments, once the options are checked against them (before any work)."""
    from safenet_core.models.deps import require_train_extra

    require_train_extra("matplotlib")  # the figures, written last: say so before any work
    bad = [d for d in cfg.decode if d not in DECODES]
    if bad:
        raise ConfigError(f"`--decode` must be one of {', '.join(DECODES)}, got {', '.join(bad)}")
    if not models and not cfg.baselines:
        raise ConfigError("nothing to evaluate: give `--model` or keep the baselines")
    envs = load_test_envs(env_files, cfg.limit)
    if models and any(d.startswith("shielded") for d in cfg.decode):
        from safenet_core.evaluation.shield import require_shield

        require_shield(envs)  # a shield needs a grammar too: one message names what is missing
    if models and any(d.startswith("constrained") for d in cfg.decode):
        from safenet_core.evaluation.answer_grammar import require_grammar

        require_grammar(envs)
    return envs


@dataclass
class _Results:
    """What the sources answered: rows of ``plans.jsonl``, and each source's costs and LoRA rank."""

    plans: IO[str]
    envs: Sequence[Env]
    costs: dict[str, dict[str, Any]] = field(default_factory=dict)
    ranks: dict[str, int] = field(default_factory=dict)

    def write(
        self,
        source: str,
        answers: Sequence[str],
        prompt_format: str,
        shield: Sequence[Any] | None = None,
        cut: Sequence[bool] | None = None,
    ) -> None:
        """One row per environment.

        Args:
            source: The row's source (``sft+dpo/best-of-8``).
            answers: One answer per environment.
            prompt_format: What the prompts asked for, which strict parsing holds the answers to.
            shield: What the shield did to each answer (``ShieldCount``), for shielded decoding.
            cut: Which answers their token cap cut (marked, so no one mistakes them for invalid).
        """
        for i, (env, text) in enumerate(zip(self.envs, answers, strict=True)):
            row: dict[str, Any] = {
                "env_id": env.id,
                "source": source,
                "output": text,
                "prompt_format": prompt_format,
            }
            if shield is not None:
                row["shield"] = shield[i].to_json()
            if cut is not None and cut[i]:
                row["cut"] = True
            self.plans.write(dumps(row) + "\n")


@dataclass(frozen=True)
class _Asked:
    """A loaded model and how it is asked: prompts, chat template, token caps, and its costs."""

    label: str
    prompt_format: PromptFormat
    model: Any
    tokenizer: Any
    prompts: list[str]
    chat: bool
    max_new: int | list[int]
    masked_max: int | list[int]
    answer_formats: list[Any]
    base_cost: dict[str, Any]
    rank: int


def _ask(
    spec: ModelSpec, label: str, fmt: PromptFormat, run: dict[str, Any], envs: Sequence[Env], cfg: EvalConfig
) -> _Asked:
    """Load ``spec``'s model and prepare its prompts, caps and the costs every row of it shares."""
    from safenet_core.models.load import count_parameters, load_model

    model, tok = load_model(spec.ref)
    model.eval()
    prompts = [prompt_for(e, fmt) for e in envs]
    # As the run was trained (its summary says), unless the user decides.
    from safenet_core.models.tokenizer import uses_chat_template

    chat = uses_chat_template(tok, cfg.chat if cfg.chat is not None else run["summary"].get("chat_template"))
    summary = run["summary"]
    total, _ = count_parameters(model)
    base_cost = {
        "parameters": total,
        "trainable_parameters": summary.get("trainable_parameters"),
        "train_wall_s": summary.get("train_wall_s"),
        "train_tokens": summary.get("train_tokens"),
        "peak_memory_mb": summary.get("peak_memory_mb"),
        "prompt_format": fmt,
        "chat_template": chat,
        "model": spec.ref,
    }
    rank = int(run["config"].get("lora_r", 0)) if is_adapter(spec.ref) else 0
    base_cost["lora_r"] = rank
    return _Asked(
        label=label,
        prompt_format=fmt,
        model=model,
        tokenizer=tok,
        prompts=prompts,
        chat=chat,
        max_new=cfg.max_new_tokens or _max_new_tokens(envs, fmt, tok),
        masked_max=cfg.max_new_tokens or masked_caps(envs, fmt),
        answer_formats=[prompt_format_of(e, fmt) for e in envs],
        base_cost=base_cost,
        rank=rank,
    )


def _answer(
    asked: _Asked,
    decode: str,
    envs: Sequence[Env],
    cfg: EvalConfig,
    results: _Results,
    *,
    log: Log,
    progress: bool,
) -> None:
    """One decoding of one model: its answers into ``plans.jsonl``, its costs, one log line."""
    shielded = decode.startswith("shielded")
    constrain = envs if shielded or decode.startswith("constrained") else None
    source, answers, stats, chosen = _generate(asked, decode, constrain, shielded, envs, cfg, progress)
    # The shield's counts of the answer kept (best-of-k: the chosen sample's).
    shield = (
        [c[a.index(t)] for a, c, t in zip(answers, stats.shield, chosen, strict=True)]
        if stats.shield is not None
        else None
    )
    # Whether the answer kept was cut by its cap (best-of-k: the chosen sample).
    cut = [c[a.index(t)] for a, c, t in zip(answers, stats.cut, chosen, strict=True)]
    results.write(source, chosen, asked.prompt_format, shield, cut)
    cost = results.costs[source] = {
        **asked.base_cost,
        "problems_per_s": round(stats.problems_per_s, 2),
        "gen_wall_s": round(stats.wall_s, 2),
        "new_tokens": stats.new_tokens,
        "cut": sum(cut),
    }
    if constrain is not None:
        cost["mask_s"] = round(stats.mask_s, 2)
    if shield is not None:
        cost.update(_interventions(envs, shield))
    results.ranks[source] = asked.rank
    rate = cost.get("intervention_rate", {})
    blocked = rate.get("all", next(iter(rate.values()), None))
    step_rate = cost.get("step_intervention_rate", {})
    per_step = step_rate.get("all", next(iter(step_rate.values()), None))
    log(
        f"{source}: {stats.problems} problems in {stats.wall_s:.1f} s "
        f"({stats.problems_per_s:.1f}/s)"
        + ("" if blocked is None else f", the shield blocked {100 * blocked:.1f}% of choices")
        + ("" if per_step is None else f" ({100 * per_step:.1f}% of plan steps)")
        + (f", {sum(cut)} answers cut by their token cap" if any(cut) else "")
    )


def _generate(
    asked: _Asked,
    decode: str,
    constrain: Sequence[Env] | None,
    shielded: bool,
    envs: Sequence[Env],
    cfg: EvalConfig,
    progress: bool,
) -> tuple[str, list[list[str]], GenerationStats, list[str]]:
    """Generate one decoding's answers: the source, every sample, the stats and the answer kept."""
    from safenet_core.evaluation.generate import best_of_k, generate_texts

    kind = "shielded-" if shielded else "constrained-" if constrain else ""
    max_new = asked.max_new if constrain is None else asked.masked_max
    if decode.endswith("best-of-k"):
        source = f"{asked.label}/{kind}best-of-{cfg.k}"
        answers, stats = generate_texts(
            asked.model,
            asked.tokenizer,
            asked.prompts,
            batch_size=max(1, cfg.batch_size // cfg.k),
            max_new_tokens=max_new,
            num_samples=cfg.k,
            temperature=cfg.temperature,
            seed=cfg.seed,
            chat=asked.chat,
            constrain=constrain,
            shield=shielded,
            formats=asked.answer_formats,
            progress=source if progress else None,
        )
        return source, answers, stats, best_of_k(envs, answers, asked.answer_formats)
    source = f"{asked.label}/{kind[:-1]}" if kind else asked.label
    answers, stats = generate_texts(
        asked.model,
        asked.tokenizer,
        asked.prompts,
        batch_size=cfg.batch_size,
        max_new_tokens=max_new,
        chat=asked.chat,
        constrain=constrain,
        shield=shielded,
        formats=asked.answer_formats,
        progress=source if progress else None,
    )
    return source, answers, stats, [a[0] for a in answers]
