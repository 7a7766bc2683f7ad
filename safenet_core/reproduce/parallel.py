"""Several tasks: one after the other, or side by side, each in its own process.

:func:`reproduce` is the ``safenet reproduce`` command: :func:`plan_run` checks the options and
decides how many processes run the tasks, then each task runs
:func:`~safenet_core.reproduce.pipeline.reproduce_task`, here or in a process of
:func:`side_by_side` with an equal share of the CPU threads.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safenet_core.errors import ConfigError, SafenetError
from safenet_core.progress import Log
from safenet_core.reproduce.pipeline import reproduce_task
from safenet_core.reproduce.presets import PRESETS, ReproducePreset, with_decoding, with_dpo, with_model
from safenet_core.reproduce.steps import task_named
from safenet_core.tasks import task_names

__all__ = ["RunPlan", "plan_run", "reproduce", "side_by_side"]


@dataclass(frozen=True)
class RunPlan:
    """What :func:`reproduce` runs: the tasks, the preset (with its model), and how many at once.

    Attributes:
        tasks: The tasks' names, in order, each once.
        preset: The chosen preset, with ``--model`` applied.
        jobs: Processes side by side (1: the tasks one after the other, in this process).
    """

    tasks: tuple[str, ...]
    preset: ReproducePreset
    jobs: int


def plan_run(
    task: str,
    preset: str,
    *,
    jobs: int | None = None,
    model: str | None = None,
    dpo_loss_type: str | None = None,
    dpo_repair: str | None = None,
    shielded: bool | None = None,
    cpus: int | None = None,
) -> RunPlan:
    """Check :func:`reproduce`'s options and decide how many tasks run side by side.

    Args:
        task: See :func:`reproduce`.
        preset: See :func:`reproduce`.
        jobs: See :func:`reproduce`.
        model: See :func:`reproduce`.
        dpo_loss_type: See :func:`reproduce`.
        dpo_repair: See :func:`reproduce`.
        shielded: See :func:`reproduce`.
        cpus: Logical cores of the machine (default: :func:`os.cpu_count`).

    Raises:
        ConfigError: Unknown task or preset, ``jobs`` below 1, or a DPO option the preset cannot take.
    """
    if preset not in PRESETS:
        raise ConfigError(f"`--preset` must be one of {', '.join(PRESETS)}, got {preset!r}")
    chosen = with_model(PRESETS[preset], model)
    chosen = with_dpo(chosen, loss_type=dpo_loss_type, repair=dpo_repair)
    chosen = with_decoding(chosen, shielded=shielded)
    tasks = task_names() if task == "all" else tuple(dict.fromkeys(t.strip() for t in task.split(",")))
    for t in tasks:
        task_named(t)
    if jobs is not None and jobs < 1:
        raise ConfigError(f"`--jobs` must be at least 1, got {jobs}")
    cpus = cpus or os.cpu_count() or 1
    if jobs is None:
        jobs = len(tasks) if cpus >= len(tasks) and chosen.model is None and chosen.side_by_side else 1
    return RunPlan(tasks=tuple(tasks), preset=chosen, jobs=min(jobs, len(tasks)))


def reproduce(
    task: str,
    preset: str,
    out: str | Path,
    *,
    lora_ranks: Sequence[int] | None = None,
    seed: int = 0,
    jobs: int | None = None,
    model: str | None = None,
    dpo_loss_type: str | None = None,
    dpo_repair: str | None = None,
    shielded: bool | None = None,
    log: Log = print,
) -> dict[str, dict[str, Any]]:
    """Run :func:`reproduce_task` for one task, several, or ``all`` into ``out/<task>``.

    Args:
        task: A registered task's name, several separated by commas
            (``blockworld,pathplanning``: the paper's two), or ``all`` (every registered task).
        preset: A key of :data:`PRESETS`.
        out: Folder of the run; each task writes ``out/<task>``.
        lora_ranks: See :func:`reproduce_task`.
        seed: Seed of data and training.
        jobs: Tasks run side by side, each in its own process with an equal share of the CPU
            threads (``None``: every task at once when the machine has a core for each, the
            model is built locally and the preset runs tasks side by side,
            :attr:`ReproducePreset.side_by_side`; else one after the other). The small models of
            the tiny presets use one core each far better than two cores together.
        model: The pre-trained model instead of the preset's (:func:`with_model`): a Table I
            preset name (:data:`~safenet_core.models.hub.HUB_PRESETS`), a hub id or a folder.
        dpo_loss_type: The DPO stages' preference loss instead of the preset's (:func:`with_dpo`;
            ``sigmoid`` is the paper's DPO).
        dpo_repair: The on-policy pairs' chosen answers repaired by the shield (``nearest`` or
            ``canonical``, :attr:`ReproducePreset.dpo_repair`) instead of the canonical answer.
        shielded: Evaluate every stage also constrained and shielded (``True``), greedy only
            (``False``), or as the preset does (``None``; :func:`with_decoding`).
        log: Where progress lines go (in this process; workers print theirs).

    Raises:
        ConfigError: Unknown task or preset, ``jobs`` below 1, or a DPO option the preset cannot take.
    """
    plan = plan_run(
        task,
        preset,
        jobs=jobs,
        model=model,
        dpo_loss_type=dpo_loss_type,
        dpo_repair=dpo_repair,
        shielded=shielded,
    )
    if plan.jobs == 1:
        return {
            t: reproduce_task(t, plan.preset, Path(out) / t, lora_ranks=lora_ranks, seed=seed, log=log)
            for t in plan.tasks
        }
    return side_by_side(plan.tasks, plan.preset, Path(out), lora_ranks, seed, plan.jobs, log)


def _task_worker(
    results: Any,
    task: str,
    preset: ReproducePreset,
    out: str,
    lora_ranks: Sequence[int] | None,
    seed: int,
    threads: int,
) -> None:
    """One task in its own process, with its share of the CPU threads; reports to ``results``."""

    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    import torch

    torch.set_num_threads(threads)
    log = functools.partial(print, flush=True)
    try:
        report = reproduce_task(task, preset, out, lora_ranks=lora_ranks, seed=seed, log=log)
    except SafenetError as e:
        results.put((task, False, f"{type(e).__name__}: {e}"))
    except BaseException as e:  # the parent reports it; the traceback goes to stderr
        import traceback

        traceback.print_exc()
        results.put((task, False, f"{type(e).__name__}: {e}"))
    else:
        results.put((task, True, report))


def side_by_side(
    tasks: Sequence[str],
    preset: ReproducePreset,
    out: Path,
    lora_ranks: Sequence[int] | None,
    seed: int,
    jobs: int,
    log: Log,
) -> dict[str, dict[str, Any]]:
    """Run the tasks in ``jobs`` processes; stop them all if one fails or this process is told to stop."""
    import multiprocessing
    import queue
    import signal

    threads = max(1, (os.cpu_count() or 1) // jobs)
    log(f"running {', '.join(tasks)} side by side: {jobs} processes, {threads} thread(s) each")
    ctx = multiprocessing.get_context("spawn")
    results: Any = ctx.Queue()
    waiting = list(tasks)
    running: dict[str, Any] = {}
    done: dict[str, dict[str, Any]] = {}

    def stop(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        while waiting or running:
            while waiting and len(running) < jobs:
                t = waiting.pop(0)
                args = (results, t, preset, str(out / t), lora_ranks, seed, threads)
                running[t] = ctx.Process(target=_task_worker, args=args, name=f"reproduce-{t}")
                running[t].start()
            try:
                t, ok, payload = results.get(timeout=1.0)
            except queue.Empty:
                dead = [t for t, p in running.items() if not p.is_alive()]
                if dead:
                    code = running[dead[0]].exitcode
                    msg = f"the {dead[0]} process stopped without a result (exit code {code})"
                    raise SafenetError(msg) from None
                continue
            running.pop(t).join()
            if not ok:
                raise SafenetError(f"{t}: {payload}")
            done[t] = payload
    finally:
        signal.signal(signal.SIGTERM, previous)
        for p in running.values():
            p.terminate()
            p.join()
    return {t: done[t] for t in tasks}
