"""Probe: is a reproduce run a function of its command? The same micro run under four conditions.

``safenet reproduce --preset micro`` (data, model init, base, SFT, DPO, GRPO, shield-sft and the
evaluations: every stage, in about 25 seconds per task on 2 cores) runs once as is and once in
each of these conditions, each in a fresh process and a folder of its own:

- ``hash-seed``: another ``PYTHONHASHSEED`` (the order of sets and dicts of strings);
- ``one-thread``: ``OMP_NUM_THREADS=1`` (torch's reductions split over fewer threads);
- ``isa-default``: ``ATEN_CPU_CAPABILITY=default`` (torch's generic CPU kernels instead of the
  widest vector ISA the CPU has, as on a machine without AVX2 / AVX-512).

Each run's data files (``*.jsonl`` outside the run folders' metrics, manifests without paths or
times) and model weights (``*.safetensors``) are hashed and compared with the first run's.
Printed: per condition, how many of the files are the same, and which differ. The exit status
does not depend on the outcome.

Run::

    .venv/bin/python bench/probe_determinism.py                        # block world, ~2 minutes
    .venv/bin/python bench/probe_determinism.py --task blockworld,pathplanning \\
        --out bench/results/determinism.txt
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["CONDITIONS", "compare", "main"]

CONDITIONS: dict[str, dict[str, str]] = {
    "as is": {},
    "hash-seed": {"PYTHONHASHSEED": "22"},
    "one-thread": {"OMP_NUM_THREADS": "1"},
    "isa-default": {"ATEN_CPU_CAPABILITY": "default"},
}


def _hashes(run: Path) -> dict[str, str]:
    """The data files and weights of a run, by path: what a run must reproduce."""
    out = {}
    for p in sorted(run.rglob("*")):
        if not p.is_file() or p.name == "metrics.jsonl":  # metrics hold wall-clock times
            continue
        if p.suffix in (".safetensors", ".jsonl"):
            out[str(p.relative_to(run))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def compare(first: dict[str, str], other: dict[str, str]) -> tuple[int, list[str]]:
    """How many of ``first``'s files ``other`` has the same, and the ones it does not."""
    differ = [name for name, digest in first.items() if other.get(name) != digest]
    return len(first) - len(differ), differ


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="blockworld", help="tasks, comma-separated (default blockworld)")
    ap.add_argument("--conditions", default=",".join(CONDITIONS), help="which conditions (default all)")
    ap.add_argument("--out", type=Path, help="also write the printed lines to this file")
    args = ap.parse_args(argv)
    names = [c for c in args.conditions.split(",") if c]
    unknown = [c for c in names if c not in CONDITIONS]
    if unknown:
        ap.error(f"unknown condition {unknown[0]!r} (known: {', '.join(CONDITIONS)})")
    if "as is" not in names:
        names.insert(0, "as is")
    lines: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        runs: dict[str, dict[str, str]] = {}
        for name in names:
            folder = Path(tmp) / name.replace(" ", "-")
            env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", **CONDITIONS[name]}
            for key in ("PYTHONHASHSEED", "OMP_NUM_THREADS", "ATEN_CPU_CAPABILITY"):
                if key not in CONDITIONS[name]:
                    env.pop(key, None)
            argv_run = ["reproduce", "--task", args.task, "--preset", "micro", "--out", str(folder)]
            done = subprocess.run(
                [sys.executable, "-m", "safenet_core", *argv_run], env=env, capture_output=True, text=True
            )
            if done.returncode != 0:
                raise SystemExit(f"{name}: reproduce failed:\n{done.stderr[-3000:]}")
            runs[name] = _hashes(folder)
            print(f"{name}: {len(runs[name])} files", flush=True)
        first = runs["as is"]
        from safenet_core.reproduce.machine import cpu_text, machine_info

        lines.append(
            f"micro preset, task {args.task}, on {cpu_text(machine_info())}: data files and weights "
            "compared with the run as is"
        )
        for name in names[1:]:
            same, differ = compare(first, runs[name])
            weights = sum(1 for d in differ if d.endswith(".safetensors"))
            lines.append(
                f"{name} ({' '.join(f'{k}={v}' for k, v in CONDITIONS[name].items())}): "
                f"{same} of {len(first)} the same; differ: {len(differ)} ({weights} weights)"
                + ("".join(f"\n    {d}" for d in differ))
            )
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.write_text(text + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
