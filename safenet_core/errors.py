"""The exceptions SafeNet raises on bad input.

Every error a user can cause derives from :class:`SafenetError`, so a caller (the CLI, the
workbench) catches one class and shows its message; anything else is a bug::

    SafenetError                 base; the message says what is wrong and where
    ├── ParseError               STL text that does not parse (line, column, caret)
    ├── FormulaError             a formula tree built with invalid parts (e.g. an interval b < a)
    ├── TraceError               a trace that cannot be evaluated (missing signal, NaN, ragged)
    ├── ConfigError              an invalid option value (names the option in backticks)
    │   ├── DataError            a bad line of an input file (its path and line as attributes)
    │   └── NotFoundError        a session, file or record that is not there
    ├── EditRefused              an edit the annotation rules do not allow (nothing changed)
    ├── StoreError               a save the disk refused (full, read-only): nothing was written
    └── MissingExtraError        an optional dependency is not installed (names the pip command)

All of them are also ``ValueError`` (``MissingExtraError`` is an ``ImportError``, ``StoreError`` an
``OSError``), so code written against the standard exceptions keeps working.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "DataError",
    "EditRefused",
    "FormulaError",
    "MissingExtraError",
    "NotFoundError",
    "ParseError",
    "SafenetError",
    "StoreError",
    "TraceError",
]


class SafenetError(Exception):
    """Base class of every error caused by user input."""


class FormulaError(SafenetError, ValueError):
    """A formula tree was built from invalid parts."""


class TraceError(SafenetError, ValueError):
    """A trace cannot be evaluated: a signal is missing, ragged, NaN or not numeric."""


class ConfigError(SafenetError, ValueError):
    """An option has an invalid value."""


class DataError(ConfigError):
    """A line of an input file is not what it must be; the message starts ``PATH:LINE:``.

    Attributes:
        path: The file, as the message names it.
        line: The 1-based line (``None``: the file as a whole).
    """

    def __init__(self, path: object, line: int | None, what: str) -> None:
        self.path = str(path)
        self.line = line
        super().__init__(f"{self.path}:{line}: {what}" if line is not None else f"{self.path}: {what}")


class NotFoundError(ConfigError):
    """A session, file or record the input names is not there."""


class EditRefused(SafenetError):
    """An edit the annotation rules do not allow (the message says why); the trajectory is unchanged."""


class StoreError(SafenetError, OSError):
    """A record could not be written (the disk is full, read-only, …); the store is unchanged."""


class MissingExtraError(SafenetError, ImportError):
    """An optional dependency is missing; the message names the ``pip install`` command."""


class ParseError(SafenetError, ValueError):
    """STL text that does not parse.

    Attributes:
        message: What is wrong, in one sentence.
        line: 1-based line of the problem.
        column: 1-based column of the problem.
        source: The full text that was parsed.
    """

    def __init__(self, message: str, *, line: int, column: int, source: str) -> None:
        self.message = message
        self.line = line
        self.column = column
        self.source = source
        super().__init__(self.render())

    def render(self) -> str:
        """The message, the offending source line and a caret under the problem."""
        # Lines are counted at "\n" only, as the parser counts them (splitlines() also splits at
        # \r, \x0b, \u2028, …, which would show the wrong line).
        lines = self.source.split("\n")
        text = lines[self.line - 1] if 0 < self.line <= len(lines) else ""
        gutter = f"{self.line} | "
        # Tabs would misplace the caret; show them as single spaces.
        shown = text.replace("\t", " ").rstrip("\r")
        column = self.column
        if len(shown) > _SHOWN:
            # A long line is shown as a window around the column, so the message stays short.
            start = max(0, min(column - 1 - _SHOWN // 2, len(shown) - _SHOWN))
            end = start + _SHOWN
            prefix, suffix = ("…" if start > 0 else ""), ("…" if end < len(shown) else "")
            shown = prefix + shown[start:end] + suffix
            column = column - start + len(prefix)
        caret = " " * (len(gutter) + column - 1) + "^"
        return f"line {self.line}, column {self.column}: {self.message}\n{gutter}{shown}\n{caret}"


# The most characters of a source line a ParseError shows.
_SHOWN = 100
