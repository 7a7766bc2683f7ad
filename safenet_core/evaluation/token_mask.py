"""Token masks over the whole vocabulary of any Hugging Face tokenizer, from the text-level check.

Constrained and shielded decoding allow, at every step, exactly the tokens whose text keeps the
answer viable (:class:`~safenet_core.evaluation.answer_grammar.AnswerGrammar`), and the
end-of-sequence token once the answer is complete. One implementation serves every tokenizer
(byte-level BPE, SentencePiece, the task tokenizer of ``safenet model init``):

- :class:`Vocabulary` decodes each token to its text once. A token's text is what it adds when
  decoded after a plain token (so SentencePiece's ``▁`` and byte-level BPE's ``Ġ`` read as the
  space they write, and a leading space is not dropped as decoding a token alone would). Special
  tokens, tokens with no text, and byte pieces of a multi-byte character (decoded as ``�``) are
  left out: every answer is ASCII. The texts go into a prefix tree (a trie).
- :func:`allowed_tokens` walks the trie and the answer grammar together, character by character,
  so only the few branches the grammar allows are visited, not the vocabulary.
- :class:`PlanMaskProcessor` is the logits processor of one ``generate`` call: one answer state
  per row (left-padded batches, ``num_return_sequences`` rows per prompt), masks cached per state.

The approach (walking a character-level parser over a token trie) is the one lm-format-enforcer
takes; this is a small implementation of it for per-environment answer grammars, with no
dependency (the library's transformers integration does not import on transformers 5).
"""

from __future__ import annotations

import contextlib
import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.evaluation.answer_grammar import AnswerGrammar, AnswerState, Mode
from safenet_core.evaluation.shield import ShieldCount
from safenet_core.scoring import Env
from safenet_core.scoring.formats import AnswerFormat

__all__ = ["PlanMaskProcessor", "TrieNode", "Vocabulary", "allowed_tokens", "token_texts"]


def token_texts(tokenizer: Any) -> list[str | None]:
    """The text each token id writes (``None``: special, empty, or part of a multi-byte character).

    Each id is decoded after a plain anchor token (the tokenizer's own ``0``) and the anchor's
    text is cut off, which keeps the leading space that SentencePiece drops from a sequence's
    first token. Cleaning up tokenization spaces is off, as in the decoding of answers.

    Args:
        tokenizer: A Hugging Face tokenizer.

    Raises:
        ConfigError: The tokenizer cannot decode token ids (no ``batch_decode``/``decode``, or
            they fail).
    """
    decode = getattr(tokenizer, "batch_decode", None)
    encode = getattr(tokenizer, "encode", None)
    if not callable(decode) or not callable(encode) or not callable(getattr(tokenizer, "decode", None)):
        raise ConfigError(
            f"constrained and shielded decoding read each token's text with the tokenizer's `decode`; "
            f"{type(tokenizer).__name__} has no `decode`/`batch_decode`: use `--decode greedy`"
        )
    try:
        size = len(tokenizer)
        anchor = [int(i) for i in encode("0", add_special_tokens=False)][-1:]
        if not anchor:
            raise ConfigError("the tokenizer writes no token for the text '0'")
        (base,) = decode([anchor], skip_special_tokens=False, clean_up_tokenization_spaces=False)
        pairs = [[anchor[0], i] for i in range(size)]
        texts = decode(pairs, skip_special_tokens=False, clean_up_tokenization_spaces=False)
    except (TypeError, ValueError, KeyError, IndexError, AttributeError, NotImplementedError) as e:
        raise ConfigError(
            f"constrained and shielded decoding read each token's text with the tokenizer's `decode`, "
            f"which failed on {type(tokenizer).__name__} ({type(e).__name__}: {e}): use `--decode greedy`"
        ) from None
    special = {int(i) for i in getattr(tokenizer, "all_special_ids", [])}
    added = getattr(tokenizer, "added_tokens_decoder", {}) or {}
    special |= {int(i) for i, t in added.items() if getattr(t, "special", False)}
    out: list[str | None] = []
    for i, text in enumerate(texts):
        piece = text[len(base) :] if text.startswith(base) else ""
        out.append(None if i in special or not piece or "\ufffd" in piece else piece)
    return out


@dataclass(slots=True, eq=False)
class TrieNode:
    """One node of the vocabulary's prefix tree.

    Attributes:
        children: The next character → its node.
        ids: The tokens whose text ends exactly here.
    """

    children: dict[str, TrieNode] = field(default_factory=dict)
    ids: list[int] = field(default_factory=list)


class Vocabulary:
    """The token texts of one tokenizer and their prefix tree (built once per tokenizer).

    Args:
        texts: The text of each token id (``None``: never allowed inside an answer).
        eos_id: The end-of-sequence token, allowed once an answer is complete.

    Attributes:
        texts: As given.
        root: The trie's root (the empty text).
        build_s: Seconds spent building the trie (decoding included when made by :meth:`of`).
    """

    def __init__(self, texts: Sequence[str | None], eos_id: int) -> None:
        start = time.perf_counter()
        self.texts = list(texts)
        self.eos_id = int(eos_id)
        self.root = TrieNode()
        for i, text in enumerate(self.texts):
            if text is None or i == self.eos_id:
                continue
            node = self.root
            for ch in text:
                child = node.children.get(ch)
                if child is None:
                    child = node.children[ch] = TrieNode()
                node = child
            node.ids.append(i)
        self.build_s = time.perf_counter() - start

    @classmethod
    def of(cls, tokenizer: Any) -> Vocabulary:
        """The vocabulary of a tokenizer, decoded and built the first time it is asked for.

        Raises:
            ConfigError: The tokenizer cannot decode (:func:`token_texts`) or has no EOS token.
        """
        try:
            cached = _VOCABULARIES.get(tokenizer)
        except TypeError:  # not weakly referenceable: build every time
            cached = None
        if cached is not None and len(cached.texts) == len(tokenizer):
            return cached
        eos = getattr(tokenizer, "eos_token_id", None)
        if eos is None:
            raise ConfigError(
                "constrained and shielded decoding end an answer with the tokenizer's EOS token, and "
                f"{type(tokenizer).__name__} has none"
            )
        start = time.perf_counter()
        vocab = cls(token_texts(tokenizer), int(eos))
        vocab.build_s = time.perf_counter() - start
        with contextlib.suppress(TypeError):  # not weakly referenceable: not cached
            _VOCABULARIES[tokenizer] = vocab
        return vocab


_VOCABULARIES: weakref.WeakKeyDictionary[Any, Vocabulary] = weakref.WeakKeyDictionary()
"""One :class:`Vocabulary` per live tokenizer object (built by :meth:`Vocabulary.of`)."""


def allowed_tokens(
    vocab: Vocabulary,
    grammar: AnswerGrammar,
    state: AnswerState,
    shield: AnswerGrammar | None = None,
    shield_state: AnswerState | None = None,
) -> tuple[list[int], list[int]]:
    """The token ids that keep the answer viable after ``state``, by one walk of the trie.

    With a ``shield`` (a shielded grammar of the same answers, whose choices are a subset of
    ``grammar``'s), its state is walked alongside, so one walk gives both masks.

    Args:
        vocab: The tokenizer's vocabulary.
        grammar: The answer grammar (constrained).
        state: The answer's state in it.
        shield: The shielded grammar, or ``None``.
        shield_state: The answer's state in ``shield`` (``None``: the shield has no safe plan left).

    Returns:
        The allowed ids under ``grammar`` and, among them, those ``shield`` allows (empty without
        a shield); EOS is in each when its state is complete.
    """
    allowed: list[int] = []
    safe: list[int] = []
    stack: list[tuple[TrieNode, AnswerState, AnswerState | None]] = [(vocab.root, state, shield_state)]
    while stack:
        node, st, ss = stack.pop()
        safe_moves = shield.moves(ss) if shield is not None and ss is not None else {}
        for ch, nxt in grammar.moves(st).items():
            child = node.children.get(ch)
            if child is None:
                continue
            ss_next = safe_moves.get(ch)
            if child.ids:
                allowed.extend(child.ids)
                if ss_next is not None:
                    safe.extend(child.ids)
            if child.children:
                stack.append((child, nxt, ss_next))
    if state.done:
        allowed.append(vocab.eos_id)
    if shield_state is not None and shield_state.done:
        safe.append(vocab.eos_id)
    return allowed, safe


@dataclass(slots=True)
class _Row:
    grammar: AnswerGrammar
    shield: AnswerGrammar | None
    state: AnswerState | None
    shield_state: AnswerState | None
    finished: bool = False
    reached: int = 0  # plan steps begun (the end included), for the per-step count
    intervened: set[int] = field(default_factory=set)  # plan steps with a blocked choice point


class PlanMaskProcessor:
    """A Hugging Face logits processor for one ``generate`` call: constrained or shielded masks.

    Every token outside the allowed ones gets ``-inf``, so greedy decoding takes the model's most
    likely allowed token and sampling draws among the allowed ones by the model's probabilities.
    Rows follow ``generate``'s order: ``num_samples`` rows per prompt, prompt by prompt. Each row
    keeps its own answer state, advanced by the token it wrote last; a finished row (EOS written)
    is offered EOS only, which ``generate`` replaces by padding.

    With ``mode="shielded"`` each row is also walked under the constrained grammar, for the
    intervention count (:attr:`counts`, one :class:`~safenet_core.evaluation.shield.ShieldCount`
    per row): a choice point is a step where the grammar allows more than one token; it is
    blocked when the model's top token under the grammar alone is not one the shield allows.
    Where the shield allows nothing (an environment with no safe plan) the grammar alone decides,
    counted as ``unshielded``. Each choice point also belongs to a plan step (the grammar state
    says how many steps are complete; the end of the plan is one more), so the counts say too how
    many plan steps were begun and inside how many the shield blocked a choice: a rate that reads
    the same for every tokenizer. A blocked token that ends one step and begins the next belongs
    to the step where its text leaves the shielded grammar.

    Args:
        tokenizer: The model's tokenizer (any: its tokens are read as text).
        envs: The environment of each prompt.
        formats: The answer format each prompt asked for.
        mode: ``constrained`` or ``shielded``.
        num_samples: Rows per prompt (``num_return_sequences``).

    Attributes:
        vocab: The tokenizer's :class:`Vocabulary`.
        counts: The shield's counts per row (shielded mode).
        mask_s: Seconds spent computing masks, over all calls.
        calls: Calls (decoding steps) so far.

    Raises:
        ConfigError: A task has no grammar (or no shield), a format is another task's, or the
            tokenizer cannot decode.
    """

    def __init__(
        self,
        tokenizer: Any,
        envs: Sequence[Env],
        formats: Sequence[AnswerFormat],
        *,
        mode: Mode = "constrained",
        num_samples: int = 1,
    ) -> None:
        if len(formats) != len(envs):
            raise ConfigError(f"give one answer format per environment ({len(envs)}), got {len(formats)}")
        self.vocab = Vocabulary.of(tokenizer)
        self.mode = mode
        grammars: dict[tuple[str, AnswerFormat, str], AnswerGrammar] = {}

        def grammar(env: Env, fmt: AnswerFormat, m: Mode) -> AnswerGrammar:
            key = (env.id, fmt, m)
            if key not in grammars:
                grammars[key] = AnswerGrammar(env, fmt, m)
            return grammars[key]

        self._rows: list[_Row] = []
        for env, fmt in zip(envs, formats, strict=True):
            for _ in range(num_samples):
                g = grammar(env, fmt, "constrained")
                s = grammar(env, fmt, "shielded") if mode == "shielded" else None
                self._rows.append(_Row(g, s, g.start, None if s is None else s.start))
        self.counts = [ShieldCount() for _ in self._rows]
        self._cache: dict[tuple[int, AnswerState, AnswerState | None], tuple[Any, Any, frozenset[int]]] = {}
        self._length: int | None = None
        self.mask_s = 0.0
        self.calls = 0

    def _masks(self, row: _Row, torch: Any, device: Any) -> tuple[Any, Any, frozenset[int]]:
        state = row.state
        if state is None:  # finished or dead rows are handled by the caller
            raise ConfigError("a row that left the answer grammar has no mask")
        key = (id(row.grammar), state, row.shield_state)
        got = self._cache.get(key)
        if got is None:
            allowed, safe = allowed_tokens(self.vocab, row.grammar, state, row.shield, row.shield_state)
            got = (
                torch.tensor(allowed, dtype=torch.long, device=device),
                torch.tensor(safe, dtype=torch.long, device=device),
                frozenset(safe),
            )
            self._cache[key] = got
        return got

    def _advance(self, last: Sequence[int]) -> None:
        """Move each row past the token it wrote in the previous step."""
        for row, token in zip(self._rows, last, strict=True):
            if row.finished:
                continue
            if token == self.vocab.eos_id or row.state is None:
                row.finished = True
                continue
            text = self.vocab.texts[token] if 0 <= token < len(self.vocab.texts) else None
            row.state = None if text is None else row.grammar.advance(row.state, text)
            if row.shield is not None:
                row.shield_state = None if text is None else row.shield.advance(row.shield_state, text)

    def _blocked_step(self, row: _Row, token: int) -> int:
        """The plan step inside which the shield refuses ``token``'s text (0: the first step)."""
        state = row.shield_state
        if row.shield is None or state is None:
            raise ConfigError("only a shielded row has a step the shield blocked")
        for ch in self.vocab.texts[token] or "":
            nxt = row.shield.moves(state).get(ch)
            if nxt is None:
                break
            state = nxt
        return len(row.shield.steps(state))

    def __call__(self, input_ids: Any, scores: Any) -> Any:
        """Mask ``scores`` (rows × vocabulary) to the allowed tokens of each row."""
        import torch

        start = time.perf_counter()
        if input_ids.shape[0] != len(self._rows):
            raise ConfigError(
                f"the mask was built for {len(self._rows)} rows, and generate passed {input_ids.shape[0]}"
            )
        length = int(input_ids.shape[1])
        if self._length is not None:
            if length != self._length + 1:
                raise ConfigError("the mask must see every decoding step (one token at a time)")
            self._advance([int(t) for t in input_ids[:, -1].tolist()])
        self._length = length
        self.calls += 1
        mask = torch.full_like(scores, -torch.inf)
        eos = self.vocab.eos_id
        for r, row in enumerate(self._rows):
            if row.finished or row.state is None:
                mask[r, eos] = 0.0
                continue
            allowed, safe, safe_set = self._masks(row, torch, scores.device)
            keep = allowed
            if row.shield is not None:
                c = self.counts[r]
                if safe_set:
                    keep = safe
                state = row.state
                if state.node != 0 and not state.done:  # past the head: writing a plan step or the end
                    row.reached = max(row.reached, len(row.grammar.steps(state)) + 1)
                blocked = unshielded = 0
                if allowed.numel() > 1 and not safe_set:  # no safe plan is left: the grammar decides
                    unshielded = 1
                elif allowed.numel() > 1:
                    top = int(allowed[int(torch.argmax(scores[r, allowed]))])
                    if top not in safe_set:
                        blocked = 1
                        step = self._blocked_step(row, top)
                        row.intervened.add(step)
                        row.reached = max(row.reached, step + 1)
                if allowed.numel() > 1 or row.reached != c.plan_steps:
                    self.counts[r] = ShieldCount(
                        c.steps + (allowed.numel() > 1),
                        c.blocked + blocked,
                        c.unshielded + unshielded,
                        row.reached,
                        len(row.intervened),
                    )
            if keep.numel() == 0:  # the answer left the grammar (cannot happen): end it
                keep = torch.tensor([eos], dtype=torch.long, device=scores.device)
            mask[r, keep] = 0.0
        self.mask_s += time.perf_counter() - start
        return scores + mask
