"""The ``safenet`` command line.

Each command group lives in its own module with a ``register(subparsers)`` function that adds
its parsers and sets ``func`` (a callable taking the parsed namespace and returning an exit
code). :func:`main` parses, runs, and turns every :class:`~safenet_core.errors.SafenetError`
into a one-line message on stderr with exit status 2 — never a traceback. Arguments must be
UTF-8 text (the commands write them into UTF-8 files and messages; a byte that is not UTF-8
reaches Python as a lone surrogate, which cannot be written); an :class:`OSError` no command
turned into a message of its own still ends in one line naming the file and the reason.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from safenet_core import __version__
from safenet_core.errors import SafenetError

__all__ = ["build_parser", "main"]

# Command-group modules, in the order `safenet --help` lists them, after the groups other
# packages add through the `safenet.commands` entry points (the workbench's `safenet workbench`).
_GROUPS = ("session", "demo", "stl", "data", "plans", "model", "train", "evaluate", "loop", "reproduce")
ENTRY_POINT_GROUP = "safenet.commands"


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every command group registered."""
    import importlib

    parser = argparse.ArgumentParser(
        prog="safenet",
        description=(
            "SafeNet: check robot plans against Signal Temporal Logic with a reward machine, "
            "build SFT/DPO datasets, and measure how often a model plans safely."
        ),
        epilog="Run `safenet COMMAND --help` for the options of each command.",
    )
    parser.add_argument("--version", action="version", version=f"safenet {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    from importlib.metadata import entry_points

    # Each entry point names a `register(subparsers)` function, like the modules below.
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        ep.load()(sub)
    for name in _GROUPS:
        importlib.import_module(f"safenet_core.cli.{name}").register(sub)
    return parser


def _not_utf8(argv: Sequence[str]) -> str | None:
    """The message for the first argument that is not UTF-8 text, naming its option; else ``None``."""
    for i, arg in enumerate(argv):
        try:
            arg.encode("utf-8")
        except UnicodeEncodeError as e:
            if arg.startswith("--") and "=" in arg and e.start > arg.index("="):
                name = f"argument {arg.split('=', 1)[0]}"
            elif i > 0 and argv[i - 1].startswith("-") and "=" not in argv[i - 1]:
                name = f"argument {argv[i - 1]}"
            else:
                name = f"argument {i + 1}"
            return (
                f"{name}: not UTF-8 text (character {e.start + 1} is a byte that is not UTF-8); "
                "SafeNet writes its arguments into UTF-8 files and messages: rename the file or "
                "give the value in UTF-8"
            )
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad input)."""
    # Before anything imports torch: OpenMP's default busy-wait slows 2-core machines ~7x.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    parser = build_parser()
    bad = _not_utf8(sys.argv[1:] if argv is None else argv)
    if bad is not None:
        parser.error(bad)
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        # `safenet` or `safenet stl` alone: show what there is to run.
        (getattr(args, "group_parser", None) or parser).print_help()
        return 2
    try:
        return int(func(args))
    except SafenetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `safenet ... | head`
        return 0
    except OSError as e:  # the last safety net: a file the command did not check first
        where = e.filename if e.filename is not None else "a file"
        print(f"error: cannot use {where}: {e.strerror or e}", file=sys.stderr)
        return 2
