"""Progress lines: every long-running function (training, evaluation, reproduce) takes a ``log``.

``log`` is called with one finished line at a time; ``print`` (the default everywhere) shows
them, a list's ``append`` collects them in tests, and :func:`quiet` drops them.
"""

from __future__ import annotations

from collections.abc import Callable

__all__ = ["Log", "quiet"]

Log = Callable[[str], None]
"""Where progress lines go: called once per line, without a trailing newline."""


def quiet(line: str) -> None:
    """A :data:`Log` that drops every line."""
