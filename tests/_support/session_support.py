"""Annotation sessions for tests: goldens the planner made, saved with the core's annotation API."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from safenet_core.annotation.entries import entry_from_env
from safenet_core.annotation.sessions import Record, Session, new_record_id
from safenet_core.tasks import get_task

__all__ = ["planner_goldens"]


def planner_goldens(root: Path, name: str, goldens: Mapping[str, int], seed: int = 3) -> Session:
    """A session ``root/name`` with ``goldens[task]`` safe records per task, on generated environments
    of the task's first level (seeded per task, so adding a task leaves the others' records alone)."""
    s = Session(root, name)
    for t, (task_name, n) in enumerate(goldens.items()):
        task = get_task(task_name)
        rng = np.random.default_rng([seed, t])
        for _ in range(n):
            entry = entry_from_env(task.generate(rng, task.levels[0]))
            steps = tuple(entry.suggest())
            check = entry.check(steps)
            assert check.status == "safe"
            s.append(
                Record(
                    record_id=new_record_id(),
                    kind="golden",
                    env_id=entry.id,
                    task=entry.task,
                    trajectory=steps,
                    status=check.status,
                    reward=check.reward,
                    violated=(),
                    annotator="alice",
                    started_at=1.0,
                    saved_at=2.0,
                    seconds=1.0,
                    env=entry.to_json(),
                )
            )
    return s
