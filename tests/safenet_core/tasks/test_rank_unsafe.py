"""The default ``rank_unsafe`` (batched by trace shape) ranks each plan as ``check`` scores it alone."""

from __future__ import annotations

import numpy as np
import pytest

from safenet_core.tasks import get_task
from safenet_core.tasks.base import TaskBase


@pytest.mark.parametrize("name", ["pathplanning", "multirobot"])
def test_batched_ranks_equal_one_check_per_plan(name: str) -> None:
    task = get_task(name)
    assert type(task).rank_unsafe is TaskBase.rank_unsafe  # the default one
    rng = np.random.default_rng(7)
    for level in task.levels:
        env = task.generate(rng, level)
        safe = task.solve(env)
        assert safe is not None
        plans = [safe]
        for k in range(12):  # cut, lengthened and shuffled plans: several lengths, some illegal
            plan = list(safe)
            if k % 3 == 0:
                plan = plan[: max(1, len(plan) - 1 - k // 3)]
            elif k % 3 == 1:
                plan = plan + plan[-1:] * (k // 3 + 1)
            else:
                plan = [plan[i] for i in rng.permutation(len(plan))]
            plans.append(type(safe)(plan) if not isinstance(safe, list) else plan)
        expected = [(task.check(env, p).reward or 0.0,) for p in plans]
        assert task.rank_unsafe(env, plans) == expected
        assert any(task.illegal(env, p) is not None for p in plans)  # an illegal plan ranks 0
        if name == "pathplanning":  # several trace lengths: several batches
            assert len({len(task.trace(env, p)["x"]) for p in plans if task.illegal(env, p) is None}) > 2
