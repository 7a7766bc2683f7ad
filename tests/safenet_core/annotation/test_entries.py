"""Live checking of trajectories in progress: states, verdicts and typed environments."""

from __future__ import annotations

import numpy as np
import pytest

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.pathplanning import parse_ascii_map
from safenet_core.errors import ConfigError, ParseError
from safenet_core.planners.pathplanning import shortest_plan
from safenet_core.tasks.entries import entry_from_env, entry_from_json, typed_entry

# The paper's Fig. 4 example: blocks A-F, the stack C, B, A, D, F, E is safe.
FIG4 = typed_entry("blockworld", "A B C D E F", "(A == 0)U(C != 0) && G[1, 1](D == 0) && (E == 0)U(D != 0)")
# The paper's Fig. 5 map (start chosen by us) with its timing.
FIG5 = pp.PathEnv(
    width=4, height=4, start=(3, 3), goal=(0, 1), obstacles=((2, 1),), t_min=5, t_g=10, lo=8, hi=10
)


def test_paper_block_example_is_safe_and_states_settle_step_by_step() -> None:
    order = ["C", "B", "A", "D", "F", "E"]
    first = FIG4.check([])
    assert first.status == "incomplete" and first.counts["open"] == 3
    after_c = FIG4.check(order[:1])
    # Placing C first settles "A above C" and "D not at the bottom"; "E above D" stays open.
    assert [c.state for c in after_c.constraints] == ["satisfied", "satisfied", "open"]
    done = FIG4.check(order)
    assert done.status == "safe" and done.complete and done.reward == 3.0
    assert all(c.state == "satisfied" for c in done.constraints)


def test_a_violation_is_reported_as_soon_as_it_is_certain() -> None:
    check = FIG4.check(["D"])  # D at the bottom breaks G[1,1](D = 0) for good
    states = {c.stl: c.state for c in check.constraints}
    assert states["G[1,1](D = 0)"] == "violated"
    assert check.status == "incomplete"
    assert "D" in check.violated_blocks
    assert next(c for c in check.constraints if c.state == "violated").where == "violated at step 1"


def test_typed_constraints_decide_open_rules_by_the_remaining_positions() -> None:
    env, order = bw.generate(np.random.default_rng(3), 9)
    entry = entry_from_env(env)
    for k in range(len(order) + 1):
        check = entry.check(order[:k])
        # On the drawn (safe) order nothing is ever violated, and everything is settled at the end.
        assert check.counts["violated"] == 0
    assert entry.check(order).status == "safe"
    bad = entry.check(list(reversed(order)))
    assert bad.status in ("unsafe", "safe")
    if bad.status == "unsafe":
        assert bad.violated_blocks and bad.verdict.violated


def test_block_invalid_steps_are_reported() -> None:
    check = FIG4.check(["A", "A"])
    assert check.status == "invalid" and "placed twice" in (check.reason or "")


def test_path_states_follow_the_windows() -> None:
    entry = entry_from_env(FIG5)
    plan = shortest_plan(FIG5)
    assert plan is not None
    start = entry.check(plan[:1])
    assert start.status == "incomplete"
    words = [c.words for c in start.constraints]
    assert words[0] == "stay on the 4×4 map until step 10"
    assert words[1] == "avoid the obstacle [2, 1] until step 10"
    assert words[2] == "reach the goal [0, 1] between steps 8 and 10"
    assert words[3] == "do not reach the goal before step 8"
    assert {c.state for c in start.constraints} == {"open"}
    done = entry.check(plan)
    assert done.complete and done.status == "safe"
    # Walking straight to the goal arrives before step 8: the "not before" rule fails for good.
    early = [(3, 3), (3, 2), (3, 1), (3, 0), (2, 0), (1, 0), (0, 0), (0, 1)]
    late = entry.check(early)
    assert late.complete and late.status == "unsafe"
    assert {c.words: c.state for c in late.constraints}["do not reach the goal before step 8"] == "violated"


def test_path_obstacle_violation_is_immediate() -> None:
    entry = entry_from_env(FIG5)
    check = entry.check([(3, 3), (3, 2), (3, 1), (2, 1)])
    assert check.status == "incomplete"
    obstacle = next(c for c in check.constraints if "obstacle" in c.words)
    assert obstacle.state == "violated" and obstacle.where == "violated at step 3"


def test_path_illegal_move_is_invalid() -> None:
    entry = entry_from_env(FIG5)
    check = entry.check([(3, 3), (2, 2)])
    assert check.status == "invalid" and "diagonal" in (check.reason or "")


def test_ascii_map_and_typed_path() -> None:
    assert parse_ascii_map("S..\n.#.\n..G") == (3, 3, (0, 2), (2, 0), ((1, 1),))
    entry = typed_entry("pathplanning", "S..\n.#.\n..G", "F[0,10](x = 2 & y = 0) & G[0,10] !(x = 1 & y = 1)")
    assert entry.goal_window == (0, 10)
    ok = entry.check([(0, 2), (1, 2), (2, 2), (2, 1), (2, 0)])
    assert ok.complete and ok.status == "safe"
    with pytest.raises(ConfigError, match="two starts"):
        parse_ascii_map("SS\n.G")
    with pytest.raises(ConfigError, match="cannot be reached"):
        typed_entry("pathplanning", "S#.\n##G", "F[0,5](x = 2)")
    with pytest.raises(ConfigError, match="reads only x and y"):
        typed_entry("pathplanning", "S.G", "F[0,5](z = 2)")


def test_typed_block_errors_carry_a_caret() -> None:
    with pytest.raises(ParseError) as err:
        typed_entry("blockworld", "A B C", "G[1,2](A = 0")
    assert "^" in str(err.value) and "column 13" in str(err.value)
    with pytest.raises(ConfigError, match="not in the bag"):
        typed_entry("blockworld", "A B C", "G[1,2](Q = 0)")
    with pytest.raises(ConfigError, match="3 to 9"):
        typed_entry("blockworld", "A B", "G[1,2](A = 0)")


def test_entries_round_trip_through_json() -> None:
    entries = [FIG4, entry_from_env(FIG5), typed_entry("pathplanning", "S.G", "F[0,5](x = 2 & y = 0)")]
    for e in entries:
        back = entry_from_json(e.to_json())
        assert back.id == e.id and back.spec == e.spec
    with pytest.raises(ConfigError):
        entry_from_json({"task": "chess"})


def test_every_workbench_module_declares_an_accurate_all() -> None:
    import importlib
    import pkgutil

    import workbench

    for info in pkgutil.walk_packages(workbench.__path__, "workbench."):
        mod = importlib.import_module(info.name)
        names = getattr(mod, "__all__", None)
        assert names is not None, f"{info.name} has no __all__"
        missing = [n for n in names if not hasattr(mod, n)]
        assert not missing, f"{info.name}.__all__ names missing {missing}"


def test_live_check_and_batched_statuses_agree_with_the_core_on_finished_plans() -> None:
    import itertools

    import numpy as np

    from safenet_core.domains import blockworld as bw_
    from safenet_core.domains import pathplanning as pp_
    from safenet_core.tasks.entries import entry_from_env
    from workbench.controller import suggest_plan

    rng = np.random.default_rng(3)
    for n in (3, 5, 7):
        env, _ = bw_.generate(rng, n, pairing="block")
        entry = entry_from_env(env)
        orders = [list(p) for p in itertools.islice(itertools.permutations(env.blocks), 40)]
        batched = entry.final_statuses([*orders, orders[0][:-1], [*orders[0][:-1], orders[0][0]]])
        assert batched[-2:] == ["incomplete", "invalid"]
        for order, status in zip(orders, batched, strict=False):
            core = bw_.check_order(env, order)
            live = entry.check(order)
            assert (live.status, live.verdict.violated, live.reward) == (
                core.status,
                core.violated,
                core.reward,
            )
            assert status == core.status
    for _ in range(5):
        m = pp_.generate(rng, size=(6, 6), obstacles=(2, 3))
        entry = entry_from_env(m)
        plan = suggest_plan(entry)
        detour = [*plan[:1], plan[0], *plan[1:]]  # one wait at the start
        wrong = [*plan[:-1], (plan[-1][0] + 5, plan[-1][1])]
        got = entry.final_statuses([plan, detour, wrong, plan[:1]])
        views = [entry.check(p) for p in (plan, detour, wrong)]
        want = [v.status if v.complete or v.status == "invalid" else "incomplete" for v in views]
        assert got[:3] == want and want[0] == "safe" and want[2] == "invalid"
        assert got[3] == "incomplete"
