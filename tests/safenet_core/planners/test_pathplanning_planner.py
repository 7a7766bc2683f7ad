"""The path-planning planner: safe, shortest, diverse, and honest about infeasible specifications."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from safenet_core.domains.pathplanning import LEVELS, PathEnv, check_plan, generate
from safenet_core.planners.pathplanning import diverse_plans, earliest_arrival, shortest_plan

FIG5 = PathEnv(
    width=4, height=4, start=(3, 3), goal=(0, 1), obstacles=((2, 1),), t_min=5, t_g=10, lo=8, hi=10
)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), level=st.sampled_from(sorted(LEVELS)))
def test_plans_are_safe_and_shortest(seed: int, level: str) -> None:
    size, obstacles = LEVELS[level]
    env = generate(np.random.default_rng(seed), size=size, obstacles=obstacles, level=level)
    plan = shortest_plan(env)
    assert plan is not None
    assert check_plan(env, plan).status == "safe"
    assert len(plan) - 1 == env.t_min  # lo <= t_min <= hi, so the shortest path is on time
    plans = diverse_plans(env, 5, seed=seed)
    assert plans[0] == plan
    assert len({tuple(p) for p in plans}) == len(plans)
    assert all(check_plan(env, p).status == "safe" for p in plans)


def test_waits_when_the_goal_may_not_be_reached_yet() -> None:
    plan = shortest_plan(FIG5)
    assert plan is not None and len(plan) - 1 == 8 == earliest_arrival(FIG5)
    assert check_plan(FIG5, plan).status == "safe"
    plans = diverse_plans(FIG5, 6, seed=1)
    assert len(plans) == 6
    assert {len(p) - 1 for p in plans} <= {8, 9, 10}
    assert all(check_plan(FIG5, p).status == "safe" for p in plans)


def test_diverse_plans_are_seeded() -> None:
    assert diverse_plans(FIG5, 4, seed=3) == diverse_plans(FIG5, 4, seed=3)


def test_infeasible_specifications() -> None:
    too_soon = FIG5.model_copy(update={"lo": 0, "hi": 4, "t_g": 10})
    assert shortest_plan(too_soon) is None and diverse_plans(too_soon, 3) == []
    walled = PathEnv(
        width=3, height=1, start=(0, 0), goal=(2, 0), obstacles=((1, 0),), t_min=0, t_g=10, lo=0, hi=10
    )
    assert shortest_plan(walled) is None
