"""One drawer per scene kind, chosen from one table: no other workbench file compares scene kinds.

Issue 26: what were task-name branches had become 17 ``scene.kind == "stack"/"grid"`` branches in
5 workbench files. Each kind is now one module of ``workbench/scenes/`` behind
:data:`workbench.scenes.DRAWERS`; these tests keep it so: the sources are read with ``ast``, and
every kind of the ``SceneKind`` literal must have a drawer with every hook, each of which runs.
"""

from __future__ import annotations

import ast
import inspect
from pathlib import Path
from typing import Any, get_args

import pytest

from safenet_core.errors import ConfigError
from safenet_core.tasks import Scene, SceneKind
from workbench.scenes import DRAWERS, Drawer, drawer_for
from workbench.scenes.common import KeyActions

ROOT = Path(__file__).resolve().parents[2]
TABLE = Path("workbench/scenes/__init__.py")
KINDS = frozenset(get_args(SceneKind))


def kind_comparisons(root: Path = ROOT) -> list[str]:
    """Every comparison of a value with a scene kind's name (``x.kind == "grid"``, ``k != "stack"``,
    ``k in ("stack", …)``, ``case "grid":``) in the workbench's sources, as ``path:line``."""
    found = []
    for path in sorted((root / "workbench").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            values: list[Any] = []
            if isinstance(node, ast.Compare):
                values = [node.left, *node.comparators]
                values += [e for v in values if isinstance(v, ast.Tuple | ast.List | ast.Set) for e in v.elts]
            elif isinstance(node, ast.Match):
                values = [
                    p.value for c in node.cases for p in ast.walk(c.pattern) if isinstance(p, ast.MatchValue)
                ]
            if any(isinstance(v, ast.Constant) and v.value in KINDS for v in values):
                found.append(f"{path.relative_to(root)}:{node.lineno}")
    return found


def test_scene_kinds_are_compared_in_the_one_table_only() -> None:
    # At 88f491f (before the drawers) this listed 18 lines in 6 files: app.py (4), controller.py,
    # panels/annotate.py (the Wait button), replay.py, scene.py (6) and views.py (5).
    outside = [w for w in kind_comparisons() if not w.startswith(f"{TABLE}:")]
    assert outside == [], "scene kinds compared outside workbench/scenes/__init__.py:\n" + "\n".join(outside)


@pytest.mark.parametrize(
    "text",
    [
        'if scene.kind == "stack":\n    pass\n',
        'ok = layout.kind != "grid"\n',
        'ok = kind in ("stack", "grid")\n',
        'match scene.kind:\n    case "grid":\n        pass\n',
    ],
    ids=["equal", "not-equal", "in", "match"],
)
def test_the_scan_finds_a_kind_comparison(tmp_path: Path, text: str) -> None:
    (tmp_path / "workbench").mkdir()
    (tmp_path / "workbench" / "views.py").write_text("import os\n" + text, encoding="utf-8")
    assert kind_comparisons(tmp_path) == ["workbench/views.py:2"]


def test_the_scan_leaves_record_kinds_alone(tmp_path: Path) -> None:
    (tmp_path / "workbench").mkdir()
    text = 'golden = r.kind == "golden"\nnode = f"{root}/stack"\n'
    (tmp_path / "workbench" / "views.py").write_text(text, encoding="utf-8")
    assert kind_comparisons(tmp_path) == []


# -- every kind has a drawer with every hook -----------------------------------------------------


HOOKS = sorted(n for n, v in vars(Drawer).items() if not n.startswith("_") and inspect.isfunction(v))
ATTRIBUTES = sorted(n for n in Drawer.__annotations__)


def test_the_table_has_a_drawer_for_every_kind_of_the_literal_and_nothing_else() -> None:
    assert set(DRAWERS) == KINDS
    assert {"draw", "update", "replay_frame", "keys", "guide_html", "figure"} <= set(HOOKS)


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_each_drawer_has_every_hook_with_the_protocols_parameters(kind: str) -> None:
    drawer = DRAWERS[kind]
    assert drawer.kind == kind
    for name in ATTRIBUTES:
        assert hasattr(drawer, name), f"the {kind} drawer has no {name}"
    for name in HOOKS:
        hook = getattr(drawer, name, None)
        assert callable(hook), f"the {kind} drawer has no hook {name}"
        want = list(inspect.signature(getattr(Drawer, name)).parameters)[1:]  # less self
        assert list(inspect.signature(hook).parameters) == want, f"{kind}.{name}"


def test_an_unknown_kind_names_the_kinds_there_are() -> None:
    with pytest.raises(ConfigError, match="draws 'stack' and 'grid' scenes, not 'graph'"):
        drawer_for(Scene(kind="graph"))


# -- and every hook runs, for an environment of each kind -----------------------------------------

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")


def _entries() -> list[Any]:
    from workbench.catalog import demo_catalog

    seen: dict[tuple[str, int], Any] = {}
    for e in demo_catalog():  # one environment of each kind, and a grid with several robots
        seen.setdefault((e.scene.kind, min(len(e.scene.agents), 2)), e)
    return list(seen.values())


@pytest.mark.gui
@pytest.mark.parametrize("entry", _entries(), ids=lambda e: f"{e.scene.kind}-{e.task}")
def test_every_hook_of_a_kinds_drawer_runs_on_an_environment_of_it(scene: Any, entry: Any) -> None:
    from workbench.catalog import PlanSet
    from workbench.replay import PLANNER, side_for

    layout = entry.scene
    drawer = drawer_for(layout)
    clicks: list[object] = []
    part = drawer.annotation_part(scene, "/t", on_pick=clicks.append)
    drawer.draw(part, entry, layout)
    start = drawer.start(layout)
    assert drawer.step(layout, start) == 0
    plan = entry.suggest()
    drawer.update(
        part, layout, plan, entry.check(plan), t=drawer.step(layout, plan), finished=True, agent=None
    )
    assert part.nodes()
    part.clear()
    assert part.nodes() == []

    calls: list[object] = []
    actions = KeyActions(
        place=lambda b: calls.append(("place", b)),
        move=lambda c: calls.append(("move", c)),
        move_by=calls.append,
        wait=lambda: calls.append("wait"),
        select_agent=calls.append,
    )
    keys = drawer.keys(layout, actions)
    assert keys and len({k.label for k in keys}) == len(keys)
    keys[0].action()
    assert calls
    # A click chose a step: a stack places the block, a grid moves the robot to the cell.
    calls.clear()
    drawer.pick(plan[-1], actions)
    assert calls == [({"stack": "place", "grid": "move"}[layout.kind], plan[-1])]

    side = side_for(entry, PLANNER, PlanSet(), None)
    replay = drawer.replay_part(scene, "/r", on_click=None)
    drawer.draw_replay(replay, layout, (side, side), window=entry.goal_window, labels=True, check=entry.check)
    n = drawer.replay_length(layout, (side, side))
    assert n >= 1
    for t in range(n + 1):
        drawer.replay_frame(replay, t)
    assert replay.nodes()
    replay.clear()
    assert replay.nodes() == []

    for text in (drawer.size_text(layout), drawer.guide_html(layout), drawer.typed_note_html(layout)):
        assert isinstance(text, str)
    assert all(isinstance(s, str) for s in (*drawer.keys_help(layout), *drawer.replay_marks_html(layout)))
    assert isinstance(drawer.can_wait, bool)

    pytest.importorskip("matplotlib")
    assert drawer.figure(entry, (side, side), "png").startswith(b"\x89PNG")
