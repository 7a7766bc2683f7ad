"""A stage of a reproduction run, and the one runner that skips done stages and times the rest.

A :class:`Stage` is a name, the path whose existence means it is done, and what to run. The
:class:`StageRunner` runs stages in order: one whose ``done`` path exists is skipped (so an
interrupted run resumes where it stopped), every other one is timed into ``timings.json``
with the machine that ran it, which is written after each stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safenet_core.progress import Log
from safenet_core.reproduce.machine import cpu_text, machine_info, read_timings, write_timings
from safenet_core.reproduce.presets import ReproducePreset

__all__ = ["Stage", "StageRunner", "TaskRun"]


@dataclass(frozen=True)
class TaskRun:
    """One task's run, as its stages see it.

    Attributes:
        task: The registered task's name.
        preset: The preset, with the task's ``per_task`` fields and the machine's substitutions.
        out: The task's folder (absolute).
        seed: Seed of data and training.
        lora_ranks: Train SFT and its followers once per rank (``None``: each stage's own rank).
        log: Where progress lines go.
    """

    task: str
    preset: ReproducePreset
    out: Path
    seed: int
    lora_ranks: Sequence[int] | None
    log: Log

    @property
    def raw(self) -> Path:
        """The built data (``safenet data build``)."""
        return self.out / "data" / "raw"

    @property
    def data(self) -> Path:
        """The data in the preset's prompt format, plus the base rows."""
        return self.out / "data" / self.preset.prompt_format

    @property
    def runs(self) -> Path:
        """The trained stages' folders."""
        return self.out / "runs"

    @property
    def ranks(self) -> list[int | None]:
        """The LoRA ranks to train, ``[None]`` for each stage's own."""
        return [*self.lora_ranks] if self.lora_ranks else [None]

    def suffix(self, rank: int | None) -> str:
        """What a stage's name and folder add for ``rank``: ``_r8``, or nothing for a single rank."""
        return "" if len(self.ranks) == 1 else f"_r{rank}"

    @property
    def train_extra(self) -> dict[str, Any]:
        """The training options every stage shares."""
        return {"prompt_format": self.preset.prompt_format, "seed": self.seed}


@dataclass(frozen=True)
class Stage:
    """One step of a run.

    Attributes:
        name: The stage's name in the log and in ``timings.json`` (``sft``, ``dpo pairs_r8``).
        done: The stage is done when this path exists; it is the stage's last output (a
            manifest, a summary, a file written atomically), so an interrupted stage runs again.
        run: Does the work; what it returns is ignored.
    """

    name: str
    done: Path
    run: Callable[[], object]


class StageRunner:
    """Runs the stages of one task, skipping done ones and timing the others.

    Args:
        task: The task's name, for the log lines.
        timings_path: The run's ``timings.json``; its stages and machine are read now (so an
            unreadable file stops the run before any work) and written after each stage.
        log: Where progress lines go.
    """

    def __init__(self, task: str, timings_path: Path, log: Log) -> None:
        self.task = task
        self.timings_path = timings_path
        self.log = log
        self.timings, self.timed_on = read_timings(timings_path)
        self.machine = machine_info()

    def run(self, stages: Iterable[Stage]) -> None:
        """Run each stage in turn (an iterable, so that a stage list may be built as it runs)."""
        for stage in stages:
            self.run_one(stage)

    def run_one(self, stage: Stage) -> None:
        """Skip ``stage`` when it is done, else run it and record its seconds and machine."""
        task, machine = self.task, self.machine
        if stage.done.exists():
            self.log(f"[{task}] {stage.name}: done, skipped ({stage.done.name} exists)")
            return
        if self.timings and self.timed_on is not None:
            before, now = cpu_text(self.timed_on), cpu_text(machine)
            isa_before, isa_now = self.timed_on.get("vector_isa"), machine.get("vector_isa")
            if isa_before and isa_now and isa_before != isa_now:
                self.log(
                    f"[{task}] note: earlier stages ran on {before}, this one on {now}: torch's kernels "
                    "round differently per vector ISA, so this run's weights differ from what one "
                    "machine would have trained"
                )
            elif self.timed_on.get("cpu") != machine["cpu"]:
                self.log(f"[{task}] note: earlier stages were timed on {before}, this one on {now}")
        self.log(f"[{task}] {stage.name} ...")
        start = time.perf_counter()
        stage.run()
        self.timings[stage.name] = round(time.perf_counter() - start, 1)
        self.timed_on = machine
        write_timings(self.timings_path, self.timings, machine)
        self.log(f"[{task}] {stage.name}: {self.timings[stage.name]:.1f} s on {cpu_text(machine)}")
