"""A tokenizer built locally from the task vocabulary (no download).

Every block label, every coordinate or time step below 100, every map cell ``(x,y)`` with
coordinates below :data:`CELL_LIMIT`, every tag of the prompts (``<bag>``, ``</path>``, …) and
every STL symbol is one token, so a small model copies a label, a number or a whole cell in one
step instead of spelling it (a path of T steps is T tokens). Other text falls back to one token
per character (``<unk>`` for characters outside the vocabulary). The decoder concatenates tokens
as they are, so decoding reproduces the text exactly, spaces included. ``</s>`` is a single
special token, as TRL needs when it appends the EOS string to plain-text rows.

The tags are not listed here: they are the registered tasks' (each task's ``prompt_tags`` and
``compact_tags``, collected by :func:`safenet_core.tasks.registry.tag_names`), passed in by the
caller that builds the tokenizer, since this package sits below the tasks. A saved tokenizer
names its own tags, so :func:`is_task_vocabulary` recognises one built for any set of tasks.
"""

from __future__ import annotations

import itertools
import re
import string
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safenet_core.errors import ConfigError
from safenet_core.models.deps import require_train_extra

if TYPE_CHECKING:
    from transformers import PreTrainedTokenizerFast

__all__ = [
    "CELL_LIMIT",
    "CHAT_TEMPLATE",
    "SPECIAL_TOKENS",
    "build_tokenizer",
    "cell_token",
    "is_task_vocabulary",
    "uses_chat_template",
    "vocabulary",
]

SPECIAL_TOKENS = ("<pad>", "<s>", "</s>", "<unk>", "<|system|>", "<|user|>", "<|assistant|>")
# Cells (x,y) with 0 <= x, y < CELL_LIMIT are single tokens (maps of the paper are at most 15×15).
CELL_LIMIT = 32
_SYMBOLS = "∧∨¬⇒≤≥≠×→…–—"
# A conversation: role markers are special tokens, turns end with </s>.
CHAT_TEMPLATE = (
    "{% for m in messages %}<|{{ m['role'] }}|>{{ m['content'] }}"
    "{% if m['role'] == 'assistant' %}</s>{% endif %}{% endfor %}"
    "{% if add_generation_prompt %}<|assistant|>{% endif %}"
)


def uses_chat_template(tokenizer: Any, chat: bool | None = None) -> bool:
    """Whether prompts go through the tokenizer's chat template (the prompt as the user turn).

    ``None`` (the default everywhere) uses the template when the tokenizer has one of its own, as
    instruct models do; the task tokenizer's :data:`CHAT_TEMPLATE` does not count (it only renders
    conversational rows of ``safenet data build --chat``), so a model from ``safenet model init``
    sees plain prompts as before.

    Args:
        tokenizer: A Hugging Face tokenizer.
        chat: ``True`` or ``False`` to decide, ``None`` for the default.

    Raises:
        ConfigError: ``chat`` is ``True`` but the tokenizer has no chat template.
    """
    template = getattr(tokenizer, "chat_template", None)
    if chat is None:
        return bool(template) and template != CHAT_TEMPLATE
    if chat and not template:
        raise ConfigError("the tokenizer has no chat template; drop `--chat-template` (or `--chat`)")
    return chat


def cell_token(x: int, y: int) -> str:
    """The token string of a map cell."""
    return f"({x},{y})"


def _tag_tokens(tags: Sequence[str]) -> tuple[str, ...]:
    names = tuple(dict.fromkeys(tags))
    bad = [t for t in names if not _TAG.fullmatch(t)]
    if bad:
        raise ConfigError(f"a tag name is lower-case letters and underscores, got {bad[0]!r}")
    return names


_TAG = re.compile(r"[a-z_]+")


def vocabulary(tags: Sequence[str]) -> list[str]:
    """The token strings, in id order: special tokens, tags, numbers 0-99, cells, then single characters.

    Args:
        tags: The tag names (``"bag"`` for ``<bag>`` and ``</bag>``), in order; a repeat counts once.

    Raises:
        ConfigError: A tag name that is not lower-case letters and underscores.
    """
    names = _tag_tokens(tags)
    opening = [f"<{t}>" for t in names] + [f"</{t}>" for t in names]
    numbers = [str(i) for i in range(100)] + [f"0{i}" for i in range(10)]
    cells = [cell_token(x, y) for x in range(CELL_LIMIT) for y in range(CELL_LIMIT)]
    chars = [c for c in string.printable if c not in "\x0b\x0c\r"] + list(_SYMBOLS)
    seen: dict[str, None] = {}
    for tok in itertools.chain(SPECIAL_TOKENS, opening, numbers, cells, chars):
        seen.setdefault(tok, None)
    return list(seen)


def is_task_vocabulary(vocab: Mapping[str, int]) -> bool:
    """Whether a token -> id table is a task tokenizer's: :func:`vocabulary` of the tags it holds.

    The tags are read from the table itself (the ``<name>`` tokens right after the special
    tokens), so a tokenizer saved for other tasks than today's registered ones is recognised.

    Args:
        vocab: A tokenizer's vocabulary (``get_vocab()``, or ``tokenizer.json``'s ``model.vocab``).
    """
    by_id = {i: t for t, i in vocab.items() if isinstance(i, int)}
    tags = []
    for i in itertools.count(len(SPECIAL_TOKENS)):
        m = re.fullmatch(r"<([a-z_]+)>", by_id.get(i, ""))
        if m is None:
            break
        tags.append(m.group(1))
    expected = vocabulary(tags)
    return len(vocab) == len(expected) and all(vocab.get(t) == i for i, t in enumerate(expected))


def _pattern(tags: Sequence[str]) -> str:
    names = "|".join(sorted(_tag_tokens(tags), key=len, reverse=True))
    # A coordinate below CELL_LIMIT without a leading zero (the cells in the vocabulary).
    coord = "|".join(str(i) for i in range(CELL_LIMIT - 1, -1, -1))
    # Tags first (ordered alternation), then cells, then numbers in chunks of at most two digits,
    # then any char.
    return rf"</?(?:{names})>|\((?:{coord}),(?:{coord})\)|\d{{1,2}}|[\s\S]"


def build_tokenizer(
    out: str | Path | None = None, *, tags: Sequence[str], model_max_length: int = 2048
) -> PreTrainedTokenizerFast:
    """Build the task tokenizer; save it with ``save_pretrained`` when ``out`` is given.

    Args:
        out: Folder to save to (``AutoTokenizer.from_pretrained(out)`` loads it back).
        tags: The prompts' tag names, each one token
            (:func:`safenet_core.tasks.registry.tag_names` gives the registered tasks').
        model_max_length: The longest sequence the model accepts.
    """
    require_train_extra("tokenizers", "transformers")
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {tok: i for i, tok in enumerate(vocabulary(tags))}
    backend = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.Split(Regex(_pattern(tags)), behavior="isolated")
    backend.decoder = decoders.Fuse()
    backend.add_special_tokens(list(SPECIAL_TOKENS))
    kwargs: dict[str, Any] = {
        "tokenizer_object": backend,
        "bos_token": "<s>",
        "eos_token": "</s>",
        "unk_token": "<unk>",
        "pad_token": "<pad>",
        "additional_special_tokens": list(SPECIAL_TOKENS[4:]),
        "model_max_length": model_max_length,
        "padding_side": "right",
        "clean_up_tokenization_spaces": False,
    }
    tok = PreTrainedTokenizerFast(**kwargs)
    tok.chat_template = CHAT_TEMPLATE
    if out is not None:
        tok.save_pretrained(str(out))
    return tok
