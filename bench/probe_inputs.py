"""Probe: bad inputs to every headless command — clean errors, tracebacks and the longest stall.

Feeds seeded random and hand-picked hostile inputs to ``safenet stl parse``, ``stl check``,
``plans score``, ``plans solve`` and ``data build`` in-process (``safenet_core.cli.main``), and
counts per command: inputs tried, accepted (exit 0/1), clean errors (exit 2 with ``error: …``),
tracebacks (any other exception) and hangs (over 20 s). Every input is at most 1 MiB, except one
reported on its own line (300,000 plan rows for environments that do not exist, 16 MB).

The targets of issue 10 (0 tracebacks; no single input ≤ 1 MiB stalls more than 1 s) are printed
as PASS/FAIL lines; they never change the exit status. Peak memory is the process's high-water
mark (``ru_maxrss``) over the whole run.

Run::

    .venv/bin/python bench/probe_inputs.py            # about 4,500 inputs, a few minutes on 2 cores
    .venv/bin/python bench/probe_inputs.py --quick    # a few hundred, seconds
    .venv/bin/python bench/probe_inputs.py --json probe.json
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import random
import resource
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from safenet_core.cli import main as safenet
from safenet_core.domains.common import dumps
from safenet_core.prompts.blockworld import EXAMPLE_ENV as BW_ENV
from safenet_core.prompts.pathplanning import EXAMPLE_ENV as PP_ENV

STALL_TARGET_S = 1.0
HANG_S = 20
MIB = 1 << 20

_STL_BITS = [
    *"()[],&|!~-><=GFXUxy0123456789. \n_:∞¬∧∨⇒≤≥≠",
    "\u0663",
    "\uff13",
    " U ",
    " -> ",
    "G[0,2]",
    "true",
]
_JSON_BITS = [
    '{"x": [',
    "]",
    "}",
    "[",
    "{",
    ",",
    "0",
    "1",
    "-2.5",
    "1e400",
    "NaN",
    "Infinity",
    '"a"',
    "true",
    "null",
    ":",
    '"x"',
    '"y"',
    "\n",
    " ",
    "\u0663",
    "9" * 400,
    "1" * 5001,
]


@dataclass
class Tally:
    """Outcomes of one command's inputs."""

    tried: int = 0
    accepted: int = 0
    clean: int = 0
    tracebacks: list[str] = field(default_factory=list)
    hangs: list[str] = field(default_factory=list)
    slowest: tuple[float, str] = (0.0, "")


class _Hang(Exception):
    pass


def _alarm(_signum: int, _frame: object) -> None:
    raise _Hang


def run_one(argv: list[str], stdin: str | None = None) -> tuple[str, float, str]:
    """``(outcome, seconds, detail)`` of one in-process run; outcome is accepted/clean/traceback/hang."""
    out, err = io.StringIO(), io.StringIO()
    old_stdin = sys.stdin
    if stdin is not None:
        sys.stdin = io.StringIO(stdin)
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    start = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = safenet(argv)
            except SystemExit as e:  # argparse
                code = int(e.code or 0)
    except _Hang:
        return "hang", time.perf_counter() - start, ""
    except BaseException as e:  # counting them is the point
        return (
            "traceback",
            time.perf_counter() - start,
            f"{type(e).__name__}: {str(e)[:120]}\n" + "".join(traceback.format_exception(e)[-3:]),
        )
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        sys.stdin = old_stdin
    took = time.perf_counter() - start
    text = err.getvalue()
    if "Traceback" in text:
        return "traceback", took, text[-400:]
    if code == 2 and "error:" in text:
        return "clean", took, text.splitlines()[0][:160] if text else ""
    if code in (0, 1):
        return "accepted", took, ""
    return "traceback", took, f"exit {code} without `error:`: {text[:200]}"


def _soup(rng: random.Random, bits: list[str], n: int) -> str:
    return "".join(rng.choice(bits) for _ in range(rng.randint(0, n)))


def stl_parse_inputs(rng: random.Random, n: int) -> Iterator[tuple[str, list[str]]]:
    """Random token soups, then deep, long and non-ASCII formulas."""
    for i in range(n):
        yield f"soup {i}", ["stl", "parse", "--", _soup(rng, _STL_BITS, 60)]
    for k in (200, 1000, 100_000, 500_000):
        yield f"{k} nested parentheses", ["stl", "parse", "(" * k + "x = 0" + ")" * k]
        yield f"{k} nested operators", ["stl", "parse", "!" * k + "x = 0"]
        yield f"{k} until chain", ["stl", "parse", "x = 0 U " * (k // 8) + "x = 0"]
    yield "1 MiB conjunction", ["stl", "parse", "x = 0 & " * (MIB // 8) + "x = 0"]
    yield "5,001-digit bound", ["stl", "parse", "G[0," + "9" * 5001 + "](x = 0)"]
    yield "1 MiB number", ["stl", "parse", "x = " + "9" * MIB]
    yield "Arabic-Indic digit", ["stl", "parse", "x = \u0663"]


def trace_inputs(rng: random.Random, n: int, tmp: Path) -> Iterator[tuple[str, list[str], str | None]]:
    """Trace files: random JSON soups, hostile numbers and shapes, /dev/zero and standard input."""
    formula = "G[0,3](x <= 2) & F[1,3](y = 1)"

    def file(name: str, text: str) -> str:
        p = tmp / name
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
        return str(p)

    for i in range(n):
        text = _soup(rng, _JSON_BITS, 40)
        yield f"soup {i}", ["stl", "check", "--formula", formula, "--trace", file("t.jsonl", text)], None
    hostile = {
        "1e400": '{"x": [0, 1e400], "y": [1, 1]}',
        "10^400 integer": '{"x": [0, 1' + "0" * 400 + '], "y": [1, 1]}',
        "5,001-digit integer": '{"x": [' + "1" * 5001 + '], "y": [1]}',
        "100,000-deep JSON": "[" * 100_000 + "]" * 100_000,
        "NaN": '{"x": [NaN], "y": [1]}',
        "1 MiB trace": json.dumps({"x": [1] * (MIB // 6), "y": [1] * (MIB // 6)}),
        "multi-line object": '{\n "x": [0, 1],\n "y": [1, 1]\n}\n',
        "broken multi-line": '{\n "x": [0, 1\n',
        "a list": '[{"x": [1], "y": [1]}]',
        "bad UTF-8": "\udcff\udcfe",
    }
    for name, text in hostile.items():
        yield name, ["stl", "check", "--formula", formula, "--trace", file("h.jsonl", text)], None
    if Path("/dev/zero").exists():
        yield "/dev/zero", ["stl", "check", "--formula", formula, "--trace", "/dev/zero"], None
    yield "stdin 1e400", ["stl", "check", "--formula", formula, "--trace", "-"], '{"x": [1e400], "y": [1]}'
    yield "missing file", ["stl", "check", "--formula", formula, "--trace", str(tmp / "nope")], None
    yield "a folder", ["stl", "check", "--formula", formula, "--trace", str(tmp)], None


def plans_inputs(rng: random.Random, n: int, tmp: Path) -> Iterator[tuple[str, list[str]]]:
    """Environment and plan files for ``plans solve`` and ``plans score``: mutated fields and rows."""
    envs_ok = tmp / "envs_ok.jsonl"
    envs_ok.write_text(
        dumps(BW_ENV.model_dump(mode="json")) + "\n" + dumps(PP_ENV.model_dump(mode="json")) + "\n"
    )
    base = PP_ENV.model_dump(mode="json")
    base.pop("id")
    values: list[Any] = [10**9, -1, 10**400, "7", "\u0663", True, None, 1e300, [], [[1, 1]] * 5000, "x" * 100]
    for i in range(n):
        env = {**base, rng.choice(sorted(base)): rng.choice(values)}
        text = dumps(env) if rng.random() < 0.7 else _soup(rng, _JSON_BITS, 40)
        p = tmp / "envs.jsonl"
        p.write_text(text + "\n", encoding="utf-8", errors="surrogatepass")
        yield f"env {i}", ["plans", "solve", "--envs", str(p), "--out", str(tmp / "o.jsonl")]
    answers = ["<sequence>[M, C, E]</sequence>", "<path>[(0, 0)]</path>", "<" + " " * 16_000, "x"]
    ids: list[Any] = [BW_ENV.id, PP_ENV.id, "bw-nope", 7, "7" * 5001]
    for i in range(n):
        rows = []
        for _ in range(rng.randint(0, 4)):
            if rng.random() < 0.7:
                rows.append(dumps({"env_id": rng.choice(ids), "source": "m", "output": rng.choice(answers)}))
            else:
                rows.append(_soup(rng, _JSON_BITS, 30))
        p = tmp / "plans.jsonl"
        p.write_text("\n".join(rows), encoding="utf-8", errors="surrogatepass")
        yield f"plans {i}", ["plans", "score", "--envs", str(envs_ok), "--plans", str(p)]
    big = {
        "1 MiB '<' + spaces answer": "<" + " " * (MIB - 64),
        "1 MiB '< / ' answer": "< / " * (MIB // 4 - 16),
        "1 MiB unpaired closes": "</sequence>" * (MIB // 11 - 8),
        "1 MiB path answer": "<path>[" + ", ".join(["(0, 0)"] * (MIB // 8)) + "]</path>",
    }
    for name, output in big.items():
        p = tmp / "big.jsonl"
        p.write_text(
            dumps({"env_id": BW_ENV.id if "path" not in name else PP_ENV.id, "output": output}) + "\n"
        )
        yield name, ["plans", "score", "--envs", str(envs_ok), "--plans", str(p)]
    huge = {**base, "t_g": 10**9, "hi": 10**9}
    (tmp / "huge.jsonl").write_text(dumps(huge) + "\n")
    yield (
        "178-byte env, t_g = 10^9",
        ["plans", "solve", "--envs", str(tmp / "huge.jsonl"), "--out", str(tmp / "o")],
    )
    if Path("/dev/zero").exists():
        yield "/dev/zero envs", ["plans", "solve", "--envs", "/dev/zero", "--out", str(tmp / "o.jsonl")]
    yield "--out ''", ["plans", "solve", "--envs", str(envs_ok), "--out", ""]


def data_inputs(rng: random.Random, n: int, tmp: Path) -> Iterator[tuple[str, list[str]]]:
    """``data build`` arguments: seeds, sizes and output folders, valid and not."""
    flags = ["--seed", "--n-sft", "--min-blocks", "--max-blocks", "--dpo-invalid", "--sft-variants", "--out"]
    values = ["-1", "\u0663", "1_000", "9" * 5001, "", " ", "0", "3", "12", "1e3", "-0"]
    for i in range(n):
        flag, value = rng.choice(flags), rng.choice(values)
        args = {"--out": str(tmp / "d"), "--n-sft": "0", "--n-dpo": "0", "--n-test": "1"}
        args[flag] = value if flag != "--out" or not value.strip() else str(tmp / value)
        yield (
            f"{flag}={value[:12]!r} ({i})",
            ["data", "build", "--task", "blockworld", *[f"{k}={v}" for k, v in args.items()]],
        )


def probe(quick: bool) -> dict[str, Any]:
    """Run every input and tally the outcomes per command."""
    rng = random.Random(0)
    k = 40 if quick else 800
    tallies: dict[str, Tally] = {}
    extra: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        cwd = os.getcwd()
        os.chdir(tmp)  # so that a `--out ""` that slipped through would be seen here
        try:
            groups: list[tuple[str, Callable[[], Iterator[tuple[Any, ...]]]]] = [
                ("stl parse", lambda: ((d, a, None) for d, a in stl_parse_inputs(rng, 3 * k))),
                ("stl check", lambda: trace_inputs(rng, k, tmp)),
                ("plans solve/score", lambda: ((d, a, None) for d, a in plans_inputs(rng, k, tmp))),
                ("data build", lambda: ((d, a, None) for d, a in data_inputs(rng, k // 8, tmp))),
            ]
            for name, inputs in groups:
                t = tallies.setdefault(name, Tally())
                for desc, argv, stdin in inputs():
                    outcome, took, detail = run_one(argv, stdin)
                    t.tried += 1
                    if outcome == "accepted":
                        t.accepted += 1
                    elif outcome == "clean":
                        t.clean += 1
                    elif outcome == "hang":
                        t.hangs.append(desc)
                    else:
                        t.tracebacks.append(f"{desc}: {detail}")
                    if took > t.slowest[0]:
                        t.slowest = (took, desc)
            # Over 1 MiB, reported apart: 300,000 plan rows for environments that do not exist.
            rows = tmp / "unknown.jsonl"
            with rows.open("w") as f:
                for i in range(300_000):
                    f.write(dumps({"env_id": f"bw-{i:016x}", "source": "m", "output": "x"}) + "\n")
            envs = tmp / "envs_ok.jsonl"
            outcome, took, detail = run_one(["plans", "score", "--envs", str(envs), "--plans", str(rows)])
            extra["unknown_rows"] = {
                "outcome": outcome,
                "seconds": took,
                "message": detail,
                "mib": rows.stat().st_size / MIB,
            }
            leftovers = sorted(p.name for p in Path(tmp).iterdir() if p.name not in {"d"})
            extra["cwd_files"] = leftovers
        finally:
            os.chdir(cwd)
    extra["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"tallies": tallies, **extra}


def main(argv: list[str] | None = None) -> int:
    """Run the probe and print the results."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few hundred inputs: a smoke run")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGALRM, _alarm)
    print(f"python {platform.python_version()}, {os.cpu_count()} CPUs, {platform.machine()}")
    start = time.perf_counter()
    result = probe(args.quick)
    tallies: dict[str, Tally] = result["tallies"]
    print(
        f"\n{'command':<18} {'tried':>6} {'accepted':>9} {'clean error':>12} {'traceback':>10} {'hang':>5}  "
        "slowest input"
    )
    for name, t in tallies.items():
        print(
            f"{name:<18} {t.tried:>6} {t.accepted:>9} {t.clean:>12} {len(t.tracebacks):>10} "
            f"{len(t.hangs):>5}  "
            f"{t.slowest[0]:.2f} s ({t.slowest[1]})"
        )
    total = Tally()
    for t in tallies.values():
        total.tried += t.tried
        total.accepted += t.accepted
        total.clean += t.clean
        total.tracebacks += t.tracebacks
        total.hangs += t.hangs
        total.slowest = max(total.slowest, t.slowest)
    print(
        f"{'all':<18} {total.tried:>6} {total.accepted:>9} {total.clean:>12} {len(total.tracebacks):>10} "
        f"{len(total.hangs):>5}  {total.slowest[0]:.2f} s ({total.slowest[1]})"
    )
    u = result["unknown_rows"]
    print(
        f"\n300,000 rows for unknown environments ({u['mib']:.0f} MiB): {u['outcome']} "
        f"in {u['seconds']:.1f} s"
    )
    print(f"  {u['message']}")
    print(
        f"peak memory of the probe process: {result['peak_rss_mib']:.0f} MiB; "
        f"run took {time.perf_counter() - start:.0f} s"
    )
    for tb in total.tracebacks[:10]:
        print(f"\nTRACEBACK {tb}")
    print("\ntargets")
    print(f"  {'PASS' if not total.tracebacks else 'FAIL'} tracebacks: {len(total.tracebacks)} (target 0)")
    print(f"  {'PASS' if not total.hangs else 'FAIL'} hangs over {HANG_S} s: {len(total.hangs)} (target 0)")
    ok = total.slowest[0] <= STALL_TARGET_S
    print(
        f"  {'PASS' if ok else 'FAIL'} longest stall of one input ≤ 1 MiB: {total.slowest[0]:.2f} s "
        f"(target ≤ {STALL_TARGET_S:.0f} s)"
    )
    stray = [f for f in result["cwd_files"] if f.endswith(".jsonl") and f.startswith(("sft", "dpo", "test"))]
    print(f"  {'PASS' if not stray else 'FAIL'} nothing written into the current folder by an empty --out")
    if args.json:
        doc = {
            "quick": args.quick,
            "tallies": {
                name: {
                    "tried": t.tried,
                    "accepted": t.accepted,
                    "clean": t.clean,
                    "tracebacks": t.tracebacks,
                    "hangs": t.hangs,
                    "slowest_s": t.slowest[0],
                    "slowest_input": t.slowest[1],
                }
                for name, t in tallies.items()
            },
            "unknown_rows": u,
            "peak_rss_mib": result["peak_rss_mib"],
        }
        Path(args.json).write_text(json.dumps(doc, indent=2), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
