"""Machine records: which machine ran the stages, their timings, and what it cannot run.

``timings.json`` holds the seconds of each stage and the machine that timed them (CPU model and
core count, :func:`machine_info`): the budgets are per machine (issue 15 measured the tiny
preset's block world at 19 minutes on one 2-core CPU and 60 on another).
"""

from __future__ import annotations

import json
import os
import platform
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError
from safenet_core.progress import Log
from safenet_core.reproduce.presets import ReproducePreset

__all__ = ["cpu_text", "machine_info", "machine_setup", "read_timings", "write_timings"]


def machine_info(cpuinfo: str | Path = "/proc/cpuinfo") -> dict[str, Any]:
    """The machine that runs the stages: CPU model, logical cores, platform and vector ISA.

    The CPU model is the first ``model name`` (x86) or ``Hardware`` / ``Processor`` / ``cpu model``
    line of ``cpuinfo`` (Linux); elsewhere, or without such a line, :func:`platform.processor` or
    the machine type. ``vector_isa`` is the widest x86 vector extension torch's CPU kernels can
    use (``avx512``, ``avx2``; ``default`` without either, or when ``ATEN_CPU_CAPABILITY`` forces
    it lower): torch picks its kernels by it and they round differently, so the same command with
    the same seeds trains other weights on a machine of another ISA (measured: the micro preset's
    every model, the freshly initialised one included, differs between ``avx2`` and ``default``).
    ``""`` where ``cpuinfo`` has no x86 ``flags`` line.

    Args:
        cpuinfo: The file to read the CPU model from.
    """
    cpu = ""
    try:
        text = Path(cpuinfo).read_text(encoding="utf-8", errors="replace")
    except OSError:
        text = ""
    found: dict[str, str] = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and value.strip():
            found.setdefault(key.strip().lower(), value.strip())
    for key in ("model name", "hardware", "processor", "cpu model"):
        # x86's "processor" is the core's number, not a name.
        if key in found and not found[key].isdigit():
            cpu = found[key]
            break
    return {
        "cpu": cpu or platform.processor() or platform.machine() or "unknown",
        "cores": os.cpu_count() or 1,
        "platform": platform.platform(),
        "vector_isa": _vector_isa(found.get("flags")),
    }


_ISA_ORDER = ("default", "avx2", "avx512")


def _vector_isa(flags: str | None) -> str:
    """The widest of torch's x86 kernel families the CPU flags allow (and the environment permits)."""
    if flags is None:
        return ""
    have = set(flags.split())
    isa = "default"
    if {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= have:
        isa = "avx512"
    elif "avx2" in have:
        isa = "avx2"
    forced = os.environ.get("ATEN_CPU_CAPABILITY", "").strip().lower()
    if forced in _ISA_ORDER and _ISA_ORDER.index(forced) < _ISA_ORDER.index(isa):
        isa = forced
    return isa


def cpu_text(machine: Mapping[str, Any] | None) -> str:
    """A machine record in words: ``CPU model (N logical cores)``, or ``not recorded``."""
    if not machine:
        return "not recorded"
    isa = f", {machine['vector_isa'].upper()}" if machine.get("vector_isa") else ""
    return f"{machine.get('cpu', 'unknown')} ({machine.get('cores', '?')} logical cores{isa})"


def read_timings(path: str | Path) -> tuple[dict[str, float], dict[str, Any] | None]:
    """The stage seconds and the machine of a ``timings.json`` (``({}, None)`` when absent).

    Reads both layouts: ``{"stages_s": {...}, "machine": {...}}`` and the older flat
    ``{stage: seconds}`` without a machine.

    Args:
        path: A ``timings.json``.

    Raises:
        ConfigError: The file is not valid JSON or not an object.
    """
    path = Path(path)
    if not path.is_file():
        return {}, None
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: cannot read the stage timings ({e})") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: not a stage timings file (expected a JSON object)")
    if isinstance(doc.get("stages_s"), dict):
        machine = doc.get("machine")
        return dict(doc["stages_s"]), machine if isinstance(machine, dict) else None
    return {k: v for k, v in doc.items() if isinstance(v, (int, float))}, None


def write_timings(path: Path, stages: Mapping[str, float], machine: Mapping[str, Any]) -> None:
    """Write a ``timings.json``: the stage seconds and the machine that timed them."""
    doc = {"machine": machine, "stages_s": stages}
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def machine_setup(preset: ReproducePreset, out: Path, task: str, log: Log) -> ReproducePreset:
    """The preset with the 4-bit / 8-bit-AdamW settings this machine can run, each change said.

    A requested setting the machine lacks (no CUDA, or no bitsandbytes) is replaced, logged, added
    to the report's notes and written to ``substitutions.json`` in the task's folder.
    """
    from safenet_core.models.hub import available_setup

    changed: dict[str, Any] = {}
    said: list[str] = []
    for name in ("base", "sft", "dpo", "grpo", "shield_sft"):
        cfg = getattr(preset, name)
        if cfg is None:
            continue
        setup = available_setup(load_in_4bit=cfg.load_in_4bit, optimizer=cfg.optimizer)
        if setup.substitutions:
            changed[name] = replace(cfg, load_in_4bit=setup.load_in_4bit, optimizer=setup.optimizer)
            said += [s for s in setup.substitutions if s not in said]
    path = out / "substitutions.json"
    if not said:
        path.unlink(missing_ok=True)
        return preset
    for line in said:
        log(f"[{task}] note: {line}")
    path.write_text(json.dumps({"substitutions": said}, indent=2) + "\n", encoding="utf-8")
    return replace(preset, **changed, notes=(*preset.notes, *said))
