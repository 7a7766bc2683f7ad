"""The ``safenet`` command line.

Each command group lives in its own module with a ``register(subparsers)`` function that adds
its parsers and sets ``func`` (a callable taking the parsed namespace and returning an exit
code). :func:`main` parses, runs, and turns every :class:`~safenet_core.errors.SafenetError`
into a one-line message on stderr with exit status 2 — never a traceback.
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


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad input)."""
    # Before anything imports torch: OpenMP's default busy-wait slows 2-core machines ~7x.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    parser = build_parser()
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
