"""Command-line flags derived from a config dataclass: one source of truth per option.

A field ``n_sft: int = 512`` becomes ``--n-sft N`` with its help read from the class docstring's
``Attributes:`` section (Google style) and its default shown from the field. Every flag defaults
to ``None``, so the command knows which options the user gave (:func:`given_options`) and the
dataclass supplies the rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from typing import TYPE_CHECKING, Any, Literal, Union, get_args, get_origin

from safenet_core.cli.args import ascii_int, finite_float, path_arg

if TYPE_CHECKING:
    from safenet_core.training.config import TrainConfig

__all__ = ["add_config_flags", "add_flag", "attribute_help", "field_default", "field_types", "given_options"]

_ATTR = re.compile(r"^\s{4,8}(\w+):\s*(.*)$")


def attribute_help(cls: type) -> dict[str, str]:
    """The ``Attributes:`` entries of a class docstring, by name (continuation lines joined)."""
    doc = cls.__doc__ or ""
    out: dict[str, str] = {}
    inside = False
    current: str | None = None
    for line in doc.splitlines():
        if line.strip() == "Attributes:":
            inside = True
            continue
        if not inside:
            continue
        if not line.strip():
            current = None
            continue
        m = _ATTR.match(line)
        if m and len(line) - len(line.lstrip()) <= 8 and (current is None or not line.startswith(" " * 12)):
            current = m.group(1)
            out[current] = m.group(2).strip()
        elif current is not None:
            out[current] += " " + line.strip()
        else:
            break
    return out


def _scalar(tp: Any) -> Any:
    if get_origin(tp) in (Union, types.UnionType):
        tp = next(a for a in get_args(tp) if a is not type(None))
    return tp


def add_flag(parser: argparse.ArgumentParser | Any, name: str, tp: Any, help_: str) -> None:
    """Add ``--name`` for a field of type ``tp`` (bool: a switch; Literal: choices; int: >= 0).

    Args:
        parser: A parser or argument group.
        name: The field name (``n_sft`` gives ``--n-sft``).
        tp: The field's type.
        help_: The help text, default included.
    """
    flag = "--" + name.replace("_", "-")
    tp = _scalar(tp)
    if tp is bool:
        parser.add_argument(flag, action="store_true", default=None, help=help_)
    elif get_origin(tp) is Literal:
        parser.add_argument(flag, choices=get_args(tp), default=None, help=help_)
    elif tp is int:
        parser.add_argument(flag, type=ascii_int(0), default=None, metavar="N", help=help_)
    else:
        parser.add_argument(flag, type=tp, default=None, help=help_)


def field_types(cls: type) -> dict[str, Any]:
    """Each field of a dataclass with its (resolved) type."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def field_default(cls: type, name: str) -> Any:
    """A dataclass field's default (``None`` when it has none)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return None if f.default is dataclasses.MISSING else f.default
    raise KeyError(name)


def given_options(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of ``cls`` the user gave on the command line (flags left out are ``None``)."""
    return {
        f.name: getattr(args, f.name)
        for f in dataclasses.fields(cls)
        if getattr(args, f.name, None) is not None
    }


def add_config_flags(p: argparse.ArgumentParser, cls: type[TrainConfig], skip: tuple[str, ...] = ()) -> None:
    """Add a flag for every field of a training config (``skip``: fields the command sets itself).

    Paths (``data``, ``model``, ``out``, ``envs``) take a path; a bool is a ``--x/--no-x`` switch; a
    tuple is comma-separated; numbers are checked as they are read. Every flag defaults to ``None``.
    """
    hints = {f.name: f for f in dataclasses.fields(cls) if f.name not in skip}
    types_ = typing.get_type_hints(cls)
    for name, f in hints.items():
        flag = "--" + name.replace("_", "-")
        tp = _scalar(types_[name])
        default = f.default
        shown = ",".join(default) if isinstance(default, tuple) else default
        help_ = f.metadata.get("help", "")
        if name in ("data", "model", "out"):
            p.add_argument(
                flag, type=path_arg, default=None, metavar=name.upper(), help=help_ + " (required)"
            )
        elif name == "envs":  # GRPO's environment files, separated by commas
            p.add_argument(flag, type=path_arg, default=None, help=f"{help_} (default {shown})")
        elif tp is bool:
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=None, help=help_)
        elif get_origin(tp) is tuple:
            p.add_argument(flag, default=None, metavar="A,B,…", help=f"{help_} (default {shown})")
        elif tp is int:  # ASCII digits, at most 18 (10**400 is refused here, ranges by the config)
            p.add_argument(
                flag, type=ascii_int(), default=None, metavar="N", help=f"{help_} (default {shown})"
            )
        elif tp is float:
            p.add_argument(flag, type=finite_float, default=None, help=f"{help_} (default {shown})")
        else:
            p.add_argument(flag, type=tp, default=None, help=f"{help_} (default {shown})")
