"""The Replay tab's controller without viser: sources per side, time, play/pause on a fake clock."""

from __future__ import annotations

import pytest

from workbench.catalog import Catalog, PlanSet, demo_catalog, demo_plans
from workbench.replay import PLANNER, ReplayController, Replayer


@pytest.fixture(scope="module")
def demo() -> tuple[Catalog, PlanSet]:
    catalog = demo_catalog()
    return catalog, demo_plans(catalog)


def test_each_side_keeps_its_pick_where_the_environment_has_it(demo: tuple[Catalog, PlanSet]) -> None:
    catalog, plans = demo
    rc = ReplayController(Replayer(catalog, plans))
    entry = catalog.filtered(task="pathplanning")[0]
    assert rc.sync(entry) == (PLANNER, "demo/noisy", "demo/planner")
    assert (rc.left, rc.right) == (PLANNER, "demo/noisy")  # the planner, then the next source
    rc.choose("right", "demo/planner")
    left, right = rc.show(entry)
    assert (left.source, right.source) == (PLANNER, "demo/planner")
    assert rc.drawn == (entry.id, PLANNER, "demo/planner") and rc.is_drawn(entry.id) and rc.t == 0
    other = catalog.filtered(task="blockworld")[0]
    assert not rc.is_current(other.id)
    rc.choose("left", "golden:nobody")  # a source this environment has no plan from
    rc.sync(other)
    assert (rc.left, rc.right) == (PLANNER, "demo/planner")


def test_time_steps_seeks_and_rewinds_within_the_replay(demo: tuple[Catalog, PlanSet]) -> None:
    catalog, plans = demo
    rc = ReplayController(Replayer(catalog, plans))
    entry = catalog.filtered(task="blockworld")[0]
    rc.show(entry)
    assert rc.length == len(entry.blocks)
    assert rc.seek(99) == rc.length and rc.seek(-3) == 0
    rc.playing = True
    assert rc.step() == 1 and not rc.playing  # a step pauses
    rc.seek(rc.length)
    assert rc.toggle() and rc.playing and rc.t == 0  # playing from the end starts again
    assert not rc.toggle() and not rc.playing  # pause keeps the step


def test_playback_moves_one_step_per_period_of_the_clock_and_stops_at_the_end(
    demo: tuple[Catalog, PlanSet],
) -> None:
    catalog, plans = demo
    now = [100.0]
    rc = ReplayController(Replayer(catalog, plans), clock=lambda: now[0])
    assert not rc.tick()  # not playing
    entry = catalog.filtered(task="pathplanning")[0]
    rc.show(entry)
    rc.speed = 4.0  # a step every 0.25 s
    rc.toggle()
    now[0] += 0.2
    assert not rc.tick() and rc.t == 0
    now[0] += 0.05
    assert rc.tick() and rc.t == 1
    for _ in range(rc.length + 2):
        now[0] += 0.25
        rc.tick()
    assert rc.t == rc.length and not rc.playing


def test_the_correction_queue_rank_puts_a_sources_worst_plans_first(demo: tuple[Catalog, PlanSet]) -> None:
    catalog, plans = demo
    replayer = Replayer(catalog, plans)
    ranks = {replayer.rank(e, "demo/noisy") for e in catalog}
    assert ranks == {0, 1, 2}  # invalid, unsafe and safe plans
    assert all(replayer.rank(e, "demo/planner") == 2 for e in catalog)
    assert replayer.rank(catalog.filtered(task="blockworld")[0], "no/such/source") == 3
