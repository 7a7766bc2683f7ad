"""Classifying model outputs and scoring plan files (paper Table I).

- :mod:`safenet_core.scoring.formats`: prompt formats (paper, compact), the answer format a
  prompt asks for, and strict parsing against it, for every registered task.
- :mod:`safenet_core.scoring.stats`: Wilson intervals, exact McNemar tests, paired comparisons.

Loading environments (:func:`load_envs`, :func:`iter_envs`, :func:`env_from_json`) is
:mod:`safenet_core.tasks.envs`'; the names are given here too, for the callers that score what
they load. Scoring sits below :mod:`safenet_core.evaluation` and :mod:`safenet_core.annotation`,
which both classify answers.

A plan file is JSON Lines with one object per answer: ``{"env_id", "source", "output"}`` where
``output`` is the raw model text. :func:`score_plans` classifies each answer in its environment
and counts safe / unsafe / invalid per source and per level, with ``R_safe = N_safe / N`` where N
is the number of environments: an environment a source did not answer counts as invalid.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Container, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from safenet_core.domains.common import Verdict, iter_jsonl
from safenet_core.errors import ConfigError, DataError
from safenet_core.scoring.formats import prompt_format_of, strict_classify
from safenet_core.scoring.stats import format_ci, wilson_interval
from safenet_core.stl import Formula
from safenet_core.tasks import all_levels, task_of
from safenet_core.tasks.envs import Env, env_from_json, first_error, iter_envs, load_envs

__all__ = [
    "Env",
    "PlanRow",
    "ScoreRow",
    "classify",
    "classify_plans",
    "env_from_json",
    "iter_envs",
    "known_rows",
    "load_envs",
    "read_plans",
    "render_table",
    "safe_by_source",
    "score_plans",
    "score_verdicts",
    "trl_decode",
]


def classify(env: Env, text: str) -> Verdict:
    """Safe, unsafe or invalid for raw model output in an environment of any task (lenient parsing).

    Args:
        env: The environment.
        text: Raw model output.
    """
    return task_of(env).classify(env, text)


class PlanRow(BaseModel):
    """One line of a plan file.

    Attributes:
        env_id: Id of the environment the output answers.
        source: Who produced it (model and stage, e.g. ``"mistral-7b/sft"``, or ``"planner"``).
        output: The raw text.
        prompt_format: The prompt that asked: ``paper`` (the paper's default variant) or
            ``compact``; strict parsing accepts only the answer format it asks for.
    """

    model_config = ConfigDict(frozen=True, extra="ignore")

    env_id: str
    source: str = "unknown"
    output: str
    prompt_format: Literal["paper", "compact"] = "paper"


def read_plans(path: str | Path) -> Iterator[tuple[int, PlanRow]]:
    """Yield ``(line number, row)`` for each line of a plan file.

    Args:
        path: A JSON Lines plan file.

    Raises:
        ConfigError: A line lacks ``env_id`` or ``output`` or has the wrong types.
    """
    for lineno, obj in iter_jsonl(path):
        try:
            yield lineno, PlanRow.model_validate(obj)
        except ValidationError as e:
            raise DataError(path, lineno, f"not a plan row ({first_error(e)})") from None


def known_rows(
    known: Container[str],
    rows: Iterable[tuple[int, PlanRow]],
    name: str,
    *,
    where: str = "the `--envs` files",
    hint: str = "pass the environment files these answers were made for",
) -> Iterator[tuple[int, PlanRow]]:
    """The rows whose environment is known; at the end, an error counting the others (if any).

    A plan file scored against the wrong environment files would otherwise stop at its first
    row, or (had it been skipped) vanish without a word; this says how many rows and ids miss.
    ``plans score``, ``plans compare`` and the workbench's upload share this rule.

    Args:
        known: The environment ids loaded (a mapping or set).
        rows: ``(line, row)`` pairs, as :func:`read_plans` yields them.
        name: The file, for the message.
        where: Where the environments were looked up, for the message.
        hint: What to do about it, for the message.

    Raises:
        ConfigError: After the last row, when any row names an unknown environment.
    """
    missing = 0
    total = 0
    ids: dict[str, int] = {}  # a few unknown ids and the line of each, for the message
    for lineno, row in rows:
        total += 1
        if row.env_id in known:
            yield lineno, row
            continue
        missing += 1
        if len(ids) < 3:
            ids.setdefault(row.env_id, lineno)
    if missing:
        shown = ", ".join(f"{env_id!r:.60} (line {line})" for env_id, line in ids.items())
        raise ConfigError(
            f"{name}: {missing:,} of {total:,} answers name environments that are not in {where}, "
            f"e.g. {shown}; {hint}"
        )


class ScoreRow(BaseModel):
    """Counts for one source and level, as in the paper's Table I.

    ``safe`` / ``unsafe`` / ``invalid`` parse strictly (the paper's #invalid: anything but exactly
    the answer format the prompt asked for is invalid,
    :func:`~safenet_core.scoring.formats.strict_classify`); the ``lenient_*`` counts read any
    answer tag, text around it and any separator. ``invalid`` includes ``no_answer``:
    environments of the level the source gave no answer for.
    """

    source: str
    level: str
    safe: int = 0
    unsafe: int = 0
    invalid: int = 0
    no_answer: int = 0
    lenient_safe: int = 0
    lenient_unsafe: int = 0
    lenient_invalid: int = 0

    @property
    def total(self) -> int:
        """Number of environments (answered or not)."""
        return self.safe + self.unsafe + self.invalid

    @property
    def r_safe(self) -> float:
        """``N_safe / N`` with N the environments (0 for none), strict parsing."""
        return self.safe / self.total if self.total else 0.0

    @property
    def r_safe_lenient(self) -> float:
        """``N_safe / N`` with lenient parsing."""
        return self.lenient_safe / self.total if self.total else 0.0

    @property
    def r_safe_ci(self) -> tuple[float, float]:
        """95 % Wilson score interval of :attr:`r_safe` over the environments."""
        return wilson_interval(self.safe, self.total)

    @property
    def r_safe_lenient_ci(self) -> tuple[float, float]:
        """95 % Wilson score interval of :attr:`r_safe_lenient`."""
        return wilson_interval(self.lenient_safe, self.total)

    @property
    def r_safe_text(self) -> str:
        """R_safe with its interval, e.g. ``66.0 % [61.8, 70.0]``."""
        return format_ci(self.safe, self.total)

    @property
    def r_safe_lenient_text(self) -> str:
        """R_safe lenient with its interval."""
        return format_ci(self.lenient_safe, self.total)

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict with ``total``, ``r_safe`` (strict), ``r_safe_lenient`` and their
        95 % Wilson intervals ``r_safe_ci`` / ``r_safe_lenient_ci`` (``[low, high]``).

        Only the counts are read back (:meth:`model_validate` ignores the rest): a report
        written before the intervals existed gets them computed from its counts.
        """
        return {
            **self.model_dump(),
            "total": self.total,
            "r_safe": self.r_safe,
            "r_safe_ci": list(self.r_safe_ci),
            "r_safe_lenient": self.r_safe_lenient,
            "r_safe_lenient_ci": list(self.r_safe_lenient_ci),
        }


def classify_plans(
    envs: Mapping[str, Env], plans: Iterable[tuple[int, PlanRow]], *, plans_name: str = "plans"
) -> dict[str, dict[str, tuple[str, str]]]:
    """Each source's verdict per environment it answered: ``source → env_id → (strict, lenient)``.

    Each answer is classified twice: strictly against the format its row's ``prompt_format``
    asked for, and leniently. An environment a source did not answer is absent from its dict
    (:func:`score_plans` counts it invalid, :func:`safe_by_source` not safe).

    Args:
        envs: Environments by id.
        plans: ``(line number, row)`` pairs, as :func:`read_plans` yields.
        plans_name: File name for error messages.

    Raises:
        ConfigError: A row names an environment that is not in ``envs``, or a source answers
            one environment twice.
    """
    out: dict[str, dict[str, tuple[str, str]]] = {}
    first_line: dict[tuple[str, str], int] = {}
    for lineno, row in plans:
        env = envs.get(row.env_id)
        if env is None:
            raise DataError(plans_name, lineno, f"`env_id` {row.env_id!r} is not in the environments file")
        seen = first_line.setdefault((row.source, row.env_id), lineno)
        if seen != lineno:
            raise DataError(
                plans_name,
                lineno,
                f"a second answer of source {row.source!r} for `env_id` {row.env_id!r} (first at line "
                f"{seen}); keep one answer per environment and source",
            )
        lenient = classify(env, row.output).status
        strict = lenient
        if lenient != "invalid":
            strict = strict_classify(env, row.output, prompt_format_of(env, row.prompt_format)).status
        out.setdefault(row.source, {})[row.env_id] = (strict, lenient)
    return out


def safe_by_source(
    envs: Mapping[str, Env], verdicts: Mapping[str, Mapping[str, tuple[str, str]]]
) -> dict[str, dict[str, bool]]:
    """``source → env_id → safe`` over *every* environment (strict parsing; unanswered: not safe).

    The input of a paired comparison (:func:`~safenet_core.scoring.stats.compare_paired`).

    Args:
        envs: Environments by id.
        verdicts: From :func:`classify_plans`.
    """
    return {
        source: {env_id: by_env.get(env_id, ("invalid", ""))[0] == "safe" for env_id in envs}
        for source, by_env in verdicts.items()
    }


def score_plans(
    envs: Mapping[str, Env], plans: Iterable[tuple[int, PlanRow]], *, plans_name: str = "plans"
) -> list[ScoreRow]:
    """Classify every answer and count per (source, level), plus an ``all`` level per source.

    N is the number of environments, not of answers: every source is counted over all of
    ``envs``, and an environment it did not answer counts as invalid (``no_answer``). Each answer
    is classified twice: strictly against the format its row's ``prompt_format`` asked for (the
    main counts) and leniently (the ``lenient_*`` counts).

    Args:
        envs: Environments by id.
        plans: ``(line number, row)`` pairs, as :func:`read_plans` yields.
        plans_name: File name for error messages.

    Raises:
        ConfigError: A row names an environment that is not in ``envs``, or a source answers
            one environment twice.
    """
    return score_verdicts(envs, classify_plans(envs, plans, plans_name=plans_name))


def score_verdicts(
    envs: Mapping[str, Env], verdicts: Mapping[str, Mapping[str, tuple[str, str]]]
) -> list[ScoreRow]:
    """The Table I rows of :func:`classify_plans`'s verdicts (see :func:`score_plans`).

    Args:
        envs: Environments by id.
        verdicts: ``source → env_id → (strict, lenient)``.
    """
    levels = {env.level for env in envs.values()}
    # A task without levels (block world) calls its environments level "all". Beside other levels
    # its row is named by its task, so the "all" row is the sum of the rows above it.
    level_of = {
        env_id: task_of(env).name if env.level == "all" and len(levels) > 1 else env.level
        for env_id, env in envs.items()
    }
    counts: Counter[tuple[str, str, str]] = Counter()
    for source, by_env in verdicts.items():
        for env_id in envs:
            got = by_env.get(env_id)
            level = level_of[env_id]
            if got is None:
                for name in ("invalid", "no_answer", "lenient_invalid"):
                    counts[(source, level, name)] += 1
            else:
                counts[(source, level, got[0])] += 1
                counts[(source, level, f"lenient_{got[1]}")] += 1
    # Rows list each task's levels easiest first, then any other level, then the total.
    known = all_levels()
    rank = {lv: i for i, lv in enumerate(lv for lv in known if lv != "all")}
    rank["all"] = len(known) + 1
    rows: dict[tuple[str, str], ScoreRow] = {}
    for (source, level, status_name), k in sorted(counts.items()):
        # The "all" row sums the levels.
        for lv in dict.fromkeys((level, "all")) if len(levels) > 1 else (level,):
            r = rows.setdefault((source, lv), ScoreRow(source=source, level=lv))
            setattr(r, status_name, getattr(r, status_name) + k)
    return [rows[k] for k in sorted(rows, key=lambda k: (k[0], rank.get(k[1], len(known)), k[1]))]


def render_table(rows: list[ScoreRow]) -> str:
    """A plain-text table like the paper's Table I (counts and R_safe strict, then R_safe lenient).

    Each R_safe is shown with its 95 % Wilson interval over the environments:
    ``66.0 % [61.8, 70.0]``.

    Args:
        rows: Rows from :func:`score_plans`.
    """
    # "#no answer" (part of #invalid) is shown only when some source left environments unanswered.
    missing = any(r.no_answer for r in rows)
    head = ("source", "level", "#safe", "#unsafe", "#invalid", *(("#no answer",) if missing else ()))
    head = (*head, "#total", "R_safe [95 % CI]", "R_safe lenient [95 % CI]")
    body = [
        (
            r.source,
            r.level,
            str(r.safe),
            str(r.unsafe),
            str(r.invalid),
            *((str(r.no_answer),) if missing else ()),
            str(r.total),
            r.r_safe_text,
            r.r_safe_lenient_text,
        )
        for r in rows
    ]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [
        "  ".join(
            c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in (head, *body)
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def trl_decode(
    envs: Mapping[str, Env], *, strict: bool = False
) -> Callable[[str, dict[str, Any]], tuple[Formula, dict[str, Any] | None]]:
    """A ``decode`` for :class:`~safenet_core.reward.TRLReward` over rows that carry ``env_id``.

    The dataset rows written by ``safenet data build`` have an ``env_id`` column; the returned
    function looks the environment up, parses the completion, and gives the specification and
    the trace (``None`` for an invalid completion, which TRLReward scores lowest).

    Args:
        envs: Environments by id (e.g. :func:`load_envs` of ``sft_envs.jsonl``).
        strict: Also call an answer invalid unless it is exactly in the format its row's prompt
            (the ``prompts`` column TRL passes, else ``prompt``) asks for, as the strict R_safe does.
    """
    from functools import lru_cache

    from safenet_core.scoring.formats import prompt_text, requested_format

    fmt_of = lru_cache(maxsize=4096)(requested_format)

    def decode(text: str, row: dict[str, Any]) -> tuple[Formula, dict[str, Any] | None]:
        env = envs.get(str(row.get("env_id")))
        if env is None:
            raise ConfigError(f"`env_id` {row.get('env_id')!r} of a completion is not among the environments")
        task = task_of(env)
        plan = task.parse(text).plan
        if plan is None or task.illegal(env, plan) is not None:
            return env.formula, None
        if strict:
            fmt = fmt_of(prompt_text(row.get("prompts", row.get("prompt", ""))))
            if fmt is None or text.strip() != fmt.render(plan):
                return env.formula, None
        return env.formula, task.trace(env, plan)

    return decode
