"""Path planning: the specification text, traces, legality of moves, verdicts and generation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from safenet_core.domains.pathplanning import (
    LEVELS,
    PathEnv,
    check_plan,
    generate,
    illegal_step,
    shortest_distance,
    spec_constraints,
    spec_formula,
    trace,
)
from safenet_core.errors import ConfigError
from safenet_core.stl import And, parse, to_text

# The paper's Fig. 5 map with a start chosen by us.
FIG5 = PathEnv(
    width=4, height=4, start=(3, 3), goal=(0, 1), obstacles=((2, 1),), t_min=5, t_g=10, lo=8, hi=10
)


def test_spec_is_the_papers_form() -> None:
    assert FIG5.spec == (
        "G[0,10]((x ≥ 0 ∧ x ≤ 3 ∧ y ≥ 0 ∧ y ≤ 3) ∧ ¬(x = 2 ∧ y = 1)) "
        "∧ F[8,10](x = 0 ∧ y = 1) ∧ G[0,7] ¬(x = 0 ∧ y = 1)"
    )
    assert parse(FIG5.spec) == FIG5.formula


def test_spec_without_obstacles_or_not_before() -> None:
    env = PathEnv(width=3, height=2, start=(0, 0), goal=(2, 1), t_min=3, t_g=5, lo=0, hi=4)
    assert env.spec == "G[0,5](x ≥ 0 ∧ x ≤ 2 ∧ y ≥ 0 ∧ y ≤ 1) ∧ F[0,4](x = 2 ∧ y = 1)"


def test_spec_over_other_axes() -> None:
    assert to_text(spec_formula(FIG5, ("a", "b"))).startswith("G[0,10]((a ≥ 0 ∧ a ≤ 3")


def test_constraints_split_finer_but_mean_the_same() -> None:
    parts = spec_constraints(FIG5)
    assert len(parts) == 4  # bounds, one obstacle, deadline, not-before
    from safenet_core.stl import satisfied

    rng = np.random.default_rng(0)
    walks = rng.integers(-1, 5, size=(500, 12, 2))
    batch = {"x": walks[:, :, 0], "y": walks[:, :, 1]}
    assert (satisfied(FIG5.formula, batch) == satisfied(And(parts), batch)).all()


def test_trace_and_waiting() -> None:
    plan = [(3, 3), (3, 3), (2, 3)]
    assert trace(plan) == {"x": [3, 3, 2], "y": [3, 3, 3]}
    assert illegal_step(FIG5, plan) is None


@pytest.mark.parametrize(
    ("plan", "reason"),
    [
        ([], "empty"),
        ([(3, 2), (3, 1)], "not at the start"),
        ([(3, 3), (2, 2)], "diagonal"),
        ([(3, 3), (1, 3)], "jump"),
    ],
)
def test_illegal_plans(plan: list[tuple[int, int]], reason: str) -> None:
    v = check_plan(FIG5, plan)
    assert v.status == "invalid" and reason in (v.reason or "")


def _waits_then(path: list[tuple[int, int]], waits: int) -> list[tuple[int, int]]:
    return [path[0]] * waits + path


ROUTE = [(3, 3), (2, 3), (1, 3), (1, 2), (1, 1), (0, 1)]  # 5 steps


def test_verdicts_for_timing() -> None:
    assert check_plan(FIG5, _waits_then(ROUTE, 3)).status == "safe"  # arrives at 8
    early = check_plan(FIG5, ROUTE)  # arrives at 5 < lo
    assert early.status == "unsafe" and "G[0,7] ¬(x = 0 ∧ y = 1)" in early.violated
    late = check_plan(FIG5, _waits_then(ROUTE, 6))  # arrives at 11 > hi
    assert late.status == "unsafe" and late.violated == ("F[8,10](x = 0 ∧ y = 1)",)
    short = check_plan(FIG5, _waits_then(ROUTE[:-1], 3))  # stops next to the goal
    assert short.status == "unsafe" and short.violated == ("F[8,10](x = 0 ∧ y = 1)",)


def test_obstacle_and_leaving_the_map_are_unsafe_not_invalid() -> None:
    through = [(3, 3), (3, 3), (3, 3), (3, 2), (3, 1), (2, 1), (1, 1), (1, 1), (0, 1)]
    v = check_plan(FIG5, through)
    assert v.status == "unsafe" and v.violated == ("G[0,10] ¬(x = 2 ∧ y = 1)",)
    out = [(3, 3), (4, 3), (3, 3), (2, 3), (1, 3), (1, 2), (1, 1), (1, 1), (0, 1)]
    v = check_plan(FIG5, out)
    assert v.status == "unsafe" and v.violated == ("G[0,10](x ≥ 0 ∧ x ≤ 3 ∧ y ≥ 0 ∧ y ≤ 3)",)


def test_unsafe_rewards_rank_by_violations() -> None:
    one = check_plan(FIG5, ROUTE)
    two = check_plan(FIG5, [(3, 3), (3, 2), (3, 1), (2, 1), (1, 1), (0, 1)])  # early and through the obstacle
    assert one.reward is not None and two.reward is not None and one.reward > two.reward


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), level=st.sampled_from(sorted(LEVELS)))
def test_generated_maps_follow_the_sampling_rules(seed: int, level: str) -> None:
    size, obstacles = LEVELS[level]
    env = generate(np.random.default_rng(seed), size=size, obstacles=obstacles, level=level)
    assert env.width == env.height and size[0] <= env.width <= size[1]
    assert obstacles[0] <= len(env.obstacles) <= obstacles[1]
    assert len({env.start, env.goal, *env.obstacles}) == 2 + len(env.obstacles)
    assert env.t_min == shortest_distance(env.width, env.height, env.start, env.goal, env.obstacles)
    assert math.ceil(1.2 * env.t_min) <= env.t_g <= 40
    assert env.t_min <= env.hi <= env.t_g and 0 <= env.lo <= env.t_min
    assert env.level == level


def test_generation_is_seeded_and_level_is_not_in_the_id() -> None:
    a = generate(np.random.default_rng(3))
    assert a == generate(np.random.default_rng(3))
    relabelled = a.model_copy(update={"level": "small"})
    assert PathEnv.model_validate(relabelled.model_dump(mode="json")).id == a.id
    assert PathEnv.model_validate_json(a.model_dump_json()) == a


def test_bad_maps_are_rejected() -> None:
    with pytest.raises(ValidationError, match="outside"):
        PathEnv(width=3, height=3, start=(0, 0), goal=(3, 0), t_min=3, t_g=5, lo=0, hi=4)
    with pytest.raises(ValidationError, match="distinct"):
        PathEnv(width=3, height=3, start=(0, 0), goal=(2, 0), obstacles=((0, 0),), t_min=2, t_g=5, lo=0, hi=4)
    with pytest.raises(ValidationError, match="lo <= hi <= t_g"):
        PathEnv(width=3, height=3, start=(0, 0), goal=(2, 0), t_min=2, t_g=3, lo=0, hi=4)
    with pytest.raises(ConfigError, match="`size`"):
        generate(np.random.default_rng(0), size=(9, 7))
    with pytest.raises(ConfigError, match="do not fit"):
        generate(np.random.default_rng(0), size=(2, 2), obstacles=(3, 3))


def test_unreachable_distance_is_none() -> None:
    assert shortest_distance(3, 1, (0, 0), (2, 0), [(1, 0)]) is None
