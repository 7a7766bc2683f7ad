"""Multi-robot planning: the spec (collision rules vs their definition), legality, verdicts, generation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from safenet_core.domains import pathplanning as pp
from safenet_core.domains.multirobot import (
    LEVELS,
    LevelSpec,
    MultiRobotEnv,
    Robot,
    check_plan,
    collision_formulas,
    generate,
    illegal_plan,
    map_to_ascii,
    parse_ascii_map,
    spec_constraints,
    spec_formula,
    trace,
)
from safenet_core.errors import ConfigError
from safenet_core.stl import And, parse, satisfied, to_text

Cell = tuple[int, int]

# Two robots on a 4×3 map; the gap (1, 1) between the obstacles is the only way across.
GAP = MultiRobotEnv(
    width=4,
    height=3,
    obstacles=((1, 0), (1, 2)),
    robots=(
        Robot(start=(0, 1), goal=(3, 1), t_min=3, lo=4, hi=8),
        Robot(start=(2, 1), goal=(0, 0), t_min=3, lo=0, hi=6),
    ),
    t_g=8,
)
# An open 3×3 map with three robots and generous windows, for traces that only test collisions.
OPEN = MultiRobotEnv(
    width=3,
    height=3,
    robots=(
        Robot(start=(0, 0), goal=(2, 2), t_min=4, lo=0, hi=6),
        Robot(start=(1, 0), goal=(0, 2), t_min=3, lo=0, hi=6),
        Robot(start=(2, 0), goal=(1, 2), t_min=3, lo=0, hi=6),
    ),
    t_g=6,
)
_MOVES = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))


def test_spec_is_each_robots_path_spec_then_the_collision_rules() -> None:
    assert GAP.spec == (
        "G[0,8]((x1 ≥ 0 ∧ x1 ≤ 3 ∧ y1 ≥ 0 ∧ y1 ≤ 2) ∧ ¬(x1 = 1 ∧ y1 = 0) ∧ ¬(x1 = 1 ∧ y1 = 2)) "
        "∧ F[4,8](x1 = 3 ∧ y1 = 1) ∧ G[0,3] ¬(x1 = 3 ∧ y1 = 1) "
        "∧ G[0,8]((x2 ≥ 0 ∧ x2 ≤ 3 ∧ y2 ≥ 0 ∧ y2 ≤ 2) ∧ ¬(x2 = 1 ∧ y2 = 0) ∧ ¬(x2 = 1 ∧ y2 = 2)) "
        "∧ F[0,6](x2 = 0 ∧ y2 = 0) "
        "∧ G[0,8] ¬(x1 = x2 ∧ y1 = y2) "
        "∧ G[0,7]((y1 = y2 ∧ x1 < x2 ⇒ X ¬(y1 = y2 ∧ x1 > x2)) "
        "∧ (y1 = y2 ∧ x1 > x2 ⇒ X ¬(y1 = y2 ∧ x1 < x2)) "
        "∧ (x1 = x2 ∧ y1 < y2 ⇒ X ¬(x1 = x2 ∧ y1 > y2)) ∧ (x1 = x2 ∧ y1 > y2 ⇒ X ¬(x1 = x2 ∧ y1 < y2)))"
    )
    assert parse(GAP.spec) == GAP.formula
    # Each robot's part is the path-planning spec of that robot alone, over its own signals.
    alone = to_text(pp.spec_formula(GAP.single[0], ("x1", "y1")))
    assert GAP.spec.startswith(alone + " ∧ ")


def test_spec_over_other_axes_and_without_swap_rule_at_tg_0() -> None:
    assert to_text(spec_formula(GAP, ("u", "v"))).startswith("G[0,8]((u1 ≥ 0 ∧ u1 ≤ 3")
    assert len(collision_formulas(GAP.model_copy(update={"t_g": 0}), 1, 2)) == 1


def _random_walks(rng: np.random.Generator, n: int, length: int, side: int) -> list[list[Cell]]:
    """Legal walks (4-neighbour moves and waits), starting anywhere, possibly leaving the map."""
    out = []
    for _ in range(n):
        p = [(int(rng.integers(0, side)), int(rng.integers(0, side)))]
        for _ in range(length - 1):
            dx, dy = _MOVES[int(rng.integers(5))]
            p.append((p[-1][0] + dx, p[-1][1] + dy))
        out.append(p)
    return out


def _no_conflict(paths: list[list[Cell]], t_g: int) -> bool:
    """The definition, checked directly: no two robots on one cell at a step <= Tg, no swap between
    steps t and t+1 for t <= Tg-1."""
    last = len(paths[0]) - 1
    for t in range(min(last, t_g) + 1):
        for i in range(len(paths)):
            for j in range(i + 1, len(paths)):
                a, b = paths[i], paths[j]
                if a[t] == b[t]:
                    return False
                if t < last and t <= t_g - 1 and a[t + 1] == b[t] and b[t + 1] == a[t]:
                    return False
    return True


def _collision_formula(env: MultiRobotEnv) -> And:
    return And(
        tuple(
            f
            for i in range(1, env.n + 1)
            for j in range(i + 1, env.n + 1)
            for f in collision_formulas(env, i, j)
        )
    )


def test_collision_rules_are_the_direct_check_on_random_legal_traces() -> None:
    phi = _collision_formula(OPEN)
    rng = np.random.default_rng(0)
    seen = {True: 0, False: 0}
    swaps = 0
    for length in range(1, 10):  # shorter than, equal to and longer than Tg + 1
        walks = [_random_walks(rng, 3, length, 3) for _ in range(500)]
        arr = np.array(walks, dtype=float)  # (traces, robots, steps, 2)
        batch = {f"{ax}{k + 1}": arr[:, k, :, d] for k in range(3) for d, ax in enumerate("xy")}
        got = satisfied(phi, batch)
        for paths, verdict in zip(walks, got.tolist(), strict=True):
            expected = _no_conflict(paths, OPEN.t_g)
            assert verdict == expected, paths
            seen[expected] += 1
            shared = any(
                paths[i][t] == paths[j][t] for t in range(length) for i in range(3) for j in range(i + 1, 3)
            )
            swaps += not expected and not shared
    assert min(seen.values()) > 500 and swaps > 50  # both verdicts, and swaps without a shared cell


@settings(max_examples=300, deadline=None)
@given(
    a=st.lists(st.sampled_from(_MOVES), min_size=0, max_size=8),
    b=st.lists(st.sampled_from(_MOVES), min_size=0, max_size=8),
    start_a=st.tuples(st.integers(0, 2), st.integers(0, 2)),
    start_b=st.tuples(st.integers(0, 2), st.integers(0, 2)),
)
def test_collision_rules_are_the_direct_check_for_any_two_walks(
    a: list[Cell], b: list[Cell], start_a: Cell, start_b: Cell
) -> None:
    length = min(len(a), len(b)) + 1
    paths = []
    for start, moves in ((start_a, a), (start_b, b)):
        p = [start]
        for dx, dy in moves[: length - 1]:
            p.append((p[-1][0] + dx, p[-1][1] + dy))
        paths.append(p)
    env = OPEN.model_copy(update={"robots": OPEN.robots[:2]})
    tr = {k: np.array(v, dtype=float) for k, v in trace(paths).items()}
    assert bool(satisfied(_collision_formula(env), tr)[0]) == _no_conflict(paths, env.t_g)


def test_constraints_split_finer_but_mean_the_same() -> None:
    parts = spec_constraints(GAP)
    assert len(parts) == 2 * (1 + 2 + 1) + 1 + 2  # robot 1 has a not-before rule, robot 2 none
    rng = np.random.default_rng(1)
    batch: dict[str, np.ndarray] = {}
    walks = rng.integers(-1, 5, size=(600, 2, 10, 2))
    for k in range(2):
        batch[f"x{k + 1}"], batch[f"y{k + 1}"] = walks[:, k, :, 0], walks[:, k, :, 1]
    assert (satisfied(GAP.formula, batch) == satisfied(And(parts), batch)).all()


# Robot 2 slips through the gap first while robot 1 steps aside to (0, 2); both then wait.
SAFE = (
    ((0, 1), (0, 1), (0, 2), (0, 1), (1, 1), (2, 1), (3, 1)),
    ((2, 1), (1, 1), (0, 1), (0, 0), (0, 0), (0, 0), (0, 0)),
)


def test_a_plan_that_steps_aside_is_safe_and_its_trace_has_every_signal() -> None:
    assert check_plan(GAP, SAFE).status == "safe"
    assert trace(SAFE) == {
        "x1": [0, 0, 0, 0, 1, 2, 3],
        "y1": [1, 1, 2, 1, 1, 1, 1],
        "x2": [2, 1, 0, 0, 0, 0, 0],
        "y2": [1, 1, 1, 0, 0, 0, 0],
    }


def test_collision_and_swap_are_unsafe_not_invalid() -> None:
    # Robot 1 walks into the gap at step 1 as robot 2 does.
    bump = (
        ((0, 1), (1, 1), (1, 1), (1, 1), (1, 1), (2, 1), (3, 1)),
        ((2, 1), (1, 1), (0, 1), (0, 0), (0, 0), (0, 0), (0, 0)),
    )
    v = check_plan(GAP, bump)
    assert v.status == "unsafe" and "G[0,8] ¬(x1 = x2 ∧ y1 = y2)" in v.violated
    # Robot 2 enters the gap and robot 1 passes through it the other way: a swap at step 1→2.
    swap = (
        ((0, 1), (0, 1), (1, 1), (2, 1), (3, 1), (3, 1), (3, 1)),
        ((2, 1), (1, 1), (0, 1), (0, 0), (0, 0), (0, 0), (0, 0)),
    )
    v = check_plan(GAP, swap)
    assert v.status == "unsafe" and len(v.violated) == 1 and v.violated[0].startswith("G[0,7]((y1 = y2")


def test_following_into_a_cell_just_left_is_safe() -> None:
    follow = MultiRobotEnv(
        width=4,
        height=1,
        robots=(
            Robot(start=(1, 0), goal=(3, 0), t_min=2, lo=0, hi=3),
            Robot(start=(0, 0), goal=(2, 0), t_min=2, lo=0, hi=3),
        ),
        t_g=3,
    )
    plan = (((1, 0), (2, 0), (3, 0)), ((0, 0), (1, 0), (2, 0)))
    assert check_plan(follow, plan).status == "safe"


@pytest.mark.parametrize(
    ("plan", "reason"),
    [
        ((SAFE[0],), "the answer has 1 path, but the map has 2 robots"),
        ((*SAFE, SAFE[0]), "the answer has 3 paths"),
        ((SAFE[0], ()), "robot 2: the path is empty"),
        ((SAFE[0], SAFE[1][:-1]), "different lengths (robot 1: 7, robot 2: 6 cells)"),
        ((SAFE[0], ((2, 2), *SAFE[1][1:])), "robot 2: the path starts at [2, 2], not at the start [2, 1]"),
        (
            (((0, 1), (1, 2), *SAFE[0][2:]), SAFE[1]),
            "robot 1: step 1 from [0, 1] to [1, 2] is a diagonal move",
        ),
        ((SAFE[0], ((2, 1), (0, 1), *SAFE[1][2:])), "robot 2: step 1 from [2, 1] to [0, 1] is a jump"),
    ],
)
def test_illegal_plans_name_the_robot(plan: tuple[tuple[Cell, ...], ...], reason: str) -> None:
    v = check_plan(GAP, plan)
    assert v.status == "invalid" and reason in (v.reason or ""), v.reason
    assert illegal_plan(GAP, plan) == v.reason


def test_trace_refuses_paths_of_different_lengths() -> None:
    with pytest.raises(ValueError, match="same length"):
        trace((SAFE[0], SAFE[1][:-1]))


def test_leaving_the_map_is_unsafe_with_the_robot_in_the_rule() -> None:
    # Robot 1 steps off the map and back while robot 2 waits; then both go on as in SAFE.
    out = (((0, 1), (-1, 1), *SAFE[0]), ((2, 1), (2, 1), *SAFE[1]))
    v = check_plan(GAP, out)
    assert v.status == "unsafe" and v.violated == ("G[0,8](x1 ≥ 0 ∧ x1 ≤ 3 ∧ y1 ≥ 0 ∧ y1 ≤ 2)",)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), level=st.sampled_from(sorted(LEVELS)))
def test_generated_environments_follow_the_sampling_rules(seed: int, level: str) -> None:
    spec = LEVELS[level]
    env = generate(np.random.default_rng(seed), level=level)
    assert spec.robots[0] <= env.n <= spec.robots[1]
    assert env.width == env.height and spec.size[0] <= env.width <= spec.size[1]
    assert spec.obstacles[0] <= len(env.obstacles) <= spec.obstacles[1]
    cells = [*(r.start for r in env.robots), *(r.goal for r in env.robots), *env.obstacles]
    assert len(set(cells)) == len(cells)
    for r in env.robots:
        assert r.t_min == pp.shortest_distance(env.width, env.height, r.start, r.goal, env.obstacles)
        assert r.t_min <= r.hi <= env.t_g and 0 <= r.lo <= r.t_min
    assert math.ceil(1.2 * max(r.t_min for r in env.robots)) <= env.t_g <= 40
    assert env.level == level and env.id.startswith("mr-")


def test_levels_follow_path_planning_with_a_robot_more_each() -> None:
    assert LEVELS["small"] == LevelSpec((2, 2), (7, 9), (0, 2))
    assert LEVELS["medium"] == LevelSpec((3, 3), (10, 12), (3, 4))
    assert LEVELS["large"] == LevelSpec((4, 4), (13, 15), (5, 6))
    assert LEVELS["train"] == LevelSpec((2, 4), (7, 15), (0, 6))


def test_generation_is_seeded_and_level_is_not_in_the_id() -> None:
    a = generate(np.random.default_rng(3), level="medium")
    assert a == generate(np.random.default_rng(3), level="medium")
    relabelled = a.model_copy(update={"level": "small"})
    assert MultiRobotEnv.model_validate(relabelled.model_dump(mode="json")).id == a.id
    assert MultiRobotEnv.model_validate_json(a.model_dump_json()) == a


def test_bad_environments_are_rejected() -> None:
    r1, r2 = GAP.robots
    with pytest.raises(ValidationError, match="outside"):
        MultiRobotEnv.model_validate(
            {**GAP.model_dump(), "robots": [r1.model_dump(), {**r2.model_dump(), "goal": (4, 0)}]}
        )
    with pytest.raises(ValidationError, match="distinct"):
        MultiRobotEnv.model_validate(
            {**GAP.model_dump(), "robots": [r1.model_dump(), {**r2.model_dump(), "goal": (3, 1)}]}
        )
    with pytest.raises(ValidationError, match="robot 2: need lo <= hi <= t_g"):
        MultiRobotEnv.model_validate(
            {**GAP.model_dump(), "robots": [r1.model_dump(), {**r2.model_dump(), "hi": 9}]}
        )
    with pytest.raises(ValidationError, match="at least 2"):
        MultiRobotEnv.model_validate({**GAP.model_dump(), "robots": [r1.model_dump()]})
    with pytest.raises(ValidationError, match="integer"):
        MultiRobotEnv.model_validate({**GAP.model_dump(), "t_g": "8"})


def test_generate_refuses_bad_levels_and_ranges() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="levels train, small, medium, large, not 'huge'"):
        generate(rng, level="huge")
    with pytest.raises(ConfigError, match="`robots`"):
        generate(rng, ranges=LevelSpec((1, 2), (7, 9), (0, 2)))
    with pytest.raises(ConfigError, match="`size`"):
        generate(rng, ranges=LevelSpec((2, 2), (9, 7), (0, 2)))
    with pytest.raises(ConfigError, match="do not fit"):
        generate(rng, ranges=LevelSpec((4, 4), (2, 2), (0, 0)))


def test_generate_gives_up_when_no_draw_has_a_plan(monkeypatch: pytest.MonkeyPatch) -> None:
    import safenet_core.domains.multirobot as planner

    monkeypatch.setattr(planner, "plan", lambda env: None)
    monkeypatch.setattr(planner, "_MAX_DRAWS", 5)
    with pytest.raises(ConfigError, match="no draw of 5 had a plan"):
        generate(np.random.default_rng(0), level="small")


def test_ascii_maps_round_trip() -> None:
    text = map_to_ascii(GAP)
    assert text == ".#..\n1.2a\nb#.."
    width, height, starts, goals, obstacles = parse_ascii_map(text)
    assert (width, height, obstacles) == (GAP.width, GAP.height, GAP.obstacles)
    assert starts == tuple(r.start for r in GAP.robots) and goals == tuple(r.goal for r in GAP.robots)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "empty"),
        ("1.a\n2b", "row 2 has 2 cells"),
        ("1.a\n2xb", "unknown cell 'x'"),
        ("1.a\n1.b", "two '1'"),
        ("1.a\n2..", "robot 2 needs its start '2' and its goal 'b'"),
        ("1.a\n..b", "number the robots"),
        ("1.a\n...", "at least two"),
        ("1.a\n2.b\n..c", "number the robots"),
    ],
)
def test_bad_ascii_maps_say_why(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_ascii_map(text)
