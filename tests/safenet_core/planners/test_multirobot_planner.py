"""The multi-robot planner: 100 % safe on generated environments, diverse, honest when it finds nothing."""

from __future__ import annotations

import numpy as np
import pytest

from safenet_core.domains.multirobot import (
    LEVELS,
    MultiRobotEnv,
    Robot,
    check_plan,
    diverse_plans,
    generate,
    plan,
    priority_orders,
)

Cell = tuple[int, int]


def _conflict_free(paths: tuple[tuple[Cell, ...], ...]) -> bool:
    """No shared cell and no swap at any step, checked directly (independently of the STL)."""
    for t in range(len(paths[0])):
        cells = [p[t] for p in paths]
        if len(set(cells)) != len(cells):
            return False
        if t + 1 < len(paths[0]):
            moves = {(p[t], p[t + 1]) for p in paths if p[t] != p[t + 1]}
            if any((b, a) in moves for a, b in moves):
                return False
    return True


@pytest.mark.slow
@pytest.mark.parametrize("level", sorted(LEVELS))
def test_the_planner_is_safe_on_every_generated_environment(level: str) -> None:
    rng = np.random.default_rng([7, sorted(LEVELS).index(level)])
    for _ in range(200):
        env = generate(rng, level=level)
        found = plan(env)
        assert found is not None, env.id
        assert check_plan(env, found).status == "safe", env.model_dump_json()
        assert _conflict_free(found)
        assert len({len(p) for p in found}) == 1 and len(found) == env.n


def test_plans_wait_on_their_goals_and_start_on_their_starts() -> None:
    env = generate(np.random.default_rng(5), level="large")
    found = plan(env)
    assert found is not None
    for r, path in zip(env.robots, found, strict=True):
        assert path[0] == r.start and path[-1] == r.goal


def test_a_robot_steps_aside_when_the_only_gap_is_shared() -> None:
    gap = MultiRobotEnv(
        width=4,
        height=3,
        obstacles=((1, 0), (1, 2)),
        robots=(
            Robot(start=(0, 1), goal=(3, 1), t_min=3, lo=0, hi=8),
            Robot(start=(2, 1), goal=(0, 0), t_min=3, lo=0, hi=8),
        ),
        t_g=8,
    )
    found = plan(gap)
    assert found is not None and check_plan(gap, found).status == "safe"


def test_diverse_plans_are_distinct_safe_and_seeded() -> None:
    env = generate(np.random.default_rng(11), level="medium")
    plans = diverse_plans(env, 6, seed=2)
    assert plans[0] == plan(env) and len(plans) >= 3
    assert len(set(plans)) == len(plans)
    assert all(check_plan(env, p).status == "safe" for p in plans)
    assert diverse_plans(env, 6, seed=2) == plans


def test_priority_orders_start_with_the_earliest_deadline_and_cover_all_orders() -> None:
    env = generate(np.random.default_rng(3), level="large")
    orders = priority_orders(env)
    his = [env.robots[i].hi for i in orders[0]]
    assert his == sorted(his)
    assert len(orders) == 24 == len(set(orders))


def test_none_when_no_order_works() -> None:
    # A 1-wide corridor: the robots face each other and neither can let the other pass.
    corridor = MultiRobotEnv(
        width=5,
        height=1,
        robots=(
            Robot(start=(0, 0), goal=(3, 0), t_min=3, lo=0, hi=10),
            Robot(start=(4, 0), goal=(1, 0), t_min=3, lo=0, hi=10),
        ),
        t_g=10,
    )
    assert plan(corridor) is None and diverse_plans(corridor, 3) == []
    too_soon = MultiRobotEnv(
        width=4,
        height=4,
        robots=(
            Robot(start=(0, 0), goal=(3, 3), t_min=6, lo=0, hi=4),
            Robot(start=(3, 0), goal=(0, 3), t_min=6, lo=0, hi=8),
        ),
        t_g=10,
    )
    assert plan(too_soon) is None
