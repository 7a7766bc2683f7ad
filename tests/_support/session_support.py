"""Annotation sessions for tests and benchmarks: records with defaults, records as the reward
machine judges them, and sessions of goldens the planner made, saved with the core's API."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.annotation.sessions import Record, Session, new_record_id
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import EnvEntry, entry_from_env

__all__ = ["checked_record", "planner_goldens", "record"]


def record(**fields: Any) -> Record:
    """A record with defaults for every field not given (a safe block-world golden by alice)."""
    values: dict[str, Any] = dict(
        record_id=new_record_id(),
        kind="golden",
        env_id="bw-1",
        task="blockworld",
        trajectory=("A", "B"),
        status="safe",
        reward=2.0,
        violated=(),
        annotator="alice",
        started_at=1.0,
        saved_at=2.0,
        seconds=1.0,
    )
    values.update(fields)
    return Record(**values)


def checked_record(entry: EnvEntry, trajectory: Any = None, **fields: Any) -> Record:
    """``trajectory`` (default: the planner's plan) on ``entry`` as the reward machine judges it:
    a golden when safe, else a negative, with its status, reward and the environment's JSON."""
    steps = tuple(entry.suggest() if trajectory is None else trajectory)
    check = entry.check(list(steps))
    kind = "golden" if check.status == "safe" else "negative"
    base = dict(kind=kind, env_id=entry.id, task=entry.task, trajectory=steps, status=check.status)
    return record(**{**base, "reward": check.reward, "env": entry.to_json(), **fields})


def planner_goldens(root: Path, name: str, goldens: Mapping[str, int], seed: int = 3) -> Session:
    """A session ``root/name`` with ``goldens[task]`` safe records per task, on generated environments
    of the task's first level (seeded per task, so adding a task leaves the others' records alone)."""
    s = Session(root, name)
    for t, (task_name, n) in enumerate(goldens.items()):
        task = get_task(task_name)
        rng = np.random.default_rng([seed, t])
        for _ in range(n):
            r = checked_record(entry_from_env(task.generate(rng, task.levels[0])))
            assert r.status == "safe"
            s.append(r)
    return s
