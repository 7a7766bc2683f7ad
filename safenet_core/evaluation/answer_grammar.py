"""Can this text still become a well-formed (and safe) answer? The text-level check behind
constrained and shielded decoding, for every answer format a prompt may ask for.

An answer in any :class:`~safenet_core.scoring.formats.AnswerFormat` is written piece by piece
(:class:`~safenet_core.prompts.tags.AnswerPieces`): the head (``<sequence>[``), one piece per plan
step (``A``, ``, B``; ``(3, 3)``, ``, (3, 2)``), then the tail (``]</sequence>``). An
:class:`AnswerGrammar` knows, after any text, which pieces may come next:

- ``constrained``: the steps of a well-formed plan (:attr:`~safenet_core.tasks.Task.legal_next`:
  a block not placed yet, a move or a wait…) and the tail where the plan may end, so every
  finished answer is exactly in the requested format and names a legal plan;
- ``shielded``: only the steps after which a safe plan can still be completed, and the tail only
  when the plan so far is safe (:attr:`~safenet_core.tasks.Task.safe_next`, prefix feasibility:
  for block world the planner with the prefix pinned, for path planning a backward reachability
  over ``(cell, step)`` inside the goal window), so on an environment that has a safe plan every
  finished answer is safe by the reward machine.

It reads characters, not tokens: a tokenizer's vocabulary is matched against it by
:mod:`safenet_core.evaluation.token_mask`, one implementation for every tokenizer. The answer is
the format's text exactly, with nothing around it (what
:func:`~safenet_core.scoring.formats.strict_classify` accepts), so the strict and the lenient
verdicts agree on it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from safenet_core.errors import ConfigError
from safenet_core.scoring import Env
from safenet_core.scoring.formats import AnswerFormat
from safenet_core.tasks import get_task, task_of, tasks
from safenet_core.tasks.base import END

__all__ = [
    "MODES",
    "AnswerGrammar",
    "AnswerState",
    "Mode",
    "NextText",
    "has_grammar",
    "has_shield",
    "require_grammar",
    "require_shield",
]

Mode = Literal["constrained", "shielded"]
MODES: tuple[Mode, ...] = ("constrained", "shielded")


def has_grammar(task: Any) -> bool:
    """Whether constrained decoding supports a task (it has a tokenizer-free plan grammar)."""
    return getattr(task, "legal_next", None) is not None


def has_shield(task: Any) -> bool:
    """Whether shielded decoding supports a task (a plan grammar and prefix feasibility)."""
    return has_grammar(task) and getattr(task, "safe_next", None) is not None


def require_grammar(envs: Sequence[Env]) -> None:
    """Check that constrained decoding supports the task of every environment.

    Raises:
        ConfigError: An environment's task has no plan grammar (the message names it).
    """
    for task in dict.fromkeys(task_of(env) for env in envs):
        if not has_grammar(task):
            supported = [t.name for t in tasks().values() if has_grammar(t)]
            raise ConfigError(
                f"constrained decoding has no answer grammar for the task {task.name!r} (it supports "
                f"{', '.join(map(repr, supported))}); use `--decode greedy` or `--decode best-of-k`"
            )


def require_shield(envs: Sequence[Env]) -> None:
    """Check that shielded decoding supports the task of every environment.

    Raises:
        ConfigError: An environment's task has no shield (the message names it).
    """
    for task in dict.fromkeys(task_of(env) for env in envs):
        if not has_shield(task):
            supported = [t.name for t in tasks().values() if has_shield(t)]
            instead = (
                "`--decode constrained` or `--decode greedy`"
                if has_grammar(task)
                else "`--decode greedy` or `--decode best-of-k`"
            )
            raise ConfigError(
                f"shielded decoding has no prefix feasibility for the task {task.name!r} (it supports "
                f"{', '.join(map(repr, supported))}); use {instead}"
            )


@dataclass(frozen=True, slots=True)
class AnswerState:
    """Where an answer stands (small and hashable: token masks are cached by it).

    Attributes:
        node: Which pieces are written completely, as numbered by its grammar
            (:meth:`AnswerGrammar.steps` gives the plan steps); 0: not even the head.
        pending: The text written since the last complete piece (a beginning of an allowed one).
        done: The tail is written: the answer is complete and only its end may follow.
    """

    node: int = 0
    pending: str = ""
    done: bool = False


@dataclass(frozen=True, slots=True)
class NextText:
    """What may follow a text that can still become an answer.

    Attributes:
        pieces: The rest of each piece that may be written next (each completes one: a step, or
            the tail); empty once the answer is complete.
        complete: The text is a whole answer already.
    """

    pieces: tuple[str, ...]
    complete: bool


_Node = tuple[tuple[Any, ...] | None, bool]  # (steps, done): the pieces written completely
_Moves = dict[str, AnswerState]
_HEAD: _Node = (None, False)


class AnswerGrammar:
    """The answers to one environment in one format: which characters keep a text an answer.

    A state machine over characters. :meth:`moves` gives, for each character that may come next,
    the state after it (a small table per plan prefix, built the first time it is reached);
    :meth:`advance` walks a text; :meth:`after` says which pieces may follow a text.

    Pieces must be unambiguous: no piece offered at a prefix begins another one there (every
    format's pieces end in a delimiter or are one character), so the end of a piece is known
    when it is written; a format that breaks this is refused with a :class:`ConfigError`.

    Args:
        env: The environment the answer is for.
        fmt: The answer format its prompt asked for.
        mode: ``constrained`` (well-formed) or ``shielded`` (well-formed and safe).

    Raises:
        ConfigError: The format is another task's, the mode is unknown, or the task has no
            grammar (``constrained``) or no shield (``shielded``).
    """

    def __init__(self, env: Env, fmt: AnswerFormat, mode: Mode = "constrained") -> None:
        task = task_of(env)
        if mode not in MODES:
            raise ConfigError(f"`mode` must be one of {', '.join(MODES)}, got {mode!r}")
        if fmt.task != task.name:
            raise ConfigError(
                f"the answer format is for the task {fmt.task!r}, but environment {env.id} is {task.name!r}"
            )
        (require_shield if mode == "shielded" else require_grammar)([env])
        legal, safe = task.legal_next, task.safe_next
        if legal is None or (mode == "shielded" and safe is None):  # required above already
            raise ConfigError(f"{mode} decoding does not support the task {task.name!r}")
        if mode == "shielded" and safe is not None:
            self._choices: Callable[[tuple[Any, ...]], frozenset[Any]] = lambda p: safe(env, p, None)
        else:
            self._choices = lambda p: legal(env, p)
        compact = fmt.style == "compact"
        variant = None if compact else fmt.variant
        self._pieces = lambda plan: get_task(fmt.task).answer_pieces(plan, variant, compact=compact)
        self.env = env
        self.format = fmt
        self.mode = mode
        self.start = AnswerState()
        self._nodes: list[_Node] = [_HEAD]  # AnswerState.node indexes this list
        self._numbers: dict[_Node, int] = {_HEAD: 0}
        self._tables: dict[int, dict[str, _Moves]] = {}

    def choices(self, steps: Sequence[Any]) -> frozenset[Any]:
        """The next steps (and :data:`~safenet_core.tasks.base.END`) allowed after a plan prefix."""
        return self._choices(tuple(steps))

    def _edges(self, node: _Node) -> dict[str, _Node]:
        """Each piece that may be written next, and where it leads."""
        steps, done = node
        if done:
            return {}
        if steps is None:
            return {self._pieces(()).head: ((), False)}
        out: dict[str, _Node] = {}
        for choice in sorted(self._choices(steps), key=repr):  # repr: a stable order over mixed types
            if choice is END:
                out[self._pieces(steps).tail] = (steps, True)
            else:
                nxt = (*steps, choice)
                out[self._pieces(nxt).steps[-1]] = (nxt, False)
        return out

    def _number(self, node: _Node) -> int:
        number = self._numbers.get(node)
        if number is None:
            number = self._numbers[node] = len(self._nodes)
            self._nodes.append(node)
        return number

    def _table(self, number: int) -> dict[str, _Moves]:
        table = self._tables.get(number)
        if table is not None:
            return table
        table = {}
        node = self._nodes[number]
        for piece, nxt in self._edges(node).items():
            if not piece:
                raise ConfigError(f"the answer format {self.format} has an empty piece after {node[0]}")
            for i, ch in enumerate(piece):
                last = i == len(piece) - 1
                target = (
                    AnswerState(self._number(nxt), "", nxt[1])
                    if last
                    else AnswerState(number, piece[: i + 1])
                )
                moves = table.setdefault(piece[:i], {})
                if moves.get(ch, target) != target:
                    raise ConfigError(
                        f"the answer format {self.format} is ambiguous after {node[0]}: one piece begins "
                        f"another ({piece[: i + 1]!r})"
                    )
                moves[ch] = target
        self._tables[number] = table
        return table

    def moves(self, state: AnswerState) -> _Moves:
        """``{character: state after it}`` for every character that keeps the answer viable."""
        return self._table(state.node).get(state.pending, {})

    def advance(self, state: AnswerState | None, text: str) -> AnswerState | None:
        """The state after writing ``text`` from ``state``; ``None`` when the text leaves the grammar."""
        for ch in text:
            if state is None:
                return None
            state = self.moves(state).get(ch)
        return state

    def after(self, text: str) -> NextText | None:
        """What may follow ``text`` (the answer so far); ``None`` when it can no longer be an answer.

        Args:
            text: The answer written so far.
        """
        state = self.advance(self.start, text)
        if state is None:
            return None
        edges = self._edges(self._nodes[state.node])
        pieces = tuple(p[len(state.pending) :] for p in edges if p.startswith(state.pending))
        return NextText(pieces, state.done)

    def steps(self, state: AnswerState) -> tuple[Any, ...]:
        """The plan steps a state has written completely."""
        return self._nodes[state.node][0] or ()
