"""Pure views: the panels' HTML, the team summary and the records plot."""

from __future__ import annotations

import string
from pathlib import Path

import pytest

from safenet_core.annotation.sessions import Session
from safenet_core.errors import ConfigError
from safenet_core.tasks import Scene, SceneAgent
from workbench.catalog import PlanSet, demo_catalog
from workbench.controller import AnnotationController
from workbench.replay import PLANNER, Replayer
from workbench.scene import scene_of
from workbench.views import (
    constraints_html,
    env_label,
    guide_html,
    keys_help_html,
    records_plot_svg,
    replay_info_html,
    summary_html,
    typed_error_html,
    verdict_html,
)


def test_summary_counts_per_annotator_and_team(tmp_path: Path) -> None:
    catalog = demo_catalog()
    session = Session(tmp_path, "s")
    now = [1000.0]
    for who, n, spent in (("ann", 3, 30.0), ("bob", 1, 12.0)):
        ctl = AnnotationController(catalog, session, who, clock=lambda: now[0])
        for env_id in catalog.ids()[:n]:
            ctl.open(env_id)
            ctl.suggest()
            now[0] += spent
            ctl.submit()
    ann = [r for r in session.records if r.annotator == "ann"]
    session.retract(ann[0].record_id, "ann", "oops")
    session.review(ann[1].record_id, "bob", "reject", "wrong")
    html = summary_html(session)
    rows = {cells[0]: cells[1:] for cells in _rows(html)}
    assert rows["ann"] == ["2", "0", "1", "0 / 1", "30 s"]
    assert rows["bob"] == ["1", "0", "0", "0 / 0", "12 s"]
    assert rows["<b>team</b>"] == ["3", "0", "1", "0 / 1", "30 s"]
    svg = records_plot_svg(session.log[:0])
    assert "no records yet" in svg
    plot = records_plot_svg([r for r in session.log if r.kind == "golden"])
    assert plot.count("<polyline") == 2 and "ann (3)" in plot and "bob (1)" in plot


def _rows(html: str) -> list[list[str]]:
    import re

    out = []
    for tr in re.findall(r"<tr>(.*?)</tr>", html):
        cells = re.findall(r"<td>(.*?)</td>", tr)
        if cells:
            out.append(cells)
    return out


def test_labels_guides_and_keys_follow_the_scene_kind_not_the_task() -> None:
    catalog = demo_catalog()
    stack = catalog.filtered(task="blockworld")[0]
    grid = catalog.filtered(task="pathplanning")[0]
    assert env_label(stack, scene_of(stack), {stack.id}) == (
        f"✓ blockworld · {stack.level} · {len(stack.blocks)} blocks · {stack.id}"
    )
    w, h = grid.env.width, grid.env.height
    assert env_label(grid, scene_of(grid), set(), {grid.id}).startswith(
        f"⚑ pathplanning · {grid.level} · {w}×{h}"
    )
    robots = Scene(
        kind="grid",
        width=4,
        height=3,
        agents=(SceneAgent("R1", (0, 0), (3, 2)), SceneAgent("R2", (3, 0), (0, 2))),
    )
    assert "4×3 · 2 robots" in env_label(grid, robots, set())
    assert "letter" in keys_help_html(scene_of(stack)) and "arrow keys" in keys_help_html(robots)
    assert "Build the stack" in guide_html(scene_of(stack)) and "Move the robot" in guide_html(scene_of(grid))
    # Several robots: their own guide, naming each robot's colour (issue 25 item 20).
    assert "Move every robot" in guide_html(robots) and "R1</b> is red" in guide_html(robots)


def test_check_views_escape_and_show_experts_more() -> None:
    catalog = demo_catalog()
    entry = catalog.filtered(task="blockworld")[0]
    check = entry.check([entry.blocks[0]])
    plain = verdict_html(check, t=1, saved=None, expert=False)
    assert 'id="verdict"' in plain and "step 1" in plain and "reward" not in plain
    assert "reward" in verdict_html(check, t=1, saved=None, expert=True)
    assert "ρ" not in constraints_html(check, expert=False) and "ρ = " in constraints_html(check, expert=True)
    caret = typed_error_html(ConfigError("bad <b>\n  | x\n    ^"))
    assert "&lt;b&gt;" in caret and 'id="parse-caret"' in caret and "^" in caret


@pytest.mark.parametrize("column", [0, 5, 60, 119, 120])
def test_a_long_parse_errors_line_is_cut_around_the_caret_which_stays_under_its_character(
    column: int,
) -> None:
    import html
    import re

    source = "".join(chr(ord("a") + k % 26) for k in range(120))
    err = ConfigError(f"line 1, column {column + 1}: bad\n1 | {source}\n{' ' * (4 + column)}^")
    text = html.unescape(re.sub(r"<[^>]+>", "", typed_error_html(err).split("<pre", 1)[1].split(">", 1)[1]))
    shown, marker = text.split("\n")[:2]
    at = marker.index("^")
    assert len(shown) <= 4 + 36 + 2  # the gutter, the window and two cut marks
    if column < len(source):
        assert shown[at] == source[column]
    else:  # the caret just past the end (a missing closing bracket)
        assert at == len(shown) and shown.endswith(source[-5:])


def test_replay_marks_name_each_side_by_its_shape() -> None:
    catalog = demo_catalog()
    replayer = Replayer(catalog, PlanSet())
    grid = catalog.filtered(task="pathplanning")[0]
    left, right = replayer.pair(grid, PLANNER, PLANNER)
    assert "red triangle" in replay_info_html(scene_of(grid), left, right)
    stack = catalog.filtered(task="blockworld")[0]
    a, b = replayer.pair(stack, PLANNER, PLANNER)
    assert "left stack" in replay_info_html(scene_of(stack), a, b)
    robots = Scene(kind="grid", agents=(SceneAgent("R1", (0, 0), (1, 0)), SceneAgent("R2", (1, 1), (0, 1))))
    assert "triangles" in replay_info_html(robots, left, right)


def test_the_summary_of_a_large_team_is_one_pass_and_stays_small(tmp_path: Path) -> None:
    """3,000 annotators on 3,000 records took 2 s and 680 KB per save (rebuilt in every tab)."""
    from safenet_core.annotation.sessions import Record, new_record_id

    session = Session(tmp_path, "s", check=False)
    for i in range(300):
        session.append(
            Record(
                record_id=new_record_id(),
                kind="golden",
                env_id="bw-1",
                task="blockworld",
                trajectory=(string.ascii_letters[i // 52], string.ascii_letters[i % 52]),  # 300 distinct
                status="safe",
                reward=1.0,
                violated=(),
                annotator=f"a{i % 30:02d}" if i < 290 else "zed",
                started_at=1.0,
                saved_at=2.0 + i,
                seconds=3.0,
            )
        )
    html = summary_html(session)
    rows = {cells[0]: cells[1:] for cells in _rows(html)}
    assert rows["<b>team</b>"] == ["300", "0", "0", "0 / 0", "3 s"]
    assert "zed" not in rows and len(rows) == 21  # the 20 busiest and the team
    assert "… and 11 more annotators" in html
    assert html.count("<polyline") == 8 and "23 more annotators not drawn" in html
    assert len(html) < 20_000
