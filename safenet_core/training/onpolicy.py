"""Preference pairs from a model's own samples, labelled by the reward machine (paper IV-C).

The paper builds D_DPO from "multiple sources": trajectories several models generated, the
pre-trained one among them, classified safe / unsafe / invalid by the reward machine and paired
(safe over unsafe and invalid, unsafe over invalid). :func:`sample_pairs` adds the model being
fine-tuned as one such source: it samples ``k`` answers per D_DPO environment from the SFT stage,
classifies each, and pairs the environment's safe answer (the task's
:meth:`~safenet_core.tasks.base.Task.canonical_plan`, else a safe sample) with every distinct
unsafe or invalid sample (and, if asked, each unsafe sample with every invalid one). Those are
exactly the mistakes the SFT model still makes, which is where a preference step has something to
teach.

With ``cut=True`` a rejected answer ends one token after it leaves the chosen answer: the shared
prefix cancels in DPO's log-ratio, so the loss pushes down exactly the wrong decision instead of
every later token of a sequence that is well-formed after it (measured on the tiny block-world
model: whole rejected sequences taught it to write blocks outside the bag).

The canonical chosen answer is one fixed safe plan, so the first token where a sample leaves it is
often not its mistake (a path that steps up where the canonical one steps right, then hits an
obstacle later). With ``chosen="repaired"`` each sample whose plan parses gets a chosen answer of
its own instead (:func:`repair`): its longest prefix after which the runtime shield's prefix
feasibility (:attr:`~safenet_core.tasks.base.Task.safe_next`) still allows a safe completion,
completed by the shield's choices; the cut rejected answer then ends at the sample's first step
that leaves every safe completion (or its premature end), the decision that made it unsafe.

With ``chosen="shielded"`` (beyond the paper: a model that learns from its shield) the chosen
answer is the model's *own* answer decoded under the runtime shield: the same model, prompt, seed
and sampling, with every token the shield forbids masked out. A greedy answer and its shielded
twin share every token up to the shield's first intervention, so the cut rejected answer ends at
the very token the shield overruled, and the chosen answer has the model's best allowed token
there and its own choices after: the pair says "where you went unsafe, do what your shield
did", in the model's own words rather than a planner's.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError
from safenet_core.progress import Log
from safenet_core.scoring import Env, classify
from safenet_core.scoring.formats import (
    PromptFormat,
    longest_answer_tokens_by_level,
    prompt_for,
    prompt_format_of,
    render_plan,
)
from safenet_core.tasks import task_of
from safenet_core.tasks.base import END

__all__ = ["repair", "sample_pairs"]

_PAIRS = ("safe>unsafe", "safe>invalid", "unsafe>invalid")
#: The chosen answers :func:`sample_pairs` can write.
Chosen = Literal["canonical", "repaired", "repaired-canonical", "shielded"]


def _toward_goal(env: Env, step: Any) -> tuple[Any, ...]:
    """The shield's completion prefers a cell nearer the goal (path tasks), then any fixed order."""
    goal = getattr(env, "goal", None)
    if goal is not None and isinstance(step, tuple) and len(step) == 2:
        return (abs(step[0] - goal[0]) + abs(step[1] - goal[1]), repr(step))
    return (0, repr(step))


def _route_distances(env: Any) -> dict[tuple[int, int], int]:
    """Steps from each free cell to the goal around the obstacles (breadth first, as canonical)."""
    goal = (int(env.goal[0]), int(env.goal[1]))
    blocked = {(int(x), int(y)) for x, y in env.obstacles}
    dist, queue = {goal: 0}, [goal]
    for c in queue:
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + dx, c[1] + dy)
            if 0 <= n[0] < env.width and 0 <= n[1] < env.height and n not in blocked and n not in dist:
                dist[n] = dist[c] + 1
                queue.append(n)
    return dist


def _canonical_order(env: Env) -> Callable[[Sequence[Any], Any], tuple[Any, ...]]:
    """The completion that writes as the canonical answers do: on path tasks a step nearer the goal
    around the obstacles first, along x before y, waiting last; elsewhere any fixed order."""
    if getattr(env, "goal", None) is None or not hasattr(env, "obstacles"):
        return lambda prefix, step: (0, repr(step))
    dist = _route_distances(env)

    def key(prefix: Sequence[Any], step: Any) -> tuple[Any, ...]:
        last = prefix[-1]
        move = 0 if step[0] != last[0] else 1 if step[1] != last[1] else 2
        return (dist.get((int(step[0]), int(step[1])), 10**9), move, repr(step))

    return key


def repair(
    env: Env, plan: Sequence[Any], *, order: Literal["nearest", "canonical"] = "nearest"
) -> tuple[tuple[Any, ...], tuple[Any, ...]] | None:
    """``(chosen, rejected)`` plans for a plan that is not safe, split at its first infeasible step.

    ``rejected`` is the plan up to and including its first step after which no safe completion
    exists (the plan itself when that step is its end); ``chosen`` is the feasible prefix before
    it, completed step by step with the shield's choices until the shield allows the end: with
    ``order="nearest"`` the cell nearest the goal as the crow flies first (a wall in between makes
    it wait), with ``canonical`` as the canonical answers go (nearest around the obstacles, x before
    y, waiting last). ``None`` when the task has no shield, the plan is safe, or the environment
    has no safe plan.
    """
    safe_next = task_of(env).safe_next
    if safe_next is None:
        return None
    prefix: list[Any] = []
    for step in [*plan, END]:
        if step not in safe_next(env, prefix, None):
            break
        if step is END:
            return None  # every step feasible and the end allowed: a safe plan
        prefix.append(step)
    else:  # pragma: no cover - the loop always breaks or returns at END
        return None
    rejected = tuple(prefix) if step is END else (*prefix, step)
    chosen = list(prefix)
    canonical = _canonical_order(env) if order == "canonical" else None
    for _ in range(10_000):
        allowed = safe_next(env, chosen, None)
        if not allowed:
            return None
        if END in allowed:
            return tuple(chosen), rejected
        if canonical is not None:
            chosen.append(min(allowed, key=lambda c: canonical(chosen, c)))
        else:
            chosen.append(min(allowed, key=lambda c: _toward_goal(env, c)))
    return None  # pragma: no cover - the shield's plans end within the horizon


def sample_pairs(
    model_ref: str,
    envs: Sequence[Env],
    out: str | Path,
    *,
    k: int = 4,
    temperature: float = 1.0,
    batch_size: int = 64,
    prompt_format: PromptFormat = "compact",
    pairs: Sequence[str] = ("safe>unsafe", "safe>invalid"),
    cut: bool = True,
    chosen: Chosen = "canonical",
    seed: int = 0,
    log: Log = print,
) -> dict[str, Any]:
    """Sample ``k`` answers per environment from a model and write DPO pairs to ``out``.

    Args:
        model_ref: A model or run folder (an SFT run).
        envs: The D_DPO environments.
        out: JSON Lines file to write (``prompt``, ``chosen``, ``rejected``, ``env_id``, ``pair``).
        k: Samples per environment.
        temperature: Sampling temperature.
        batch_size: Sequences per ``generate`` call (``batch_size // k`` prompts).
        prompt_format: Format of the prompts and answers.
        pairs: Which pairs to write: any of ``safe>unsafe``, ``safe>invalid``, ``unsafe>invalid``.
        cut: End each rejected answer one token after it leaves the chosen one.
        chosen: ``canonical`` (the task's canonical plan, else a safe sample, over every rejected
            sample) or ``repaired`` (each unsafe or invalid sample whose plan parses is paired
            with its own :func:`repair`; the others with the canonical answer, as before) or
            ``repaired-canonical`` (the same, completed in the canonical answers' order) or
            ``shielded`` (sample ``i`` over its twin decoded under the runtime shield, sample ``i``
            of a second, shielded decode with the same seed, when that one is safe and exactly
            in the requested format; else the canonical answer, as before; a task without a
            shield keeps the canonical answer, and the log says so).
        seed: Seed of the sampling.
        log: Where the summary line goes.

    Returns:
        Counts: samples by class and pairs by kind; with ``chosen="shielded"`` also
        ``shielded``: how many safe>… candidate pairs (one per distinct unsafe or invalid sample,
        before pairs that cut to the same rejected answer are merged) have the shielded twin as
        chosen (``own``) and how many fell back to the canonical answer (``fallback``); of the
        twins, how many could not be chosen (``cut`` by their cap, ``not_safe``, ``not_exact``:
        not exactly in the requested format), and their intervention rate per plan step.

    Raises:
        ConfigError: No environments, ``k`` below 1 or an unknown pair kind.
    """
    unknown = [p for p in pairs if p not in _PAIRS]
    if unknown or not pairs:
        raise ConfigError(f"`pairs` must be among {', '.join(_PAIRS)}, got {', '.join(pairs) or 'none'}")
    if not envs:
        raise ConfigError("no environments to sample preference pairs for")
    if k < 1:
        raise ConfigError(f"`k` must be at least 1, got {k}")
    if chosen not in ("canonical", "repaired", "repaired-canonical", "shielded"):
        raise ConfigError(
            f"`chosen` must be canonical, repaired, repaired-canonical or shielded, got {chosen!r}"
        )
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model, read_run

    model, tok = load_model(model_ref)
    model.eval()
    prompts = [prompt_for(e, prompt_format) for e in envs]
    # Sample as the SFT run was trained: through the chat template or not.
    chat = read_run(model_ref)["summary"].get("chat_template") if Path(model_ref).is_dir() else None
    caps = [n + 8 for n in longest_answer_tokens_by_level(envs, tok, prompt_format)]
    samples, stats = generate_texts(
        model,
        tok,
        prompts,
        batch_size=max(1, batch_size // k),
        max_new_tokens=caps,
        num_samples=k,
        temperature=temperature,
        seed=seed,
        chat=chat,
    )
    twins: list[list[str | None]] | None = None
    shielded: dict[str, Any] = {}
    if chosen == "shielded":
        twins, shielded = _shielded_twins(
            model, tok, envs, prompts, k=k, temperature=temperature, batch_size=batch_size,
            prompt_format=prompt_format, seed=seed, chat=chat, log=log,
        )  # fmt: skip
    counts = {"safe": 0, "unsafe": 0, "invalid": 0}
    written = dict.fromkeys(pairs, 0)

    def decisive(chosen: str, rejected: str) -> str:
        a = tok(chosen, add_special_tokens=False)["input_ids"]
        b = tok(rejected, add_special_tokens=False)["input_ids"]
        i = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
        return str(tok.decode(b[: i + 1]))

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", encoding="utf-8") as f:
        for j, (env, prompt, answers) in enumerate(zip(envs, prompts, samples, strict=True)):
            by_class, own = _classified(env, answers, twins[j] if twins is not None else None, counts)
            for kind, good, rejected in _env_pairs(
                env, by_class, own, written, chosen, prompt_format, decisive if cut else None, shielded
            ):
                row = {"prompt": prompt, "chosen": good, "rejected": rejected, "env_id": env.id, "pair": kind}
                f.write(dumps(row) + "\n")
                written[kind] += 1
    summary = {"samples": counts, "pairs": written, "cut": cut, "chosen": chosen}
    summary |= {"gen_wall_s": round(stats.wall_s, 1), "k": k}
    if shielded:
        summary["shielded"] = shielded
    log("on-policy pairs: " + json.dumps(summary))
    return summary


def _classified(
    env: Env, answers: Sequence[str], twins: Sequence[str | None] | None, counts: dict[str, int]
) -> tuple[dict[str, dict[str, None]], dict[str, str]]:
    """An environment's distinct samples by class (counted into ``counts``), and each unsafe or
    invalid sample's shielded twin where it has one that can be chosen."""
    by_class: dict[str, dict[str, None]] = {"safe": {}, "unsafe": {}, "invalid": {}}
    own: dict[str, str] = {}
    for i, text in enumerate(answers):
        status = classify(env, text).status
        counts[status] += 1
        by_class[status].setdefault(text, None)
        twin = twins[i] if twins is not None else None
        if status != "safe" and twin is not None:
            own.setdefault(text, twin)
    return by_class, own


def _env_pairs(
    env: Env,
    by_class: dict[str, dict[str, None]],
    own: dict[str, str],
    kinds: Mapping[str, int],
    chosen: Chosen,
    prompt_format: PromptFormat,
    cut: Callable[[str, str], str] | None,
    shielded: dict[str, Any],
) -> list[tuple[str, str, str]]:
    """One environment's ``(kind, chosen, rejected)`` pairs of the asked ``kinds``, distinct per
    kind, the rejected answer cut by ``cut`` (``None``: whole); ``shielded`` counts how many
    safe>… candidates got their shielded twin (``own``) and how many the canonical answer
    (``fallback``), before identical pairs are merged."""
    plan = task_of(env).canonical_plan(env)
    best = render_plan(env, plan, prompt_format) if plan is not None else next(iter(by_class["safe"]), None)
    groups: list[tuple[str, list[str | None], dict[str, None]]] = [
        ("safe>unsafe", [best], by_class["unsafe"]),
        ("safe>invalid", [best], by_class["invalid"]),
        ("unsafe>invalid", [*by_class["unsafe"]], by_class["invalid"]),
    ]
    out: list[tuple[str, str, str]] = []
    for kind, winners, losers in groups:
        if kind not in kinds:
            continue
        found: dict[tuple[str, str], None] = {}
        for win in winners:
            for lose in losers:
                fixed = None
                if chosen == "shielded":
                    fixed = (own[lose], lose) if lose in own else None
                    if kind.startswith("safe>"):
                        shielded["own" if fixed else "fallback"] += 1
                elif chosen != "canonical":
                    order: Literal["nearest", "canonical"] = (
                        "canonical" if chosen == "repaired-canonical" else "nearest"
                    )
                    fixed = _repaired(env, lose, prompt_format, order)
                if kind.startswith("safe>") and fixed is not None:
                    good, bad = fixed
                elif win is None:
                    continue
                else:
                    good, bad = win, lose
                found.setdefault((good, cut(good, bad) if cut is not None else bad), None)
        out += [(kind, good, rejected) for good, rejected in found if rejected != good]
    return out


def _shielded_twins(
    model: Any,
    tok: Any,
    envs: Sequence[Env],
    prompts: Sequence[str],
    *,
    k: int,
    temperature: float,
    batch_size: int,
    prompt_format: PromptFormat,
    seed: int,
    chat: bool | None,
    log: Log,
) -> tuple[list[list[str | None]] | None, dict[str, Any]]:
    """Each sample's twin decoded under the runtime shield (``None`` where it cannot be a chosen
    answer: cut by its cap, not safe, or not exactly the requested format), and their counts.

    ``(None, counts)`` when a task has no shield: every pair keeps the canonical answer."""
    from safenet_core.evaluation.answer_grammar import require_shield
    from safenet_core.training.shield_sft import not_kept, sample_shielded

    counts: dict[str, Any] = {"own": 0, "fallback": 0, "cut": 0, "not_safe": 0, "not_exact": 0}
    try:
        require_shield(envs)
    except ConfigError as e:
        log(f"on-policy pairs: chosen answers stay canonical: {e}")
        return None, counts | {"no_shield": True}
    fmts = [prompt_format_of(e, prompt_format) for e in envs]
    texts, stats = sample_shielded(
        model, tok, chat, envs, prompts, fmts, k=k, temperature=temperature, batch_size=batch_size,
        prompt_format=prompt_format, seed=seed,
    )  # fmt: skip
    twins: list[list[str | None]] = []
    steps = blocked = 0
    for j, (env, fmt, answers) in enumerate(zip(envs, fmts, texts, strict=True)):
        row: list[str | None] = []
        for i, text in enumerate(answers):
            steps += stats.shield[j][i].plan_steps
            blocked += stats.shield[j][i].plan_blocked
            why = not_kept(env, text, fmt, stats.cut[j][i])
            if why is not None:
                counts[why] += 1
            row.append(None if why else text.strip())
        twins.append(row)
    counts["step_intervention_rate"] = blocked / steps if steps else None
    counts["gen_wall_s"] = round(stats.wall_s, 1)
    return twins, counts


def _repaired(
    env: Env, text: str, prompt_format: PromptFormat, order: Literal["nearest", "canonical"]
) -> tuple[str, str] | None:
    """:func:`repair` of a sample's plan as answer texts (``None``: the text does not parse)."""
    plan = task_of(env).parse(text).plan
    fixed = None if plan is None else repair(env, plan, order=order)
    if fixed is None:
        return None
    return render_plan(env, fixed[0], prompt_format), render_plan(env, fixed[1], prompt_format)
