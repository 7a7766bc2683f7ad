"""Publication figures (the paper's Fig. 7): vector PDF/SVG and 300-dpi PNG of two plans.

Each domain's figure is drawn from real environments and plans classified by the core: a map
with both paths (offset, their step labels apart), the robot and obstacle where a rule breaks,
block world as two stacks, several robots each on their own cells.
"""

from __future__ import annotations

import importlib.util
import io
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import Any

import numpy as np
import pytest

from safenet_core.annotation.sides import PlanSide, plan_side, steps_side
from safenet_core.errors import ConfigError, MissingExtraError
from safenet_core.tasks import get_task
from safenet_core.tasks.entries import EnvEntry, entry_from_env

pytest.importorskip("matplotlib")

from safenet_core.figures import DPI, draw_figure, figure_format, render_figure, write_figure

SVG = "{http://www.w3.org/2000/svg}"
RED = (0xB7 / 255, 0x1C / 255, 0x1C / 255)  # a violated rule's obstacle or block


def _texts(svg: bytes) -> list[str]:
    """Every text element's text (SVG keeps text as text)."""
    root = ET.fromstring(svg)
    return ["".join(t.itertext()) for t in root.iter(f"{SVG}text")]


def _ids(svg: bytes) -> set[str]:
    return {e.get("id", "") for e in ET.fromstring(svg).iter()}


def _map(seed: int = 0) -> tuple[Any, EnvEntry]:
    env = get_task("pathplanning").generate(np.random.default_rng(seed), "small")
    return env, entry_from_env(env)


def _walk(a: tuple[int, int], b: tuple[int, int]) -> list[tuple[int, int]]:
    """Cells from a to b: along x, then along y."""
    (x, y), out = a, [a]
    while x != b[0]:
        x += 1 if b[0] > x else -1
        out.append((x, y))
    while y != b[1]:
        y += 1 if b[1] > y else -1
        out.append((x, y))
    return out


def _into_obstacle(env: Any) -> list[tuple[int, int]]:
    """A path from the start onto the nearest obstacle, then on to the goal."""
    start = tuple(env.start)
    ob = min((tuple(o) for o in env.obstacles), key=lambda o: abs(o[0] - start[0]) + abs(o[1] - start[1]))
    there = _walk(start, ob)
    return there + _walk(ob, tuple(env.goal))[1:]


def _sides(entry: EnvEntry, a: Sequence[Any], b: Sequence[Any]) -> tuple[PlanSide, PlanSide]:
    task = entry.domain
    return (
        plan_side(entry, "pre-trained", task.render_answer(tuple(a))),
        plan_side(entry, "fine-tuned", task.render_answer(tuple(b))),
    )


def test_a_map_figure_names_env_sources_verdicts_and_marks_the_broken_rule() -> None:
    env, entry = _map()
    crash = _into_obstacle(env)
    sides = _sides(entry, crash, get_task("pathplanning").solve(env))
    assert [s.verdict.status for s in sides] == ["unsafe", "safe"]
    svg = render_figure(entry, sides, "svg")
    texts = _texts(svg)
    joined = "\n".join(texts)
    assert entry.id in joined and "Path planning" in joined
    assert "pre-trained: unsafe" in texts and "fine-tuned: safe" in texts
    # The caption says which rule breaks and at which step (the reward machine's first violation).
    obstacles = {tuple(o) for o in env.obstacles}
    k = next(t for t, c in enumerate(crash) if c in obstacles)
    assert f"violated at step {k}" in " ".join(joined.split())
    # The obstacles it runs into are red, and the robot on the first one has the cross.
    fig = draw_figure(entry, sides)
    ax = fig.axes[0]
    red = [p for p in ax.patches if p.get_facecolor()[:3] == pytest.approx(RED)]
    assert {(p.get_x() + 0.5, p.get_y() + 0.5) for p in red} == set(crash) & obstacles
    crosses = [(ln.get_xdata()[0], ln.get_ydata()[0]) for ln in ax.lines if ln.get_marker() == "X"]
    assert any(abs(x - crash[k][0]) < 0.2 and abs(y - crash[k][1]) < 0.2 for x, y in crosses)
    assert {"path-0-0", "path-1-0"} <= _ids(svg)


def test_both_paths_on_one_route_keep_their_lines_and_step_labels_apart() -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    env, entry = _map(1)
    good = get_task("pathplanning").solve(env)
    sides = _sides(entry, good, good)  # the same cells: the worst case for collisions
    fig = draw_figure(entry, sides)
    FigureCanvasAgg(fig).draw()
    renderer = fig.canvas.get_renderer()
    ax = fig.axes[0]
    lines = {ln.get_gid(): ln for ln in ax.lines if ln.get_gid()}
    a, b = lines["path-0-0"], lines["path-1-0"]
    assert min(abs(np.asarray(a.get_xdata()) - np.asarray(b.get_xdata()))) > 0.15
    assert a.get_linestyle() != b.get_linestyle()
    boxes = {0: [], 1: []}  # type: dict[int, list[Any]]
    for t in ax.texts:
        gid = t.get_gid() or ""
        if gid.startswith("steps-"):
            boxes[int(gid.split("-")[1])].append(t.get_window_extent(renderer))
    assert len(boxes[0]) == len(boxes[1]) == len(set(good))  # every cell of a short path is numbered
    assert not [(p, q) for p in boxes[0] for q in boxes[1] if p.overlaps(q)]
    # Labels are legible: at least 5 pt (a 300-dpi print of the old screenshot had ~6 px numbers).
    assert min(t.get_fontsize() for t in ax.texts if (t.get_gid() or "").startswith("steps-")) >= 5


def test_a_long_path_is_numbered_sparingly_and_waits_are_one_label() -> None:
    env, entry = _map(2)
    good = list(get_task("pathplanning").solve(env))
    # Wait three steps at the start, then walk the planner's path: a 'k–m' label for the wait.
    waiting = [good[0]] * 3 + good
    side = steps_side(entry, "waits", waiting)
    fig = draw_figure(entry, (side, side))
    labels = [t.get_text() for t in fig.axes[0].texts if (t.get_gid() or "").startswith("steps-0-")]
    assert "0–3" in labels[0].split(",")
    assert len(labels) <= 13


def test_png_is_300_dpi_and_pdf_is_vector_with_the_env_in_its_title() -> None:
    image = pytest.importorskip("PIL.Image")
    env, entry = _map()
    sides = _sides(entry, _into_obstacle(env), get_task("pathplanning").solve(env))
    png = render_figure(entry, sides, "png")
    img = image.open(io.BytesIO(png))
    assert img.info["dpi"] == pytest.approx((DPI, DPI), abs=0.01)
    assert img.width >= 3.5 * DPI and img.height >= 3.5 * DPI  # a column wide, the map in full
    pdf = render_figure(entry, sides, "pdf")
    assert pdf.startswith(b"%PDF") and b"/Subtype /Image" not in pdf
    assert f"/Title ({entry.id}: pre-trained vs fine-tuned)".encode() in pdf
    assert render_figure(entry, sides, "pdf") == pdf  # no creation date: the same plans, the same file


def test_an_invalid_plan_is_drawn_up_to_its_last_legal_step_with_the_reason() -> None:
    env, entry = _map()
    good = list(get_task("pathplanning").solve(env))
    diagonal = [*good[:2], (good[1][0] + 1, good[1][1] + 1)]
    sides = _sides(entry, diagonal, good)
    assert sides[0].verdict.status == "invalid"
    texts = " ".join(" ".join(_texts(render_figure(entry, sides, "svg"))).split())
    assert "pre-trained: invalid (" in texts and "diagonal" in texts and "drawn up to step 1" in texts


def _blocks_unsafe() -> tuple[EnvEntry, tuple[PlanSide, PlanSide]]:
    task = get_task("blockworld")
    rng = np.random.default_rng(5)
    for _ in range(50):
        env = task.generate(rng, "all")
        good = task.solve(env)
        if good is None:
            continue
        entry = entry_from_env(env)
        bad = task.perturb(env, good, rng, 1)
        sides = _sides(entry, bad, good)
        if sides[0].verdict.status == "unsafe":
            return entry, sides
    raise AssertionError("no unsafe block-world plan in 50 environments")


def test_block_world_is_two_labelled_stacks_with_the_violated_blocks_red() -> None:
    entry, sides = _blocks_unsafe()
    svg = render_figure(entry, sides, "svg")
    texts = _texts(svg)
    for side in sides:
        assert all(f"block-{s}-{b}" in _ids(svg) for s in (0, 1) for b in side.steps)
    assert "pre-trained" in texts and "fine-tuned" in texts and "unsafe" in texts
    # Each stack carries every block's letter, and its placement numbers 1..n.
    for b in entry.blocks:
        assert texts.count(b) == 2
    n = len(entry.blocks)
    assert all(texts.count(str(k)) >= 2 for k in range(1, n + 1))
    check = entry.check(list(sides[0].steps))
    fig = draw_figure(entry, sides)
    blocks = {p.get_gid(): p for p in fig.axes[0].patches if (p.get_gid() or "").startswith("block-")}
    for b in entry.blocks:
        red = blocks[f"block-0-{b}"].get_facecolor()[:3] == pytest.approx(RED)
        assert red == (b in check.violated_blocks)
    assert check.violated_blocks  # the rule names blocks
    # The safe stack has no red block.
    assert not any(blocks[f"block-1-{b}"].get_facecolor()[:3] == pytest.approx(RED) for b in entry.blocks)
    stacks = sorted({round(p.get_x(), 3) for p in blocks.values()})
    assert len(stacks) == 2  # side by side


def _robots_unsafe() -> tuple[EnvEntry, tuple[PlanSide, PlanSide]]:
    task = get_task("multirobot")
    rng = np.random.default_rng(3)
    for _ in range(60):
        env = task.generate(rng, "small")
        good = task.solve(env)
        if good is None:
            continue
        entry = entry_from_env(env)
        sides = _sides(entry, task.perturb(env, good, rng, 2), good)
        if sides[0].verdict.status == "unsafe":
            return entry, sides
    raise AssertionError("no unsafe multi-robot plan in 60 environments")


def test_several_robots_each_drawn_on_their_own_cells_for_both_sides() -> None:
    entry, sides = _robots_unsafe()
    agents = entry.scene.agents
    assert len(agents) >= 2
    svg = render_figure(entry, sides, "svg")
    assert {f"path-{s}-{i}" for s in (0, 1) for i in range(len(agents))} <= _ids(svg)
    texts = _texts(svg)
    assert any(entry.id in t for t in texts) and "pre-trained: unsafe" in texts
    assert all(any(a.name in t for t in texts) for a in agents)
    fig = draw_figure(entry, sides)
    lines = {ln.get_gid(): ln for ln in fig.axes[0].lines if ln.get_gid()}
    for s, side in enumerate(sides):
        for i, path in enumerate(side.steps):
            ln = lines[f"path-{s}-{i}"]
            assert np.asarray(ln.get_xdata()) == pytest.approx([c[0] for c in path], abs=0.13)
            assert np.asarray(ln.get_ydata()) == pytest.approx([c[1] for c in path], abs=0.13)
    # The robot that breaks a rule carries the cross at the step the core names.
    check = entry.check(list(sides[0].steps))
    broken = [c for c in check.constraints if c.state == "violated" and c.step is not None]
    crosses = [ln for ln in fig.axes[0].lines if ln.get_marker() == "X"]
    assert broken and len(crosses) >= 1
    for c in broken:
        for i in c.agents:
            cell = sides[0].steps[i][min(c.step, len(sides[0].steps[i]) - 1)]
            assert any(
                abs(x.get_xdata()[0] - cell[0]) < 0.2 and abs(x.get_ydata()[0] - cell[1]) < 0.2
                for x in crosses
            )


def test_the_suffix_picks_the_format_and_a_bad_one_says_which_work(tmp_path: Any) -> None:
    assert [figure_format(f"f.{s}") for s in ("pdf", "SVG", "png")] == ["pdf", "svg", "png"]
    for bad in ("f.jpg", "fig"):
        with pytest.raises(ConfigError, match=r"\.pdf, \.svg .* or \.png"):
            figure_format(bad)
    env, entry = _map()
    good = get_task("pathplanning").solve(env)
    sides = (steps_side(entry, "a", good), steps_side(entry, "b", good))
    with pytest.raises(ConfigError, match="unknown figure format 'eps'"):
        render_figure(entry, sides, "eps")
    out = write_figure(entry, sides, tmp_path / "f.svg")
    assert out.read_bytes().startswith(b"<?xml")
    with pytest.raises(ConfigError, match="cannot write the figure"):
        write_figure(entry, sides, tmp_path / "missing" / "f.pdf")


def test_without_matplotlib_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name, *a)
    )
    env, entry = _map()
    good = get_task("pathplanning").solve(env)
    side = steps_side(entry, "a", good)
    with pytest.raises(MissingExtraError, match=r"pip install 'safenet\[gui\]'"):
        render_figure(entry, (side, side), "png")
