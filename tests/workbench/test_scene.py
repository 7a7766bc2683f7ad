"""Scenes drawn on a real in-process viser server: by scene kind, a grid of several agents, click seams."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from safenet_core.domains.common import Verdict
from safenet_core.errors import ConfigError
from safenet_core.tasks import Scene, SceneAgent
from workbench.catalog import demo_catalog
from workbench.replay import ReplaySide
from workbench.scene import (
    AGENT_COLORS,
    BLOCK,
    COLORS,
    EnvScene,
    GridScene,
    ReplayScene,
    agent_paths,
    scene_of,
)

pytestmark = pytest.mark.gui

ROBOTS = Scene(
    kind="grid",
    width=5,
    height=4,
    obstacles=((2, 1),),
    agents=(
        SceneAgent("R1", (0, 0), (4, 0)),
        SceneAgent("R2", (4, 3), (0, 3)),
        SceneAgent("R3", (0, 3), (4, 3)),
    ),
)


def test_the_annotation_scene_draws_a_stack_or_a_grid_by_kind_and_reports_clicks(scene: Any) -> None:
    clicked: list[object] = []
    view = EnvScene(scene, "/annotate", on_pick=clicked.append)
    catalog = demo_catalog()
    stack = catalog.filtered(task="blockworld")[0]
    view.draw(stack)
    assert set(view.stack.boxes) == set(stack.blocks) and view.grid.cells is None
    view.stack.click(stack.blocks[0])  # what a click on /annotate/stack/blocks/<label> reports
    grid = catalog.filtered(task="pathplanning")[0]
    view.draw(grid)
    assert view.stack.boxes == {} and set(view.grid.robots) == {"robot"} and view.layout == scene_of(grid)
    h = grid.env.height
    view.grid.click_instance(3 * h + 1)  # instances are x-major
    view.grid.click_instance(None)  # a click that hit no instance
    assert clicked == [stack.blocks[0], (3, 1)]
    start = tuple(grid.env.start)
    view.update([start], grid.check([start]), t=0, finished=False)
    assert view.grid.hints  # the moves open to the robot


def test_a_grid_of_several_agents_gives_each_its_colour_start_goal_and_path(scene: Any) -> None:
    grid = GridScene(scene, "/grid")
    grid.draw(ROBOTS, window=(2, 6))
    assert list(grid.robots) == ["R1", "R2", "R3"] and len(grid.goals) == 3
    assert [grid.styles[n].color for n in grid.robots] == list(AGENT_COLORS[:3])
    plan = [
        ((0, 0), (1, 0), (2, 0)),
        ((4, 3), (3, 3), (3, 3)),
        ((0, 3), (0, 2), (1, 2)),
    ]  # one path per agent
    paths = agent_paths(ROBOTS, plan)
    assert paths == {
        "R1": [(0, 0), (1, 0), (2, 0)],
        "R2": [(4, 3), (3, 3), (3, 3)],
        "R3": [(0, 3), (0, 2), (1, 2)],
    }
    grid.update(paths, 2)
    assert [tuple(grid.robots[n].position[:2]) for n in ("R1", "R2", "R3")] == [
        (2.0, 0.0),
        (3.0, 3.0),
        (1.0, 2.0),
    ]
    assert all(tuple(g.color) == COLORS["goal_in"] for g in grid.goals)  # step 2 is inside [2, 6]
    assert set(grid.paths) == {"R1", "R2", "R3"}


def test_a_replay_of_several_agents_draws_each_side_in_the_agents_colours(scene: Any) -> None:
    replay = ReplayScene(scene)
    left = ReplaySide(
        "planner", Verdict(status="safe"), (((0, 0), (1, 0)), ((4, 3), (3, 3)), ((0, 3), (0, 2)))
    )
    right = ReplaySide("model", Verdict(status="unsafe"), (((0, 0),), ((4, 3),), ((0, 3),)))
    replay.draw(ROBOTS, (left, right))
    assert set(replay.grid.robots) == {f"{side}/R{i}" for side in ("left", "right") for i in (1, 2, 3)}
    assert replay.grid.styles["left/R2"].color == replay.grid.styles["right/R2"].color == AGENT_COLORS[1]
    assert (
        replay.grid.styles["right/R2"].shape == "disc" and replay.grid.styles["left/R2"].shape == "triangle"
    )
    replay.frame(1)
    assert tuple(replay.grid.robots["left/R1"].position[:2]) == (1.0, 0.0)
    assert tuple(replay.grid.robots["right/R1"].position[:2]) == (0.0, 0.0)
    assert replay.grid.info is not None and "triangles safe · discs unsafe" in replay.grid.info.text
    replay.clear()
    assert replay.nodes() == []


def test_a_scene_kind_the_workbench_does_not_know_is_refused(scene: Any) -> None:
    side = ReplaySide("planner", Verdict(status="safe"), ())
    with pytest.raises(ConfigError, match="'stack' and 'grid'"):
        ReplayScene(scene).draw(Scene(kind="graph"), (side, side))


def test_no_node_of_a_draw_reuses_a_name_of_an_earlier_draw(scene: Any) -> None:
    # Issue 25: a name that was a marker (``start``, ``robots/left``) and became an implicit parent
    # frame of the next scene (``start/R1``, ``robots/left/R1``) kept its old transform in the
    # browser. Every draw now lives in a subtree of its own, so no name is ever reused.
    single = Scene(
        kind="grid", width=4, height=3, obstacles=(), agents=(SceneAgent("robot", (1, 1), (3, 2)),)
    )
    env = EnvScene(scene, "/annotate", on_pick=lambda _step: None)
    replay = ReplayScene(scene, "/replay")
    seen: set[str] = set()
    for layout in (single, ROBOTS, single, ROBOTS):
        steps = [layout.agents[0].start] if len(layout.agents) == 1 else [(a.start,) for a in layout.agents]
        env.grid.draw(layout)
        env.grid.update(agent_paths(layout, steps), 0)
        side = ReplaySide("planner", Verdict(status="safe"), tuple(steps))
        replay.draw(layout, (side, side))
        replay.frame(0)
        names = {n.name for n in env.nodes() + replay.nodes()}
        ancestors = {"/".join(n.split("/")[:k]) for n in names for k in range(2, n.count("/") + 1)}
        assert not (names | ancestors) & seen, "a node or its parent frame reuses an earlier draw's name"
        seen |= names


def test_a_new_draw_leaves_nothing_of_the_one_before_in_the_scene(scene: Any) -> None:
    # Found measuring issue 25's key latency: a draw's nodes were removed, but the group frames
    # above them (``/annotate/grid/d2/obstacles``…, made by viser for a node's missing parents)
    # stayed, so every environment opened left 3 to 5 empty frames that each tab kept and
    # traversed on every frame of the session. (The scene API's own registry of live nodes.)
    def live() -> set[str]:
        return set(scene._handle_from_node_name)

    catalog = demo_catalog()
    stack, grid = catalog.filtered(task="blockworld")[0], catalog.filtered(task="pathplanning")[0]
    view = EnvScene(scene, "/annotate", on_pick=lambda _step: None)
    replay = ReplayScene(scene, "/replay")
    side = ReplaySide("planner", Verdict(status="safe"), (tuple(grid.env.start),))
    counts = set()
    for _ in range(4):  # the first round adds each part's own frame (``/annotate/grid``), once
        view.draw(grid)
        view.draw(stack)
        replay.draw(scene_of(grid), (side, side))
        counts.add(len(live()))
    assert len(counts) == 1, f"nodes left behind by earlier draws: {sorted(counts)}"


# -- issue 25 item 13: the block-world replay ---------------------------------------------------


def _unsafe_block_replay() -> tuple[Any, tuple[ReplaySide, ReplaySide]]:
    """A generated block world, an unsafe plan (left) and the planner's safe one (right)."""
    import numpy as np

    from safenet_core.annotation.sides import steps_side
    from safenet_core.tasks import get_task
    from safenet_core.tasks.entries import entry_from_env

    task = get_task("blockworld")
    rng = np.random.default_rng(5)
    for _ in range(50):
        env = task.generate(rng, "all")
        good = task.solve(env)
        if good is None or len(good) < 5:
            continue
        entry = entry_from_env(env)
        bad = steps_side(entry, "noisy", task.perturb(env, good, rng, 1))
        if bad.verdict.status == "unsafe":
            return entry, (bad, steps_side(entry, "planner", good))
    raise AssertionError("no unsafe block-world plan in 50 environments")


def _screen_up(cam: Any, p: Sequence[float]) -> float:
    """How high a world point appears on screen (tangent of its angle above the view's centre)."""
    import numpy as np

    pos, look = np.asarray(cam.position, float), np.asarray(cam.look_at, float)
    f = (look - pos) / np.linalg.norm(look - pos)
    r = np.cross(f, (0.0, 0.0, 1.0))
    u = np.cross(r / np.linalg.norm(r), f)
    d = np.asarray(p, float) - pos
    return float(d @ u / (d @ f))


def _corners(center: Sequence[float], half: float) -> list[tuple[float, float, float]]:
    x, y, z = center
    return [(x + a, y + b, z + c) for a in (-half, half) for b in (-half, half) for c in (-half, half)]


def test_a_block_replay_marks_the_unsafe_stack_and_shows_the_safe_one_done(scene: Any) -> None:
    from workbench.scene import draw_replay

    entry, sides = _unsafe_block_replay()
    replay = ReplayScene(scene)
    draw_replay(replay, entry, sides)
    n = len(entry.blocks)
    replay.frame(n)
    broken = entry.check(list(sides[0].steps)).violated_blocks
    assert broken
    left = {b: tuple(box.color) for b, box in replay.left.boxes.items()}
    assert {b for b, c in left.items() if c == COLORS["violated"]} == set(broken)
    assert all(tuple(box.color) == COLORS["safe"] for box in replay.right.boxes.values())


def test_a_block_replay_never_hides_a_placed_block_behind_an_unplaced_one(scene: Any) -> None:
    from workbench.scene import draw_replay

    entry, sides = _unsafe_block_replay()
    replay = ReplayScene(scene)
    cam = draw_replay(replay, entry, sides)
    replay.frame(1)  # one block on each stack, the others in the row in front of it
    for stack, side in ((replay.left, sides[0]), (replay.right, sides[1])):
        bottom = str(side.steps[0])
        placed = _corners(tuple(stack.boxes[bottom].position), BLOCK / 2)
        lowest = min(_screen_up(cam, p) for p in placed)
        for b, box in stack.boxes.items():
            if b != bottom:  # the row: its tops must stay below the stack's bottom on screen
                assert max(_screen_up(cam, p) for p in _corners(tuple(box.position), BLOCK / 2)) < lowest


def test_the_two_stacks_captions_are_source_over_verdict_under_each_own_stack(scene: Any) -> None:
    from workbench.scene import draw_replay

    entry, sides = _unsafe_block_replay()
    replay = ReplayScene(scene)
    draw_replay(replay, entry, sides)
    for stack, name, side in ((replay.left, "left", sides[0]), (replay.right, "right", sides[1])):
        assert stack.title is not None and stack.status is not None
        assert stack.title.text == f"{name}: {side.source}" and stack.status.text == side.verdict.status
        # Two lines at one point under the stack's own table: the source above, the verdict below.
        assert tuple(stack.title.position) == tuple(stack.status.position)
        assert stack.title.position[0] == pytest.approx(stack.offset[0])
