"""Argument types the commands share: integers in ASCII digits, and output paths that are not empty.

``argparse``'s ``type=int`` takes whatever :class:`int` takes — ``"٣"`` (Arabic-Indic three),
``"1_000"``, ``" 7 "`` — and ``--out ""`` is the current folder. These types refuse both, with
argparse's usual ``error: argument --x: …`` and exit status 2.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable

__all__ = ["ascii_int", "non_empty_path"]

_INT = re.compile(r"[+-]?[0-9]{1,18}")


def ascii_int(minimum: int | None = None) -> Callable[[str], int]:
    """An argparse type: a decimal integer in ASCII digits (at most 18), optionally ``>= minimum``.

    Args:
        minimum: The smallest value accepted; ``None`` for no bound.
    """

    def parse(text: str) -> int:
        if not _INT.fullmatch(text):
            shown = text if len(text) <= 24 else text[:24] + "…"
            raise argparse.ArgumentTypeError(f"expected an integer in ASCII digits, got {shown!r}")
        value = int(text)
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value

    parse.__name__ = "integer"  # argparse names the type in its messages
    return parse


def non_empty_path(text: str) -> str:
    """An argparse type: a path that is not empty or blank (``--out ""`` would mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("is empty; name a file or folder")
    return text
