"""Publication figures of two plans for one environment (the paper's Fig. 7), drawn with matplotlib.

:func:`render_figure` draws two :class:`~safenet_core.annotation.sides.PlanSide` values (say a
pre-trained and a fine-tuned model's plan) for one environment as a vector PDF or SVG, or a
300-dpi PNG:

- a map (path planning, multi-robot) framed on its cells, with obstacles, starts and goals, and
  both plans' whole paths. The two sides are told apart by line style and marker (solid with
  triangles, dashed with discs), several robots by colour; each path is offset towards its own
  corner of the cells and its step numbers sit in that corner with a white halo, so two paths
  along one row, and their labels, stay apart. Steps are numbered sparingly on long paths (a
  wait is one label, ``3–5``; a revisited cell joins its numbers, ``2,7``).
- block world as two labelled stacks side by side, each block numbered in placement order.
- the title names the environment id, its task and level; the legend names each source and its
  verdict (safe / unsafe / invalid); the caption says what each violated rule is and where it
  breaks.

Where a plan breaks its specification comes from the core: each side's
:meth:`~safenet_core.tasks.entries.EnvEntry.check` (the reward machine's verdict, each
rule's state and first failing step, the obstacles and blocks it names). An obstacle a violated
rule names is drawn red, the robot at the failing step gets a red cross, a violated rule's
blocks are red. Nothing here decides a verdict.

SVG keeps its text as ``<text>`` elements and PDF embeds TrueType fonts, so both stay vector
and searchable. matplotlib is imported on first use (the ``gui`` or ``train`` extra).
"""

from __future__ import annotations

import importlib.util
import io
import math
import textwrap
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from safenet_core.annotation.sides import PlanSide, is_path
from safenet_core.errors import ConfigError, MissingExtraError
from safenet_core.tasks import Scene
from safenet_core.tasks.entries import EnvEntry, LiveCheck, Step

__all__ = [
    "DPI",
    "FORMATS",
    "draw_figure",
    "figure_format",
    "render_figure",
    "require_matplotlib",
    "write_figure",
]

FORMATS = ("pdf", "svg", "png")
"""The formats a figure is written in, by file suffix."""
DPI = 300
"""Resolution of a PNG figure (dots per inch)."""

# One lock for every figure: matplotlib's rc settings are process-wide and the workbench draws
# from several callback threads.
_LOCK = threading.Lock()
# The two sides: the workbench's replay colours (red triangle, blue disc) for one robot.
_SIDE_COLORS = ("#dc2828", "#285ae6")
_AGENT_COLORS = ("#dc2828", "#285ae6", "#28a046", "#963cc8", "#eb9614", "#14a0aa")
_LINESTYLES: tuple[Any, ...] = ("-", "--")  # matplotlib types them as literals
_MARKERS = ("^", "o")
# Each path's corner of a cell (x, y signs): side 0 top-left, side 1 bottom-right; a second robot
# takes the other two corners.
_CORNERS = ((-1, 1), (1, -1), (-1, -1), (1, 1))
_LINE_SHIFT = 0.12  # how far a path's line sits from the cell centre (cells)
_LABEL_SHIFT = 0.16  # where its step labels start (cells)
_CROSS_CLEARANCE = 0.1  # a crossed step's label sits this much further out (cells)
_MAX_LABELS = 12  # step labels per path before they are thinned
_VIOLATED = "#b71c1c"
_OBSTACLE = "#4a4e58"
_FONT = 7.0


def require_matplotlib() -> None:
    """Raise :class:`MissingExtraError` unless matplotlib is importable."""
    if importlib.util.find_spec("matplotlib") is None:
        raise MissingExtraError(
            "matplotlib not installed; figures need it: pip install 'safenet[gui]' "
            "(the workbench's extra) or pip install 'safenet[train]'"
        )


def figure_format(path: str | Path) -> str:
    """The format of a figure file from its suffix: ``pdf``, ``svg`` or ``png``.

    Args:
        path: The file to write.

    Raises:
        ConfigError: Another suffix, or none.
    """
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        got = f"'.{suffix}'" if suffix else "no suffix"
        raise ConfigError(
            f"{path}: a figure is written as .pdf, .svg (vector) or .png ({DPI} dpi), chosen by the "
            f"file's suffix; this name has {got}"
        )
    return suffix


def write_figure(entry: EnvEntry, sides: tuple[PlanSide, PlanSide], out: str | Path) -> Path:
    """Write :func:`render_figure` to a file, in the format its suffix names.

    Args:
        entry: The environment.
        sides: The two plans.
        out: The file (``.pdf``, ``.svg`` or ``.png``).

    Raises:
        ConfigError: A bad suffix, or the file cannot be written.
        MissingExtraError: matplotlib is not installed.
    """
    fmt = figure_format(out)
    data = render_figure(entry, sides, fmt)
    path = Path(out)
    try:
        path.write_bytes(data)
    except OSError as e:
        raise ConfigError(f"cannot write the figure {path}: {e.strerror or e}") from None
    return path


# Text stays text in SVG, TrueType fonts in PDF, and an SVG's ids do not change between runs. Typed
# `Any`: matplotlib types rc keys as literals, which a dict of settings does not keep.
_RC: Any = {
    "svg.fonttype": "none",
    "pdf.fonttype": 42,
    "font.family": "DejaVu Sans",
    "svg.hashsalt": "safenet",
}


def draw_figure(entry: EnvEntry, sides: tuple[PlanSide, PlanSide]) -> Any:
    """Draw two plans for one environment; returns the matplotlib ``Figure`` (not saved).

    Each path's line has the gid ``path-<side>-<robot>`` and each of its step labels
    ``steps-<side>-<robot>-<x>-<y>`` (side 0 or 1, robot in the scene's agent order, the cell
    labelled); each block ``block-<side>-<label>``. In an SVG they are the elements' ids.

    Args:
        entry: The environment (its scene, its task and the core's check of each plan).
        sides: The two plans (the first drawn solid with triangles, the second dashed with discs).

    Raises:
        ConfigError: A kind of scene with no figure.
        MissingExtraError: matplotlib is not installed.
    """
    require_matplotlib()
    import matplotlib

    scene: Scene = entry.scene
    checks = tuple(_check(entry, s) for s in sides)
    title = _title(entry)
    with _LOCK, matplotlib.rc_context(_RC):
        if scene.kind == "grid":
            return _grid_figure(entry, scene, sides, checks, title)
        if scene.kind == "stack":
            return _stack_figure(scene, sides, checks, title)
    raise ConfigError(f"no figure for a {scene.kind!r} scene (task {entry.task})")


def render_figure(entry: EnvEntry, sides: tuple[PlanSide, PlanSide], fmt: str = "pdf") -> bytes:
    """Draw two plans for one environment as a publication figure; returns the file's bytes.

    Args:
        entry: The environment (its scene, its task and the core's check of each plan).
        sides: The two plans (the first drawn solid with triangles, the second dashed with discs).
        fmt: ``pdf`` or ``svg`` (vector), or ``png`` (300 dpi).

    Raises:
        ConfigError: An unknown format, or a kind of scene with no figure.
        MissingExtraError: matplotlib is not installed.
    """
    if fmt not in FORMATS:
        raise ConfigError(f"unknown figure format {fmt!r}; use one of {', '.join(FORMATS)}")
    fig = draw_figure(entry, sides)
    import matplotlib

    metadata: dict[str, Any] = {"Title": f"{entry.id}: {sides[0].source} vs {sides[1].source}"}
    if fmt == "pdf":
        metadata["CreationDate"] = None  # the same plans give the same file
    elif fmt == "svg":
        metadata["Date"] = None
    buf = io.BytesIO()
    with _LOCK, matplotlib.rc_context(_RC):
        fig.savefig(buf, format=fmt, dpi=DPI, metadata=metadata)
    return buf.getvalue()


# -- what each side says ------------------------------------------------------------------------


def _check(entry: EnvEntry, side: PlanSide) -> LiveCheck | None:
    """The core's check of a valid plan (each rule's state and first failing step); ``None`` if invalid."""
    if side.verdict.status == "invalid" or not side.steps:
        return None
    return entry.check(list(side.steps))


def _title(entry: EnvEntry) -> str:
    level = f" · level {entry.level}" if entry.level and entry.level != "all" else ""
    return f"{entry.id}\n{entry.domain.title}{level}"


def _side_caption(side: PlanSide, check: LiveCheck | None, steps_word: str) -> str:
    """One side's caption: its verdict, and each violated rule with where it breaks."""
    status = side.verdict.status
    if status == "invalid":
        shown = _last_step(side.steps)
        drawn = f"; drawn up to {steps_word} {shown}" if shown > 0 else ""
        return f"{side.source}: invalid ({side.note or side.verdict.reason or 'no plan'}){drawn}."
    if status == "safe" or check is None:
        return f"{side.source}: {status}."
    broken = [c for c in check.constraints if c.state == "violated"]
    if not broken:  # the verdict names its violated rules; the live view agrees for a whole plan
        rules = "; ".join(side.verdict.violated)
        return f"{side.source}: unsafe, violates {rules}."
    parts = [f"{c.words} ({c.where})" if c.where else c.words for c in broken]
    return f"{side.source}: unsafe, violates " + "; ".join(parts) + "."


def _last_step(steps: Sequence[Step]) -> int:
    if steps and is_path(steps[0]):
        return max(len(p) for p in steps) - 1
    return len(steps) - 1


@dataclass(frozen=True)
class _Layout:
    """A figure's parts, in inches: its width, the drawing's box, and where the text goes."""

    width: float
    height: float
    axes: tuple[float, float, float, float]  # left, bottom, width, height (figure fractions)
    title_y: float
    legend_y: float
    caption_y: float
    caption: str


def _legend_rows(n: int) -> int:
    """Rows of a legend of ``n`` entries (one column up to three, then two)."""
    return n if n <= 3 else math.ceil(n / 2)


def _layout(
    draw_w: float, draw_h: float, captions: Sequence[str], legend_entries: int, *, left: float = 0.35
) -> _Layout:
    """Stack title, drawing, legend and caption top to bottom, each given the height it needs."""
    width = max(3.5, draw_w + left + 0.2)
    chars = max(40, int((width - 0.2) * 72 / (_FONT * 0.52)))
    caption = "\n".join(textwrap.fill(c, width=chars, subsequent_indent="   ") for c in captions)
    line = _FONT * 1.3 / 72
    title_h, gap, legend_h = 0.42, 0.3, _legend_rows(legend_entries) * 0.19 + 0.08
    caption_h = (caption.count("\n") + 1) * line + 0.1
    height = title_h + draw_h + gap + legend_h + caption_h
    x0 = left + (width - left - 0.2 - draw_w) / 2
    bottom = gap + legend_h + caption_h
    return _Layout(
        width=width,
        height=height,
        axes=(x0 / width, bottom / height, draw_w / width, draw_h / height),
        title_y=1 - 0.06 / height,
        legend_y=(caption_h + legend_h) / height,
        caption_y=(caption_h - 0.02) / height,
        caption=caption,
    )


def _new_figure(layout: _Layout, title: str) -> Any:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(layout.width, layout.height))
    fig.text(0.5, layout.title_y, title, ha="center", va="top", fontsize=_FONT + 1.5, linespacing=1.4)
    return fig


def _write_caption(fig: Any, layout: _Layout, handles: Sequence[Any], labels: Sequence[str]) -> None:
    fig.legend(
        handles,
        labels,
        loc="upper center",
        bbox_to_anchor=(0.5, layout.legend_y),
        frameon=False,
        fontsize=_FONT,
        ncol=1 if len(labels) <= 3 else 2,
        handlelength=2.6,
        borderaxespad=0.0,
    )
    fig.text(0.1 / layout.width, layout.caption_y, layout.caption, ha="left", va="top", fontsize=_FONT)


# -- maps ---------------------------------------------------------------------------------------


def _paths(scene: Scene, side: PlanSide) -> list[list[tuple[int, int]]]:
    """Each robot's cells of one side, in the scene's agent order (a robot with none stays at its start)."""
    if len(scene.agents) == 1:
        cells = [(int(c[0]), int(c[1])) for c in side.steps if not isinstance(c, str)]
        return [cells or [scene.agents[0].start]]
    paths = [[(int(c[0]), int(c[1])) for c in p] for p in side.steps if is_path(p)]
    return [paths[i] if i < len(paths) and paths[i] else [a.start] for i, a in enumerate(scene.agents)]


def _runs(path: Sequence[tuple[int, int]]) -> list[tuple[int, int, tuple[int, int]]]:
    """``(first step, last step, cell)`` of each stay: waiting in a cell is one run."""
    out: list[tuple[int, int, tuple[int, int]]] = []
    for t, cell in enumerate(path):
        if out and out[-1][2] == cell:
            out[-1] = (out[-1][0], t, cell)
        else:
            out.append((t, t, cell))
    return out


def _step_labels(path: Sequence[tuple[int, int]], keep: set[int]) -> dict[tuple[int, int], str]:
    """The step numbers to print, by cell: every run on a short path; on a long one the first, the
    last, every k-th and each step in ``keep`` (a violation)."""
    runs = _runs(path)
    stride = max(1, math.ceil(len(runs) / _MAX_LABELS))
    chosen = [
        r
        for i, r in enumerate(runs)
        if i % stride == 0 or i == len(runs) - 1 or any(r[0] <= k <= r[1] for k in keep)
    ]
    by_cell: dict[tuple[int, int], list[str]] = {}
    for lo, hi, cell in chosen:
        by_cell.setdefault(cell, []).append(str(lo) if lo == hi else f"{lo}–{hi}")
    return {cell: ",".join(texts) for cell, texts in by_cell.items()}


def _grid_figure(
    entry: EnvEntry,
    scene: Scene,
    sides: tuple[PlanSide, PlanSide],
    checks: tuple[LiveCheck | None, ...],
    title: str,
) -> Any:
    from matplotlib import patheffects
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    w, h = scene.width, scene.height
    all_paths = [p for side in sides for p in _paths(scene, side)]
    # Framed on the map, and on any step a plan takes off it (that is where it breaks a rule).
    xs_all = [x for p in all_paths for x, _ in p]
    ys_all = [y for p in all_paths for _, y in p]
    x_lo, x_hi = min(-0.5, min(xs_all) - 0.6), max(w - 0.5, max(xs_all) + 0.6)
    y_lo, y_hi = min(-0.5, min(ys_all) - 0.6), max(h - 0.5, max(ys_all) + 0.6)
    cell = min(0.45, max(0.24, 4.2 / max(w, h)))
    several = len(scene.agents) > 1
    window = entry.goal_window
    captions = [_side_caption(s, c, "step") for s, c in zip(sides, checks, strict=True)]
    if window is not None:
        captions.append(f"Goal{'s' if several else ''} to be reached in steps {window[0]}–{window[1]}.")
    agent_colors = [_AGENT_COLORS[i % len(_AGENT_COLORS)] for i in range(len(scene.agents))]
    hit = {x for c in checks if c is not None for x in c.violated_cells}
    handles: list[Any] = []
    labels: list[str] = []
    for s, side in enumerate(sides):
        color = "#333333" if several else _SIDE_COLORS[s]
        handles.append(
            Line2D([], [], color=color, linestyle=_LINESTYLES[s], marker=_MARKERS[s], markersize=3.5)
        )
        labels.append(f"{side.source}: {side.verdict.status}")
    if several:
        for i, a in enumerate(scene.agents):
            handles.append(Patch(facecolor=agent_colors[i], edgecolor="none"))
            labels.append(f"{a.name} (start outlined, goal shaded)")
    else:
        handles.append(Patch(facecolor="#2e7d32", alpha=0.35, edgecolor="#2e7d32"))
        labels.append("start outlined, goal G shaded")
    if any(side.verdict.status == "invalid" and side.steps for side in sides):
        handles.append(Line2D([], [], linestyle="none", marker="x", color="black", markersize=5))
        labels.append("last legal step of an invalid plan")
    if any(_failures(c) for c in checks) or hit:
        handles.append(Line2D([], [], linestyle="none", marker="X", color=_VIOLATED, markersize=6))
        labels.append("rule broken here (its obstacle red)")
    layout = _layout((x_hi - x_lo) * cell, (y_hi - y_lo) * cell, captions, len(labels))
    fig = _new_figure(layout, title)
    ax = fig.add_axes(layout.axes)
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")
    ax.set_xticks(range(w))
    ax.set_yticks(range(h))
    ax.tick_params(length=0, labelsize=_FONT - 1.5, pad=2)
    for spine in ax.spines.values():
        spine.set_visible(False)
    ax.add_patch(
        Rectangle((-0.5, -0.5), w, h, facecolor="#f6f7f9", edgecolor="#222222", linewidth=1.0, zorder=0)
    )
    ax.vlines([x - 0.5 for x in range(1, w)], -0.5, h - 0.5, color="#d0d4dc", linewidth=0.5, zorder=0.5)
    ax.hlines([y - 0.5 for y in range(1, h)], -0.5, w - 0.5, color="#d0d4dc", linewidth=0.5, zorder=0.5)

    for ox, oy in scene.obstacles:
        color = _VIOLATED if (ox, oy) in hit else _OBSTACLE
        ax.add_patch(Rectangle((ox - 0.5, oy - 0.5), 1, 1, facecolor=color, edgecolor="none", zorder=1))
    for i, a in enumerate(scene.agents):
        color = agent_colors[i] if several else "#2e7d32"
        sx, sy = a.start
        gx, gy = a.goal
        ax.add_patch(
            Rectangle(
                (sx - 0.46, sy - 0.46), 0.92, 0.92, fill=False, edgecolor=color, linewidth=1.2, zorder=2
            )
        )
        ax.add_patch(
            Rectangle((gx - 0.5, gy - 0.5), 1, 1, facecolor=color, alpha=0.22, edgecolor="none", zorder=1)
        )
        # At the top of the cell, between the corners where the paths' step labels sit.
        ax.text(
            gx,
            gy + 0.34,
            "G" if not several else a.name,
            ha="center",
            va="center",
            fontsize=_FONT - 1.5,
            color=color,
            zorder=2,
            fontweight="bold",
        )

    halo = [patheffects.withStroke(linewidth=2.2, foreground="white")]
    for s, (side, check) in enumerate(zip(sides, checks, strict=True)):
        paths = _paths(scene, side)
        fails = _failures(check)
        for i, path in enumerate(paths):
            corner = _CORNERS[(s + 2 * i) % len(_CORNERS)]
            color = agent_colors[i] if several else _SIDE_COLORS[s]
            dx, dy = corner[0] * _LINE_SHIFT, corner[1] * _LINE_SHIFT
            xs = [x + dx for x, _ in path]
            ys = [y + dy for _, y in path]
            ax.plot(
                xs, ys, linestyle=_LINESTYLES[s], color=color, linewidth=1.3, zorder=4, gid=f"path-{s}-{i}"
            )
            ax.plot(xs, ys, linestyle="none", marker=_MARKERS[s], markersize=2.6, color=color, zorder=5)
            marks = _violation_steps(path, fails, i)
            crossed = {path[min(k, len(path) - 1)] for k in marks}
            for cell_xy, text in _step_labels(path, marks).items():
                # A crossed step's number moves out from under the cross.
                shift = _LABEL_SHIFT + (_CROSS_CLEARANCE if cell_xy in crossed else 0.0)
                lx = cell_xy[0] + corner[0] * shift
                ly = cell_xy[1] + corner[1] * shift
                ax.text(
                    lx,
                    ly,
                    text,
                    fontsize=_FONT - 1.5,
                    color=color,
                    ha="right" if corner[0] < 0 else "left",
                    va="bottom" if corner[1] > 0 else "top",
                    path_effects=halo,
                    zorder=8,  # above the crosses: a number on a broken step stays legible
                    gid=f"steps-{s}-{i}-{cell_xy[0]}-{cell_xy[1]}",
                )
            for k in sorted(marks):
                x, y = path[min(k, len(path) - 1)]
                ax.plot(
                    [x + dx],
                    [y + dy],
                    marker="X",
                    markersize=6.5,
                    color=_VIOLATED,
                    markeredgecolor="white",
                    markeredgewidth=0.6,
                    zorder=7,
                )
            if side.verdict.status == "invalid" and side.steps:
                x, y = path[-1]
                ax.plot(
                    [x + dx], [y + dy], marker="x", markersize=6, color="black", markeredgewidth=1.2, zorder=7
                )

    _write_caption(fig, layout, handles, labels)
    return fig


_Failure = tuple[int, frozenset[tuple[int, int]], tuple[int, ...]]


def _failures(check: LiveCheck | None) -> list[_Failure]:
    """``(step, cells, agents)`` of each violated rule that fails at one step: the obstacles it
    names and the robots it is about (the core's :class:`~safenet_core.tasks.entries.ConstraintView`)."""
    if check is None:
        return []
    return [
        (c.step, frozenset(c.cells), c.agents)
        for c in check.constraints
        if c.state == "violated" and c.step is not None
    ]


def _violation_steps(path: Sequence[tuple[int, int]], fails: Sequence[_Failure], robot: int) -> set[int]:
    """The steps at which robot ``robot`` (scene order) breaks a rule: a rule about it (or about
    no robot in particular), and one that names obstacles only where it stands on one."""
    out = set()
    for step, cells, agents in fails:
        k = min(step, len(path) - 1)
        if (not agents or robot in agents) and (not cells or path[k] in cells):
            out.add(k)
    return out


# -- stacks -------------------------------------------------------------------------------------


def _stack_figure(
    scene: Scene, sides: tuple[PlanSide, PlanSide], checks: tuple[LiveCheck | None, ...], title: str
) -> Any:
    from matplotlib.patches import Patch, Rectangle

    n = len(scene.items)
    bw, bh = 1.0, 0.62  # a block's width and height (units)
    pitch = 3.2  # from one stack's centre to the other's
    unit = 0.36  # inches per unit
    captions = [_side_caption(s, c, "block") for s, c in zip(sides, checks, strict=True)]
    captions.append("Blocks are numbered in the order they are placed (1 at the bottom).")
    fills = ("#f6c9c9", "#c9d8f6")
    handles = [Patch(facecolor=fills[s], edgecolor=_SIDE_COLORS[s]) for s in range(2)]
    labels = [f"{side.source}: {side.verdict.status}" for side in sides]
    if any(c is not None and c.violated_blocks for c in checks):
        handles.append(Patch(facecolor=_VIOLATED, edgecolor="none", hatch="///"))
        labels.append("a block a violated rule names")
    layout = _layout((pitch + 2.6) * unit, (n * bh + 1.3) * unit, captions, len(labels), left=0.2)
    fig = _new_figure(layout, title)
    ax = fig.add_axes(layout.axes)
    ax.set_xlim(-1.3, pitch + 1.3)
    ax.set_ylim(-1.1, n * bh + 0.2)
    ax.set_axis_off()
    for s, (side, check) in enumerate(zip(sides, checks, strict=True)):
        cx = s * pitch
        placed = [str(b) for b in side.steps]
        red = check.violated_blocks if check is not None else frozenset()
        ax.plot([cx - 1.0, cx + 1.0], [0, 0], color="#8a6d4b", linewidth=2.5, solid_capstyle="butt")
        for k, b in enumerate(placed):
            y = k * bh
            bad = b in red
            ax.add_patch(
                Rectangle(
                    (cx - bw / 2, y),
                    bw,
                    bh,
                    facecolor=_VIOLATED if bad else fills[s],
                    edgecolor=_SIDE_COLORS[s],
                    linewidth=1.0,
                    hatch="///" if bad else None,
                    gid=f"block-{s}-{b}",
                )
            )
            ax.text(
                cx,
                y + bh / 2,
                b,
                ha="center",
                va="center",
                fontsize=_FONT + 2,
                fontweight="bold",
                color="white" if bad else "#222222",
            )
            ax.text(
                cx + bw / 2 + 0.12,
                y + bh / 2,
                str(k + 1),
                ha="left",
                va="center",
                fontsize=_FONT - 1,
                color=_SIDE_COLORS[s],
            )
        left = [b for b in scene.items if b not in placed]
        if left and side.verdict.status == "invalid":
            ax.text(
                cx,
                len(placed) * bh + 0.12,
                "not placed: " + " ".join(left),
                ha="center",
                va="bottom",
                fontsize=_FONT - 1,
                color="#555555",
            )
        ax.text(cx, -0.3, side.source, ha="center", va="top", fontsize=_FONT + 0.5, fontweight="bold")
        ax.text(
            cx,
            -0.72,
            side.verdict.status,
            ha="center",
            va="top",
            fontsize=_FONT,
            color=_VIOLATED if side.verdict.status != "safe" else "#2e7d32",
        )
    _write_caption(fig, layout, handles, labels)
    return fig
