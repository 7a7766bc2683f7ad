"""A builder's ranked unsafe answers carry exactly their task's ``rank_unsafe`` key.

A session export trusts those ranks instead of parsing the answers back and ranking them again
(:func:`safenet_core.annotation.export._ranked`), so a rank on another scale would pair answers
wrongly without any other test noticing.
"""

from __future__ import annotations

import numpy as np
import pytest

from safenet_core.tasks import get_task


@pytest.mark.parametrize("name", ["blockworld", "pathplanning", "multirobot"])
def test_every_unsafe_answer_is_ranked_by_rank_unsafe(name: str) -> None:
    task = get_task(name)
    rng = np.random.default_rng(3)
    checked = 0
    for k in range(24):
        env = task.generate(rng, task.levels[k % len(task.levels)])
        golden = task.solve(env)
        assert golden is not None
        variant = task.variants[k % len(task.variants)]
        answers = task.dpo_negatives(env, golden, variant, np.random.default_rng(k), 0)
        unsafe = [t for t in answers if t.status == "unsafe"]
        assert all(t.rank is not None for t in unsafe), "every built-in builder ranks its answers"
        plans = [task.parse(t.text).plan for t in unsafe]
        assert [t.rank for t in unsafe] == task.rank_unsafe(env, plans)
        checked += len(unsafe)
    assert checked > 24  # several unsafe answers per environment were compared
