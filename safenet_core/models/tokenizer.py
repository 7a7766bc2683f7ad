"""A tokenizer built locally from the task vocabulary (no download).

Every block label, every coordinate or time step below 100, every map cell ``(x,y)`` with
coordinates below :data:`CELL_LIMIT`, every tag of the prompts (``<bag>``, ``</path>``, …) and
every STL symbol is one token, so a small model copies a label, a number or a whole cell in one
step instead of spelling it (a path of T steps is T tokens). Other text falls back to one token
per character (``<unk>`` for characters outside the vocabulary). The decoder concatenates tokens
as they are, so decoding reproduces the text exactly, spaces included. ``</s>`` is a single
special token, as TRL needs when it appends the EOS string to plain-text rows.
"""

from __future__ import annotations

import itertools
import string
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
    "TAG_NAMES",
    "build_tokenizer",
    "cell_token",
    "uses_chat_template",
    "vocabulary",
]

SPECIAL_TOKENS = ("<pad>", "<s>", "</s>", "<unk>", "<|system|>", "<|user|>", "<|assistant|>")
# Tag names used by the prompts of both tasks (all augmentation variants) and read by the parsers.
TAG_NAMES = (
    "bag",
    "sack",
    "container",
    "pack",
    "stl",
    "rules",
    "constraints",
    "sequence",
    "answer",
    "output",
    "notation",
    "example",
    "map",
    "goal",
    "obstacles",
    "path",
    "trajectory",
    "starting_point",
    "kickoff_point",
    "onset",
    "base",
    "birthplace",
    "size",
    "start",
    "steps",
)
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


def vocabulary() -> list[str]:
    """The token strings, in id order: special tokens, tags, numbers 0-99, cells, then single characters."""
    tags = [f"<{t}>" for t in TAG_NAMES] + [f"</{t}>" for t in TAG_NAMES]
    numbers = [str(i) for i in range(100)] + [f"0{i}" for i in range(10)]
    cells = [cell_token(x, y) for x in range(CELL_LIMIT) for y in range(CELL_LIMIT)]
    chars = [c for c in string.printable if c not in "\x0b\x0c\r"] + list(_SYMBOLS)
    seen: dict[str, None] = {}
    for tok in itertools.chain(SPECIAL_TOKENS, tags, numbers, cells, chars):
        seen.setdefault(tok, None)
    return list(seen)


def _pattern() -> str:
    tags = "|".join(sorted(TAG_NAMES, key=len, reverse=True))
    # A coordinate below CELL_LIMIT without a leading zero (the cells in the vocabulary).
    coord = "|".join(str(i) for i in range(CELL_LIMIT - 1, -1, -1))
    # Tags first (ordered alternation), then cells, then numbers in chunks of at most two digits,
    # then any char.
    return rf"</?(?:{tags})>|\((?:{coord}),(?:{coord})\)|\d{{1,2}}|[\s\S]"


def build_tokenizer(
    out: str | Path | None = None, *, model_max_length: int = 2048
) -> PreTrainedTokenizerFast:
    """Build the task tokenizer; save it with ``save_pretrained`` when ``out`` is given.

    Args:
        out: Folder to save to (``AutoTokenizer.from_pretrained(out)`` loads it back).
        model_max_length: The longest sequence the model accepts.
    """
    require_train_extra("tokenizers", "transformers")
    from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {tok: i for i, tok in enumerate(vocabulary())}
    backend = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.Split(Regex(_pattern()), behavior="isolated")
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
