"""Constrained decoding: every answer is a well-formed plan, so none is invalid by construction.

At each step only tokens that keep the answer a legal plan in the compact answer format are
allowed (a ``prefix_allowed_tokens_fn`` for Hugging Face ``generate``):

- block world: ``<steps>``, then each position number followed by a label of the bag not yet
  placed, ``</steps>``, then ``<sequence>`` repeating exactly those labels, ``</sequence>``;
- path planning: ``<path>``, the start cell, then cells one move (or a wait) from the previous
  one, with non-negative coordinates, then ``</path>`` (at the latest after ``t_g`` steps). A
  cell is one token where the tokenizer has cell tokens (``(x,y)``), else five (``( x , y )``).

The grammars are per task (:data:`GRAMMARS`, by task name); a task without one gets a
:class:`~safenet_core.errors.ConfigError` naming it before any generation.

The safety rules are *not* enforced: which legal plan to write is still the model's choice, so
the safe rate under constraints measures what the model knows about the rules. It needs a
tokenizer in which every label, number and tag is one token (the one ``safenet model init``
builds).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from safenet_core.errors import ConfigError
from safenet_core.models.tokenizer import CELL_LIMIT, cell_token
from safenet_core.scoring import Env
from safenet_core.tasks import task_of

__all__ = ["GRAMMARS", "PlanConstraint", "allowed_next", "require_grammar"]


class _Bag(Protocol):
    """What the block-world grammar reads of an environment."""

    @property
    def blocks(self) -> tuple[str, ...]: ...

    @property
    def n(self) -> int: ...


class _Map(Protocol):
    """What the path grammar reads of an environment."""

    @property
    def start(self) -> tuple[int, int]: ...

    @property
    def t_g(self) -> int: ...


Grammar = Callable[[Any, Sequence[str], str, bool], list[str]]
"""``(env, generated, eos, cell_tokens) -> allowed next tokens`` for one task's compact answers."""


def _blocks_next(env: _Bag, generated: Sequence[str], eos: str, cell_tokens: bool = False) -> list[str]:
    if not generated:
        return ["<steps>"]
    if "</sequence>" in generated or eos in generated:
        return [eos]
    if "</steps>" not in generated:
        body = list(generated[1:])
        order = body[1::2]
        if len(body) % 2 == 0:  # a position number comes next, or the end of the steps
            return [str(len(order) + 1)] if len(order) < env.n else ["</steps>"]
        return [b for b in env.blocks if b not in order]
    end = generated.index("</steps>")
    order = list(generated[2:end:2])
    if len(generated) == end + 1:
        return ["<sequence>"]
    copied = len(generated) - end - 2
    return [order[copied]] if copied < len(order) else ["</sequence>"]


def _cell_of(token: str) -> tuple[int, int]:
    x, y = token[1:-1].split(",")
    return int(x), int(y)


def _cells_next(env: _Map, generated: Sequence[str]) -> list[str]:
    body = generated[1:]
    if not body:
        return [cell_token(*env.start)]
    prev = _cell_of(body[-1])
    steps = [(prev[0] + dx, prev[1] + dy) for dx, dy in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))]
    nxt = [cell_token(*c) for c in steps if min(c) >= 0 and max(c) < CELL_LIMIT]
    if len(body) >= env.t_g + 1:
        return ["</path>"]
    return [*nxt, "</path>"]


def _path_next(env: _Map, generated: Sequence[str], eos: str, cell_tokens: bool = False) -> list[str]:
    if not generated:
        return ["<path>"]
    if "</path>" in generated or eos in generated:
        return [eos]
    if cell_tokens:
        return _cells_next(env, generated)
    body = list(generated[1:])
    cells = len([t for t in body if t == ")"])
    pos = len(body) - (len(body) // 5) * 5  # a cell is five tokens: ( x , y )
    done = body[: (len(body) // 5) * 5]
    prev = (int(done[-4]), int(done[-2])) if done else None
    if pos == 0:
        if prev is not None and cells >= env.t_g + 1:
            return ["</path>"]
        return ["("] if prev is None else ["(", "</path>"]
    if pos == 1:
        if prev is None:
            return [str(env.start[0])]
        return [str(x) for x in (prev[0] - 1, prev[0], prev[0] + 1) if x >= 0]
    if pos == 2:
        return [","]
    if pos == 3:
        if prev is None:
            return [str(env.start[1])]
        x = int(body[-2])
        ys = (prev[1] - 1, prev[1], prev[1] + 1) if x == prev[0] else (prev[1],)
        return [str(y) for y in ys if y >= 0]
    return [")"]


GRAMMARS: Mapping[str, Grammar] = {"blockworld": _blocks_next, "pathplanning": _path_next}
"""The compact-answer grammar of each task constrained decoding supports, by task name."""


def _grammar_of(env: Env) -> Grammar:
    name = task_of(env).name
    grammar = GRAMMARS.get(name)
    if grammar is None:
        raise ConfigError(
            f"constrained decoding has no answer grammar for the task {name!r} (it supports "
            f"{', '.join(map(repr, GRAMMARS))}); use `--decode greedy` or `--decode best-of-k`"
        )
    return grammar


def require_grammar(envs: Sequence[Env]) -> None:
    """Check that constrained decoding supports the task of every environment.

    Raises:
        ConfigError: An environment's task has no grammar in :data:`GRAMMARS` (the message names it).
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

    def __call__(self, batch_id: int, input_ids: Any) -> list[int]:
        """The allowed next token ids for a row given its tokens so far (prompt included)."""
        ids = [int(i) for i in input_ids]
        env = self._envs[self._key(ids[: self._start])]
        generated = [self._tok.get(i, "") for i in ids[self._start :]]
        return [self._id[t] for t in allowed_next(env, generated, self._eos, cell_tokens=self._cells)]
