"""Probe: every value option of every ``safenet`` command × 12 bad values — clean errors or tracebacks.

Walks the argument tree of :func:`safenet_core.cli.build_parser` (every subcommand, the
workbench's included, and every option or positional that takes a value) and, for each one,
runs :func:`safenet_core.cli.main` in-process with otherwise-minimal valid arguments and one bad
value: empty, a 300-character path (ENAMETOOLONG), a path under a file, ``/proc/self``, an
existing file, an existing folder, ``-1``, ``0``, 10⁴⁰⁰, ``nan``, ``inf`` and a non-UTF-8
string with control characters (a byte that is not UTF-8 reaches Python as a lone surrogate).

Outcomes per run: **clean** (exit 2 with an ``error: …`` line), **ran** (exit 0 or 1, or still
running when the per-call time limit stopped it: a value that happens to be valid may start a
real job, which the limit cuts short) and **traceback** (any exception other than ``SystemExit``
escaping ``main``, ``Traceback`` on stderr, or another exit status without ``error:``). Standard
output is strict UTF-8 and standard error ``backslashreplace``, as in a real process, so printing
a lone surrogate to standard output counts too. Fixtures (an environment file, plan files, a
trace, a session with a golden, a tiny dataset and, with the train extra, a ``micro`` model) are
built once in a temporary folder, which is also the current folder during the run.

Run::

    .venv/bin/python bench/probe_cli.py                 # 163 options × 12 values, 6-8 minutes on 2 cores
    .venv/bin/python bench/probe_cli.py --quick         # 5 path and byte values, about 2 minutes
    .venv/bin/python bench/probe_cli.py --json bench/results/probe_cli.json
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import json
import os
import platform
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# No model hub, and OpenMP that does not spin on the shared cores: set before anything imports torch.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "_support"))

from session_support import checked_record

from safenet_core.cli import build_parser
from safenet_core.cli import main as safenet

LIMIT_S = 3.0
QUICK_LIMIT_S = 1.5
QUICK_VALUES = ("long path", "under a file", "/proc/self", "existing file", "non-UTF-8 + control")


class _Limit(BaseException):
    """The per-call time limit (a BaseException, so no ``except Exception`` in a command swallows it)."""


def _alarm(_signum: int, _frame: object) -> None:
    raise _Limit


@dataclass(frozen=True)
class Option:
    """One value-taking argument of one command."""

    command: tuple[str, ...]
    flag: str  # "--out", or the positional's name
    positional: bool
    parser: argparse.ArgumentParser
    action: argparse.Action


def value_options(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()) -> Iterator[Option]:
    """Every argument that takes a value, over every subcommand of ``parser``."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, sub in a.choices.items():
                yield from value_options(sub, (*path, name))
        elif a.nargs == 0 or isinstance(a, argparse._HelpAction | argparse._VersionAction):
            continue
        elif path:
            flag = max(a.option_strings, key=len) if a.option_strings else a.dest
            yield Option(path, flag, not a.option_strings, parser, a)


@dataclass
class Fixtures:
    """Valid inputs for the minimal arguments, and a fresh name for each output."""

    tmp: Path
    counter: int = 0
    model: str | None = None
    notes: list[str] = field(default_factory=list)

    def fresh(self, what: str = "out") -> str:
        self.counter += 1
        return str(self.tmp / "fresh" / f"{what}-{self.counter}")

    def file(self) -> str:
        p = Path(self.fresh("file"))
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("x\n")
        return str(p)

    def folder(self) -> str:
        p = Path(self.fresh("dir"))
        p.mkdir(parents=True)
        return str(p)


def bad_values(fx: Fixtures) -> dict[str, Callable[[], str]]:
    """The 12 bad values, each made fresh per run (a run may write into or over one)."""
    return {
        "empty": lambda: "",
        "long path": lambda: str(fx.tmp / ("a" * 300)),
        "under a file": lambda: fx.file() + "/sub",
        "/proc/self": lambda: "/proc/self",
        "existing file": fx.file,
        "existing folder": fx.folder,
        "-1": lambda: "-1",
        "0": lambda: "0",
        "10**400": lambda: "1" + "0" * 400,
        "nan": lambda: "nan",
        "inf": lambda: "inf",
        "non-UTF-8 + control": lambda: "\udcff\x1b[2J\x07\r\nx",
    }


def make_fixtures(tmp: Path) -> Fixtures:
    """Environment, plan, trace and session files, a tiny dataset and (train extra) a micro model."""
    from safenet_core.annotation.sessions import Session
    from safenet_core.domains.common import dumps
    from safenet_core.prompts.blockworld import EXAMPLE_ENV as BW_ENV
    from safenet_core.tasks import get_task
    from safenet_core.tasks.entries import entry_from_env

    fx = Fixtures(tmp)
    (tmp / "envs.jsonl").write_text(dumps(BW_ENV.model_dump(mode="json")) + "\n")
    entry = entry_from_env(BW_ENV)
    steps = tuple(entry.suggest())
    answer = get_task(entry.task).render_answer(steps)
    rows = [{"env_id": BW_ENV.id, "source": s, "output": answer} for s in ("a", "b")]
    (tmp / "plans.jsonl").write_text("".join(dumps(r) + "\n" for r in rows))
    (tmp / "trace.json").write_text('{"x": [0, 1, 2], "y": [0, 0, 1]}\n')
    Session(tmp / "sessions", "s1").append(checked_record(entry, steps))
    (tmp / "records.jsonl").write_bytes(Session(tmp / "sessions", "s1").export_log())
    Session(tmp / "migrate-sessions", "m1", store="jsonl").append(checked_record(entry, steps))
    sizes = ["--n-sft", "2", "--n-dpo", "2", "--n-test", "2"]
    code, _ = _quiet(["data", "build", "--task", "blockworld", "--out", str(tmp / "data"), *sizes])
    if code != 0:
        raise SystemExit(f"cannot build the fixture dataset (exit {code})")
    if importlib.util.find_spec("torch") is not None and importlib.util.find_spec("transformers"):
        code, _ = _quiet(["model", "init", "--preset", "micro", "--out", str(tmp / "model")])
        if code == 0:
            fx.model = str(tmp / "model")
    if fx.model is None:
        fx.notes.append("no train extra: --model is a folder that holds no model")
        (tmp / "model").mkdir(exist_ok=True)
        fx.model = str(tmp / "model")
    (tmp / "empty.gguf").write_bytes(b"")
    return fx


def _quiet(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        return safenet(argv), err.getvalue()


def minimal(fx: Fixtures) -> dict[tuple[str, ...], list[tuple[str, str]]]:
    """Otherwise-minimal valid arguments per command: ``(flag, value)``, a positional as ``("", value)``."""
    from safenet_core.prompts.blockworld import EXAMPLE_ENV  # the environment of envs.jsonl

    t = fx.tmp
    model = fx.model or str(t / "model")
    return {
        ("workbench",): [
            ("--port", "0"),
            ("--data", str(t / "data")),
            ("--sessions-dir", str(t / "wb-sessions")),
        ],
        ("session", "list"): [("--sessions-dir", str(t / "sessions"))],
        ("session", "export"): [
            ("--session", "s1"),
            ("--out", "{fresh}"),
            ("--sessions-dir", str(t / "sessions")),
        ],
        ("session", "import"): [
            ("--session", "s2"),
            ("--file", str(t / "records.jsonl")),
            ("--sessions-dir", str(t / "import-sessions")),
        ],
        ("session", "migrate"): [("--session", "m1"), ("--sessions-dir", str(t / "migrate-sessions"))],
        ("stl", "parse"): [("text", "G[0,2](x <= 1)")],
        ("stl", "check"): [("--formula", "G[0,2](x <= 2)"), ("--trace", str(t / "trace.json"))],
        ("data", "build"): [
            ("--task", "blockworld"),
            ("--out", "{fresh}"),
            ("--n-sft", "1"),
            ("--n-dpo", "1"),
            ("--n-test", "1"),
        ],
        ("data", "schema"): [("model", "verdict")],
        ("plans", "score"): [("--envs", str(t / "envs.jsonl")), ("--plans", str(t / "plans.jsonl"))],
        ("plans", "compare"): [
            ("--envs", str(t / "envs.jsonl")),
            ("--plans", str(t / "plans.jsonl")),
            ("--a", "a"),
            ("--b", "b"),
        ],
        ("plans", "solve"): [("--envs", str(t / "envs.jsonl")), ("--out", "{fresh}")],
        ("plans", "figure"): [
            ("--envs", str(t / "envs.jsonl")),
            ("--plans", str(t / "plans.jsonl")),
            ("--env", EXAMPLE_ENV.id),
            ("--a", "a"),
            ("--b", "b"),
            ("--out", "{fresh}.svg"),
        ],
        ("model", "init"): [("--preset", "micro"), ("--out", "{fresh}")],
        ("model", "import"): [("--gguf", str(t / "empty.gguf")), ("--out", "{fresh}")],
        **{
            ("train", kind): [
                ("--data", str(t / "data" / f"{'dpo' if kind == 'dpo' else 'sft'}.jsonl")),
                ("--model", model),
                ("--out", "{fresh}"),
                ("--max-steps", "1"),
            ]
            for kind in ("sft", "dpo", "grpo")
        },
        ("train", "shield-sft"): [
            ("--envs", str(t / "envs.jsonl")),
            ("--model", model),
            ("--out", "{fresh}"),
            ("--samples", "1"),
            ("--max-steps", "1"),
        ],
        ("evaluate",): [("--envs", str(t / "envs.jsonl")), ("--out", "{fresh}")],
        ("loop",): [
            ("--export", str(t / "data")),
            ("--model", model),
            ("--out", "{fresh}"),
            ("--test", str(t / "envs.jsonl")),
            ("--max-steps", "1"),
        ],
        ("reproduce",): [("--task", "blockworld"), ("--preset", "micro"), ("--out", "{fresh}")],
    }


def _data_task(flag: str) -> str | None:
    """For ``data build``: a task that has the option (options of one task only apply to it)."""
    from safenet_core.cli._flags import field_types
    from safenet_core.tasks import tasks

    name = flag.removeprefix("--").replace("-", "_")
    for task in tasks().values():
        if name in field_types(task.data_config):
            return task.name
    return None


def argv_for(opt: Option, value: str, fx: Fixtures, base: list[tuple[str, str]]) -> list[str]:
    """The command line: the minimal arguments with ``opt`` set to ``value`` (and rivals dropped)."""
    rivals = {
        s
        for g in opt.parser._mutually_exclusive_groups
        if opt.action in g._group_actions
        for a in g._group_actions
        for s in a.option_strings
    }
    args: list[str] = list(opt.command)
    positional: list[str] = []
    for flag, v in base:
        if flag == opt.flag or flag in rivals:
            continue
        if opt.command == ("data", "build") and flag == "--task":
            v = _data_task(opt.flag) or v
        v = fx.fresh() + v.removeprefix("{fresh}") if v.startswith("{fresh}") else v  # {fresh}.svg: a suffix
        if flag in ("text", "model"):
            positional.append(v)
        else:
            args.append(f"{flag}={v}")
    if opt.positional:
        positional = [value]
    else:
        args.append(f"{opt.flag}={value}")
    return args + (["--", *positional] if positional else [])


def run_one(argv: list[str], limit_s: float) -> tuple[str, str]:
    """``(outcome, detail)`` of one in-process run: clean, ran or traceback."""
    out_bytes, err_bytes = io.BytesIO(), io.BytesIO()
    out = io.TextIOWrapper(out_bytes, encoding="utf-8", errors="strict")
    err = io.TextIOWrapper(err_bytes, encoding="utf-8", errors="backslashreplace")
    old_stdin = sys.stdin
    sys.stdin = io.StringIO("")
    code: int | None = None
    # An exception that ends a thread (a server's) is a traceback too, even when the command
    # then waits (as a server does) until the limit stops it.
    in_threads: list[threading.ExceptHookArgs] = []
    old_hook, threading.excepthook = threading.excepthook, in_threads.append
    # Repeating every 0.5 s after the limit: a signal that lands in a finalizer is only printed
    # ("Exception ignored in …"), so it fires again until it stops the command.
    signal.setitimer(signal.ITIMER_REAL, limit_s, 0.5)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = safenet(argv)
            except SystemExit as e:  # argparse
                code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
            finally:
                with contextlib.suppress(Exception):
                    out.flush()
                    err.flush()
    except _Limit:
        if not in_threads:
            return "ran", f"still running after {limit_s:g} s"
    except BaseException as e:  # counting them is the point
        signal.setitimer(signal.ITIMER_REAL, 0)
        tb = "".join(traceback.format_exception(e)[-3:])
        return "traceback", f"{type(e).__name__}: {str(e)[:200]}\n{tb}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        sys.stdin = old_stdin
        threading.excepthook = old_hook
    if in_threads:
        first = in_threads[0]
        name = first.thread.name if first.thread is not None else "a thread"
        return "traceback", f"in {name}: {first.exc_type.__name__}: {str(first.exc_value)[:200]}"
    text = err_bytes.getvalue().decode("utf-8", "replace")
    if "_Limit" in text:  # the limit fired where Python ignores exceptions: the run was cut short
        return "ran", f"stopped by the {limit_s:g} s limit"
    if "Traceback (most recent call last)" in text:
        return "traceback", text[-600:]
    if code == 2 and "error:" in text:
        line = next(ln for ln in text.splitlines() if "error:" in ln)
        return "clean", line[:240]
    if code in (0, 1):
        return "ran", f"exit {code}"
    return "traceback", f"exit {code} without `error:`: {text[-300:]}"


@dataclass
class Tally:
    """Outcomes of one command."""

    options: int = 0
    tried: int = 0
    clean: int = 0
    ran: int = 0
    tracebacks: list[dict[str, str]] = field(default_factory=list)
    seconds: float = 0.0


def _shown(argv: list[str], tmp: Path) -> str:
    """An argv line for the report: the temporary folder as TMP, long values shortened."""

    def one(a: str) -> str:
        a = a.replace(str(tmp), "TMP")
        if len(a) > 60:
            a = a[:40] + f"…({len(a)} chars)"
        return a.encode("unicode_escape").decode("ascii") if not a.isprintable() else a

    return "safenet " + " ".join(one(a) for a in argv)


def _warm_imports() -> None:
    """Import the heavy libraries now: a time limit firing inside a first ``import torch`` would
    leave it half-imported and turn every later run into a spurious traceback."""
    for name in ("torch", "transformers", "peft", "trl", "datasets", "matplotlib.pyplot", "viser"):
        if importlib.util.find_spec(name.split(".")[0]) is not None:
            with contextlib.suppress(Exception):
                importlib.import_module(name)
    with contextlib.suppress(Exception):
        importlib.import_module("workbench.server")


def probe(quick: bool, only: str | None = None) -> dict[str, Any]:
    """Run every option × bad value and tally the outcomes per command."""
    limit = QUICK_LIMIT_S if quick else LIMIT_S
    _warm_imports()
    tallies: dict[str, Tally] = {}
    with tempfile.TemporaryDirectory(prefix="probe_cli-") as tmpdir:
        tmp = Path(tmpdir)
        cwd = os.getcwd()
        os.chdir(tmp)  # relative values ("0", "-1") land here
        try:
            fx = make_fixtures(tmp)
            base = minimal(fx)
            values = bad_values(fx)
            if quick:
                values = {k: v for k, v in values.items() if k in QUICK_VALUES}
            options = list(value_options(build_parser()))
            missing = sorted({" ".join(o.command) for o in options} - {" ".join(c) for c in base})
            if missing:
                raise SystemExit(f"no minimal arguments for: {', '.join(missing)}")
            seen: set[tuple[str, str]] = set()
            for opt in options:
                name = " ".join(opt.command)
                if only and not name.startswith(only):
                    continue
                # --quick: `train sft|dpo|grpo|shield-sft` share their flags (one function adds them all);
                # each shared flag is probed in the first of them only.
                shared = (opt.command[0], opt.flag)
                if quick and opt.command[0] == "train" and shared in seen:
                    continue
                seen.add(shared)
                t = tallies.setdefault(name, Tally())
                t.options += 1
                for label, make in values.items():
                    argv = argv_for(opt, make(), fx, base[opt.command])
                    start = time.perf_counter()
                    outcome, detail = run_one(argv, limit)
                    t.seconds += time.perf_counter() - start
                    t.tried += 1
                    if outcome == "clean":
                        t.clean += 1
                    elif outcome == "ran":
                        t.ran += 1
                    else:
                        t.tracebacks.append(
                            {"option": opt.flag, "value": label, "argv": _shown(argv, tmp), "detail": detail}
                        )
                shutil.rmtree(tmp / "fresh", ignore_errors=True)
        finally:
            os.chdir(cwd)
    return {"tallies": tallies, "limit_s": limit, "notes": fx.notes}


def main(argv: list[str] | None = None) -> int:
    """Run the probe and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="5 values (the paths and the non-UTF-8 one), a train flag once, a 1.5 s limit",
    )
    parser.add_argument("--only", metavar="COMMAND", help="only commands starting with this, e.g. 'plans'")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    previous = signal.signal(signal.SIGALRM, _alarm)
    print(f"python {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}")
    start = time.perf_counter()
    try:
        result = probe(args.quick, args.only)
    finally:
        signal.signal(signal.SIGALRM, previous)
    took = time.perf_counter() - start
    tallies: dict[str, Tally] = result["tallies"]
    print(f"\n{'command':<16} {'options':>7} {'runs':>6} {'clean':>6} {'ran':>5} {'traceback':>9} {'s':>6}")
    for name, t in tallies.items():
        print(
            f"{name:<16} {t.options:>7} {t.tried:>6} {t.clean:>6} {t.ran:>5} {len(t.tracebacks):>9} "
            f"{t.seconds:>6.1f}"
        )
    total = {
        "commands": len(tallies),
        "options": sum(t.options for t in tallies.values()),
        "tried": sum(t.tried for t in tallies.values()),
        "clean": sum(t.clean for t in tallies.values()),
        "ran": sum(t.ran for t in tallies.values()),
        "tracebacks": sum(len(t.tracebacks) for t in tallies.values()),
    }
    print(
        f"{'all':<16} {total['options']:>7} {total['tried']:>6} {total['clean']:>6} {total['ran']:>5} "
        f"{total['tracebacks']:>9} {took:>6.1f}"
    )
    for note in result["notes"]:
        print(f"note: {note}")
    for t in tallies.values():
        for tb in t.tracebacks:
            print(f"\nTRACEBACK ({tb['value']}) {tb['argv']}\n  {tb['detail'].splitlines()[0]}")
    ok = total["tracebacks"] == 0
    print(f"\n  {'PASS' if ok else 'FAIL'} tracebacks: {total['tracebacks']} (target 0)")
    if args.json:
        doc = {
            "quick": args.quick,
            "date": time.strftime("%Y-%m-%d"),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "limit_s": result["limit_s"],
            "seconds": round(took, 1),
            "values": list(QUICK_VALUES if args.quick else bad_values(Fixtures(Path("."))).keys()),
            "total": total,
            "tallies": {
                name: {
                    "options": t.options,
                    "tried": t.tried,
                    "clean": t.clean,
                    "ran": t.ran,
                    "seconds": round(t.seconds, 1),
                    "tracebacks": t.tracebacks,
                }
                for name, t in tallies.items()
            },
            "notes": result["notes"],
        }
        Path(args.json).write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
