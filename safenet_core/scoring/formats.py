"""Prompt formats, the answer format a prompt asks for, and strict parsing against it (paper V-B).

A *prompt format* is how an environment is put to a model: ``paper`` (the paper's prompt, in the
default variant or, in the datasets, one of the augmentation variants) or ``compact`` (the short
prompt of :mod:`safenet_core.training.compact` for small local models). :func:`prompt_for` writes
a prompt and :func:`render_plan` a plan as the answer it asks for, for any registered task.

Each task's parser (:meth:`~safenet_core.tasks.base.Task.parse`) is *lenient*: any answer tag,
text around it, any separator. The paper counts an answer as invalid when it does not follow the
format its prompt asked for, so R_safe is reported both ways. An :class:`AnswerFormat` is what one
prompt asks for (read back from the prompt text by :func:`requested_format`, or the format of
evaluation prompts by :func:`prompt_format_of`); :func:`strict_classify` accepts an answer only
when it is, after trimming whitespace, exactly what :meth:`AnswerFormat.render` writes for the plan
it names — the requested tag, brackets and separator, and nothing else.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.tasks import get_task, task_of, tasks

__all__ = [
    "PROMPT_FORMATS",
    "AnswerFormat",
    "PromptFormat",
    "format_conflicts",
    "longest_answer_tokens",
    "longest_answer_tokens_by_level",
    "prompt_for",
    "prompt_format_of",
    "prompt_text",
    "render_plan",
    "requested_format",
    "strict_classify",
]

PromptFormat = Literal["paper", "compact"]
PROMPT_FORMATS: tuple[PromptFormat, ...] = ("paper", "compact")


@dataclass(frozen=True)
class AnswerFormat:
    """What one prompt asks the answer to look like.

    Attributes:
        task: The name of the task (:func:`~safenet_core.tasks.get_task`).
        style: ``paper`` (the paper's prompts, in one of their variants) or ``compact``.
        variant: The task's prompt variant whose answer format a paper prompt asks for
            (:meth:`~safenet_core.tasks.base.Task.requested_variant`); ``None`` is the paper's own
            wording. Compact prompts have one answer format and no variant.
    """

    task: str
    style: PromptFormat
    variant: Any = None

    def render(self, plan: Any) -> str:
        """The answer for a plan of the task in exactly this format.

        Args:
            plan: A plan of the task (block labels bottom first, cells step 0 first, …).
        """
        task = get_task(self.task)
        if self.style == "compact":
            return task.compact_answer(plan)
        return task.render_answer(plan, self.variant)


def prompt_text(prompt: Any) -> str:
    """The text of a prompt: a string, or the last user turn of ``[{"role", "content"}]`` messages."""
    if isinstance(prompt, list):
        users = [m for m in prompt if isinstance(m, dict) and m.get("role") == "user"]
        return str((users or prompt)[-1].get("content", "")) if prompt else ""
    return str(prompt)


def requested_format(prompt: Any) -> AnswerFormat | None:
    """The answer format a prompt asks for (paper prompts in any variant, or compact); ``None`` if unknown.

    Each registered task is asked in turn: a compact prompt starts with its task's
    :attr:`~safenet_core.tasks.base.Task.compact_mark`; a paper prompt names its answer format,
    which the task reads back (:meth:`~safenet_core.tasks.base.Task.requested_variant`).

    Args:
        prompt: A prompt as the datasets hold it (text, or chat messages).
    """
    text = prompt_text(prompt)
    registered = tasks().values()
    for task in registered:
        if text.startswith(task.compact_mark):
            return AnswerFormat(task.name, "compact")
    for task in registered:
        variant = task.requested_variant(text)
        if variant is not None:
            return AnswerFormat(task.name, "paper", variant)
    return None


def _style(prompt_format: str) -> PromptFormat:
    if prompt_format not in PROMPT_FORMATS:
        raise ConfigError(
            f"`prompt_format` must be one of {', '.join(PROMPT_FORMATS)}, got {prompt_format!r}"
        )
    return "compact" if prompt_format == "compact" else "paper"


def prompt_format_of(env: Any, prompt_format: str) -> AnswerFormat:
    """The format evaluation prompts ask for: the paper's default variant, or compact.

    Args:
        env: The environment (its task).
        prompt_format: ``paper`` or ``compact``.

    Raises:
        ConfigError: Unknown prompt format.
    """
    return AnswerFormat(task_of(env).name, _style(prompt_format))


def prompt_for(env: Any, prompt_format: PromptFormat = "paper") -> str:
    """The prompt of an environment in a format: the paper's default variant, or compact.

    Args:
        env: The environment.
        prompt_format: ``paper`` or ``compact``.

    Raises:
        ConfigError: Unknown format.
    """
    task = task_of(env)
    return task.compact_prompt(env) if _style(prompt_format) == "compact" else task.render_prompt(env)


def render_plan(env: Any, plan: Any, prompt_format: PromptFormat = "compact") -> str:
    """A plan of the environment's task as the answer :func:`prompt_for` asks for in a format.

    Args:
        env: The environment.
        plan: A plan of its task.
        prompt_format: ``paper`` or ``compact``.
    """
    return prompt_format_of(env, prompt_format).render(plan)


def longest_answer_tokens(
    envs: Sequence[Any], tokenizer: Any, prompt_format: PromptFormat = "compact"
) -> int:
    """Tokens of the longest well-formed answer among ``envs`` (each task's longest plan).

    Args:
        envs: The environments.
        tokenizer: A Hugging Face tokenizer.
        prompt_format: The format the answers are written in.
    """

    def tokens(env: Any) -> int:
        answer = render_plan(env, task_of(env).longest_plan(env), prompt_format)
        return len(tokenizer(answer, add_special_tokens=False)["input_ids"])

    return max(tokens(e) for e in envs)


def longest_answer_tokens_by_level(
    envs: Sequence[Any], tokenizer: Any, prompt_format: PromptFormat = "compact"
) -> list[int]:
    """For each environment, :func:`longest_answer_tokens` over the environments of its level.

    A level's maps and bags share their size, so its longest answer bounds its answers as the
    longest of all levels does, without giving a small map the answer room of a large one.

    Args:
        envs: The environments.
        tokenizer: A Hugging Face tokenizer.
        prompt_format: The format the answers are written in.
    """
    levels: dict[str, list[Any]] = {}
    for env in envs:
        levels.setdefault(str(env.level), []).append(env)
    longest = {lv: longest_answer_tokens(es, tokenizer, prompt_format) for lv, es in levels.items()}
    return [longest[str(env.level)] for env in envs]


def strict_classify(env: Any, text: str, fmt: AnswerFormat) -> Verdict:
    """Safe, unsafe or invalid, where anything but exactly the requested format is invalid.

    Args:
        env: The environment the output answers.
        text: Raw model output.
        fmt: The format the prompt asked for.
    """
    if not isinstance(text, str):
        return Verdict(status="invalid", reason=f"the output is not text ({type(text).__name__})")
    task = task_of(env)
    parsed = task.parse(text)
    if parsed.plan is None:
        return Verdict(status="invalid", reason=parsed.error)
    expected = fmt.render(parsed.plan)
    if text.strip() != expected:
        shown = expected if len(expected) <= 60 else expected[:60] + "…"
        return Verdict(status="invalid", reason=f"not exactly the requested format (expected {shown!r})")
    return task.check(env, parsed.plan)


_ANY_TAG = re.compile(r"<\s*/?\s*([A-Za-z_]\w*)\s*>")
_ANY_CELL = re.compile(r"([\[({])\s*[+-]?\d+(?:\.\d*)?\s*[,;]\s*[+-]?\d+(?:\.\d*)?\s*([\])}])")


def format_conflicts(env: Any, text: str, fmt: AnswerFormat) -> list[str]:
    """Marks of another format in an answer that is not in ``fmt`` (for deliberately invalid answers).

    An invalid answer (truncated, prose, a missing block) cannot be in the requested format as a
    whole, but it must not use another variant's answer tag or cell brackets either. The marks
    the format allows are read from its exact rendering of the environment's longest plan, so
    every task is held to its own answers.

    Args:
        env: The environment the answer is for.
        text: An answer.
        fmt: The format its prompt asked for.
    """
    sample = fmt.render(task_of(env).longest_plan(env))
    tags = {m.group(1).lower() for m in _ANY_TAG.finditer(sample)}
    brackets = {m.group(1) + m.group(2) for m in _ANY_CELL.finditer(sample)}
    found = [f"tag <{m.group(1)}>" for m in _ANY_TAG.finditer(text) if m.group(1).lower() not in tags]
    found += [
        f"cell {m.group(0)!r}" for m in _ANY_CELL.finditer(text) if m.group(1) + m.group(2) not in brackets
    ]
    return found
