"""``safenet stl parse`` and ``safenet stl check``: the STL language from the shell."""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from safenet_core.cli.args import path_arg
from safenet_core.errors import TraceError
from safenet_core.inputs import display_name, iter_lines, loads, read_rest
from safenet_core.reward import RewardMachine, RewardResult
from safenet_core.stl import Style, parse, to_text

__all__ = ["load_traces", "register"]

_CHECK_EPILOG = """\
trace files:
  One JSON object mapping each signal to its values at steps 0..T-1, e.g.
      {"x": [0, 1, 1, 2], "y": [0, 0, 1, 1]}
  or JSON Lines, one such object per line (blank lines are skipped). Signals the formula does
  not use are ignored. Use - to read standard input. Values are finite numbers (no NaN,
  Infinity or 1e400); JSON Lines are checked one line at a time, each line at most 16 MiB;
  one object over several lines is read whole, at most 16 MiB.

output:
  For each trace: the verdict, robustness and reward, then every sub-constraint of the
  top-level conjunction with its verdict, robustness and where it fails (G) or which steps it
  searched (F, U). With --json, one object per trace and line:
      {"satisfied", "robustness", "reward", "constraints": [{"formula", "satisfied",
       "robustness", "first_violation", ...}]}
  Infinite robustness (an empty window) is written as "inf" / "-inf".

exit status: 0 whether or not the traces satisfy the formula, 2 on bad input.

examples:
  safenet stl check --formula "G[0,3](x <= 2) & F[1,3](x == 2)" --trace trace.json
  echo '{"x": [0, 1, 2, 2]}' | safenet stl check --formula "F[1,3](x = 2)" --trace - --json
"""


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``stl`` command group."""
    group = sub.add_parser(
        "stl",
        help="parse STL formulas and check traces against them",
        description="Parse Signal Temporal Logic formulas and check traces against them.",
    )
    group.set_defaults(group_parser=group)
    cmds = group.add_subparsers(dest="stl_command", metavar="COMMAND")

    p = cmds.add_parser(
        "parse",
        help="print a formula's canonical form",
        description=(
            "Parse a formula and print its canonical form. Accepts the paper's notation "
            "(∧ ∨ ¬ ⇒ ≤ ≥ ≠, G[a,b] F_[a,b] U) and ASCII (& && and | || or ! ~ not -> => "
            "<= >= != ==). On a syntax error, prints the position with a caret and exits 2."
        ),
        epilog='example: safenet stl parse "(A = 0) U (C != 0) & G[1,1](D = 0)"',
    )
    p.add_argument("text", help="the formula (quote it for the shell)")
    p.add_argument("--ascii", action="store_true", help="print ASCII operators instead of Unicode")
    p.set_defaults(func=_run_parse)

    c = cmds.add_parser(
        "check",
        help="check traces against a formula (verdict, robustness, reward)",
        description="Check one or more traces against a formula with the reward machine.",
        epilog=_CHECK_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    c.add_argument("--formula", required=True, help="the specification in STL")
    c.add_argument(
        "--trace", required=True, type=path_arg, help="JSON or JSON Lines trace file, or - for stdin"
    )
    c.add_argument("--json", action="store_true", help="one JSON object per trace instead of text")
    c.add_argument("--ascii", action="store_true", help="print formulas with ASCII operators")
    c.set_defaults(func=_run_check)


def _run_parse(args: argparse.Namespace) -> int:
    print(to_text(parse(args.text), "ascii" if args.ascii else "unicode"))
    return 0


def load_traces(path: str) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
    """Yield ``(line, trace)`` from a JSON or JSON Lines trace file; ``line`` is 1-based.

    JSON Lines are read and yielded one line at a time, so memory holds one trace whatever the
    file's length; a single object written over several lines is read whole, up to
    :data:`~safenet_core.inputs.MAX_DOCUMENT_BYTES`. Values become float64 arrays.

    Raises:
        TraceError: Naming the file, line and signal of any malformed value.
    """
    name = display_name(path)
    lines = iter_lines(path, error=TraceError, where=lambda n: f"{name} line {n}")
    for i, line in lines:
        if not line.strip():
            continue
        try:
            first = loads(line, where=f"{name} line {i}", error=TraceError)
        except TraceError:
            if not _opens_a_document(line):
                raise
            whole = loads(read_rest(line, lines, where=name, error=TraceError), where=name, error=TraceError)
            yield i, _validate(_not_a_list(whole, name), name, i)
            return
        yield i, _validate(_not_a_list(first, name), name, i)
        break
    else:
        raise TraceError(f"{name}: the file is empty")
    for i, line in lines:
        if line.strip():
            yield i, _validate(loads(line, where=f"{name} line {i}", error=TraceError), name, i)


def _opens_a_document(line: str) -> bool:
    """Whether a first line is the start of a JSON value that continues on the next lines."""
    text = line.rstrip()
    if not text.lstrip().startswith(("{", "[")):
        return False
    try:
        json.loads(text, parse_constant=float)
    except json.JSONDecodeError as e:
        return e.pos >= len(text)  # it stopped at the end of the line: the value is not finished
    except (ValueError, RecursionError):
        return False
    return False


def _not_a_list(obj: Any, name: str) -> Any:
    if isinstance(obj, list):
        raise TraceError(f"{name}: holds a JSON list; write one trace object per line (JSON Lines)")
    return obj


def _steps(n: int) -> str:
    return f"{n} step" if n == 1 else f"{n} steps"


def _validate(obj: Any, name: str, line: int) -> dict[str, np.ndarray]:
    where = f"{name} line {line}"
    if not isinstance(obj, dict):
        raise TraceError(
            f"{where}: expected an object mapping signal names to lists, got {type(obj).__name__}"
        )
    if not obj:
        raise TraceError(f"{where}: the trace has no signals")
    out: dict[str, np.ndarray] = {}
    length: tuple[str, int] | None = None
    for signal, values in obj.items():
        if not isinstance(values, list):
            raise TraceError(
                f"{where}: signal {signal!r} must be a list of numbers, got {type(values).__name__}"
            )
        if not set(map(type, values)) <= {int, float}:  # one C pass; bool is not int here
            step, v = next((k, v) for k, v in enumerate(values) if type(v) not in (int, float))
            raise TraceError(f"{where}: signal {signal!r} has a non-numeric value at step {step}: {v!r}")
        try:
            array = np.array(values, dtype=np.float64)
        except OverflowError:
            step = next(k for k, v in enumerate(values) if isinstance(v, int) and abs(v) > 10**308)
            raise TraceError(
                f"{where}: signal {signal!r} is out of range at step {step} (numbers must be finite)"
            ) from None
        if not np.isfinite(array).all():
            step = int(np.flatnonzero(~np.isfinite(array))[0])
            what = "NaN" if math.isnan(array[step]) else "infinite"
            raise TraceError(f"{where}: signal {signal!r} is {what} at step {step} (numbers must be finite)")
        if length is None:
            length = (signal, len(values))
        elif len(values) != length[1]:
            first, steps = length
            raise TraceError(
                f"{where}: signal {signal!r} has {_steps(len(values))} but {first!r} has {_steps(steps)}"
            )
        out[signal] = array
    return out


def _fmt(v: float) -> str:
    if math.isinf(v):
        return "+∞" if v > 0 else "-∞"
    return f"{v + 0.0:g}"  # + 0.0 turns -0 into 0


def _describe(result: RewardResult, machine: RewardMachine, line: int, style: Style) -> str:
    head = (
        "satisfied" if result.satisfied else f"VIOLATED ({len(result.violated)} of {len(result.constraints)})"
    )
    out = [f"trace at line {line}: {head}  robustness {_fmt(result.robustness)}  reward {result.reward:.4g}"]
    for c in result.constraints:
        text = to_text(machine.constraints[c.index], style)
        mark = "ok  " if c.satisfied else "FAIL"
        where = []
        if c.first_violation is not None:
            where.append(f"fails at step {c.first_violation}")
        if c.witness is not None:
            where.append(f"holds at step {c.witness}")
        if c.window is not None:
            where.append(f"searched steps {c.window[0]}..{c.window[1]}")
        elif not c.satisfied and c.first_violation is None:
            where.append("window lies past the end of the trace")
        detail = f"  ({', '.join(where)})" if where else ""
        out.append(f"  {mark} {text}  ρ={_fmt(c.robustness)}{detail}")
    return "\n".join(out)


def _run_check(args: argparse.Namespace) -> int:
    formula = parse(args.formula)
    machine = RewardMachine(formula)
    style: Style = "ascii" if args.ascii else "unicode"
    for line, trace in load_traces(args.trace):
        try:
            result = machine.score(trace)
        except TraceError as e:
            raise TraceError(f"{display_name(args.trace)} line {line}: {e}") from None
        if args.json:
            doc = result.to_json()
            for item, sub in zip(doc["constraints"], machine.constraints, strict=True):
                item["formula"] = to_text(sub, style)
            print(json.dumps(doc, ensure_ascii=False))
        else:
            print(_describe(result, machine, line, style))
    return 0
