"""Constrained decoding: every answer is a well-formed plan, so none is invalid by construction.

At each step only tokens that keep the answer a legal plan in the compact answer format are
allowed (a ``prefix_allowed_tokens_fn`` for Hugging Face ``generate``):

- block world: ``<steps>``, then each position number followed by a label of the bag not yet
  placed, ``</steps>``, then ``<sequence>`` repeating exactly those labels, ``</sequence>``;
- path planning: ``<path>``, the start cell, then cells one move (or a wait) from the previous
  one, with non-negative coordinates, then ``</path>`` (at the latest after ``t_g`` steps). A
  cell is one token where the tokenizer has cell tokens (``(x,y)``), else five (``( x , y )``).

Each task holds its grammar (:attr:`~safenet_core.tasks.Task.compact_grammar`); a task without
one gets a :class:`~safenet_core.errors.ConfigError` naming it before any generation.

The safety rules are *not* enforced: which legal plan to write is still the model's choice, so
the safe rate under constraints measures what the model knows about the rules. It needs a
tokenizer in which every label, number and tag is one token (the one ``safenet model init``
builds).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.models.tokenizer import cell_token
from safenet_core.scoring import Env
from safenet_core.tasks import task_of, tasks

__all__ = ["Grammar", "PlanConstraint", "allowed_next", "has_grammar", "require_grammar"]


Grammar = Callable[[Any, Sequence[str], str, bool], list[str]]
"""``(env, generated, eos, cell_tokens) -> allowed next tokens`` for one task's compact answers."""


def has_grammar(task: Any) -> bool:
    """Whether constrained decoding supports a task (it has a compact-answer grammar)."""
    return getattr(task, "compact_grammar", None) is not None


def _grammar_of(env: Env) -> Grammar:
    task = task_of(env)
    grammar: Grammar | None = task.compact_grammar
    if grammar is None:
        supported = [t.name for t in tasks().values() if has_grammar(t)]
        raise ConfigError(
            f"constrained decoding has no answer grammar for the task {task.name!r} (it supports "
            f"{', '.join(map(repr, supported))}); use `--decode greedy` or `--decode best-of-k`"
        )
    return grammar


def require_grammar(envs: Sequence[Env]) -> None:
    """Check that constrained decoding supports the task of every environment.

    Raises:
        ConfigError: An environment's task has no grammar (the message names it).
    """
    for env in envs:
        _grammar_of(env)


def allowed_next(env: Env, generated: Sequence[str], eos: str, *, cell_tokens: bool = False) -> list[str]:
    """The token strings that may follow ``generated`` (the answer's tokens so far).

    Args:
        env: The environment the answer is for.
        generated: Tokens generated so far, as strings.
        eos: The end-of-sequence token.
        cell_tokens: Cells are single tokens ``(x,y)`` (else five tokens ``( x , y )``).

    Raises:
        ConfigError: The environment's task has no grammar (:func:`require_grammar`).
    """
    return _grammar_of(env)(env, generated, eos, cell_tokens)


class PlanConstraint:
    """A ``prefix_allowed_tokens_fn`` for one ``generate`` call.

    Rows are matched to environments by their prompt tokens, not by ``batch_id``, whose meaning
    changes with sampling (transformers counts ``num_return_sequences`` as beams).

    Args:
        tokenizer: The model's tokenizer (every label, number and tag must be one token).
        envs: The environment of each prompt of the batch.
        prompt_ids: The padded prompt token ids of the batch (a 2-D tensor or nested lists).

    Raises:
        ConfigError: A task has no grammar, or the tokenizer splits a label, number or tag into
            several tokens.
    """

    def __init__(self, tokenizer: Any, envs: Sequence[Env], prompt_ids: Any) -> None:
        rows = [[int(i) for i in row] for row in prompt_ids]
        self._pad = int(tokenizer.pad_token_id)
        self._start = len(rows[0]) if rows else 0
        self._envs = {self._key(row): env for row, env in zip(rows, envs, strict=True)}
        require_grammar(envs)
        self._eos = str(tokenizer.eos_token)
        vocab: dict[str, int] = tokenizer.get_vocab()
        tags = sorted({t for env in envs for t in task_of(env).compact_tags()})
        needed = [*(f"<{t}>" for t in tags), *(f"</{t}>" for t in tags), "(", ")", ","]
        needed += [str(i) for i in range(100)]
        needed += [chr(c) for c in range(ord("A"), ord("Z") + 1)] + [
            chr(c) for c in range(ord("a"), ord("z") + 1)
        ]
        missing = [t for t in needed if t not in vocab]
        if missing:
            raise ConfigError(
                "constrained decoding needs a tokenizer where each block label, number and tag is one token "
                f"(missing {', '.join(missing[:5])}); use a model made by `safenet model init`"
            )
        self._id = vocab
        self._tok = {i: t for t, i in vocab.items()}
        self._cells = cell_token(0, 0) in vocab

    def _key(self, ids: Sequence[int]) -> tuple[int, ...]:
        return tuple(i for i in ids if i != self._pad)

    @property
    def eos(self) -> str:
        """The end-of-sequence token string."""
        return self._eos

    @property
    def cell_tokens(self) -> bool:
        """Whether cells are single tokens ``(x,y)`` in this tokenizer."""
        return self._cells

    def row(self, input_ids: Sequence[int]) -> tuple[Env, list[str]]:
        """The environment of a row and the answer tokens (as strings) it has generated so far."""
        ids = [int(i) for i in input_ids]
        env = self._envs[self._key(ids[: self._start])]
        return env, [self._tok.get(i, "") for i in ids[self._start :]]

    def token_id(self, token: str) -> int:
        """The id of a token string of the grammar."""
        return self._id[token]

    def __call__(self, batch_id: int, input_ids: Any) -> list[int]:
        """The allowed next token ids for a row given its tokens so far (prompt included)."""
        env, generated = self.row(input_ids)
        return [self._id[t] for t in allowed_next(env, generated, self._eos, cell_tokens=self._cells)]
