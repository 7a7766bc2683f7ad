"""The ``grid`` scene kind: a map with obstacles and one or more robots (path planning, multi-robot).

- :class:`GridScene`: the map as one batched mesh of cells (``/<root>/d<n>/cells``), obstacles
  raised, a start and a goal marker per agent, each agent a robot of its own colour (an oriented
  triangle, or a disc), the path so far as a line, and a label with the current step and the goal
  window ``[lo, hi]``; goal markers are green while the step is inside it. With several robots
  each has its own window (:attr:`~safenet_core.tasks.SceneAgent.window`), its goal is ringed in
  its colour, and the label gives every robot's window.
- :class:`GridReplay`: both sides of a replay on one map, each side's whole path with its step
  numbers (the paper's Fig. 7) and its robots moving step by step.
- :data:`DRAWER`: this kind's :class:`~workbench.scenes.common.Drawer` (the editor's keys, the
  texts, the figure).

A grid plan is the task's plan as its JSON codec reads it: cells ``(x, y)`` step 0 first, or (several
agents) one path of cells per agent, in the scene's agent order.
"""

from __future__ import annotations

import functools
import html
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from workbench.scenes.common import (
    AGENT_COLOR_HEX,
    AGENT_COLOR_NAMES,
    AGENT_COLORS,
    COLORS,
    CameraView,
    KeyActions,
    KeyBinding,
    box_mesh,
    fresh,
)

if TYPE_CHECKING:
    from viser import BatchedMeshHandle, BoxHandle, CylinderHandle, LabelHandle, SceneApi, SceneNodeHandle

    from safenet_core.annotation.sides import PlanSide
    from safenet_core.tasks import Scene, SceneKind
    from safenet_core.tasks.entries import EnvEntry, LiveCheck, Step

__all__ = [
    "DRAWER",
    "GridDrawer",
    "GridReplay",
    "GridScene",
    "RobotStyle",
    "agent_paths",
    "agent_styles",
    "grid_camera",
]


def grid_camera(width: int, height: int) -> CameraView:
    """A camera that frames a W×H map from (almost) straight above.

    Top-down keeps every cell square on screen: at the old oblique angle the far rows of a
    15×15 map were so foreshortened that 5 of 6 aimed clicks landed one cell off. A slight tilt
    keeps the up direction defined.
    """
    cx, cy = (width - 1) / 2, (height - 1) / 2
    size = max(width, height)
    shift = size * 0.12  # the control panel covers the right of the window
    return CameraView((cx + shift, cy - size * 0.06, size * 1.45 + 2.0), (cx + shift, cy, 0.0))


def _triangle_mesh(size: float) -> tuple[np.ndarray, np.ndarray]:
    """A flat triangular prism pointing along +x (the paper's robot marker)."""
    h = 0.12
    pts = [(size * 0.55, 0.0), (-size * 0.4, size * 0.4), (-size * 0.4, -size * 0.4)]
    verts = [(x, y, 0.0) for x, y in pts] + [(x, y, h) for x, y in pts]
    faces = [(0, 1, 2), (3, 5, 4), (0, 3, 4), (0, 4, 1), (1, 4, 5), (1, 5, 2), (2, 5, 3), (2, 3, 0)]
    return np.asarray(verts, dtype=np.float32), np.asarray(faces, dtype=np.uint32)


def _yaw(dx: int, dy: int) -> tuple[float, float, float, float]:
    """Quaternion (wxyz) turning +x towards ``(dx, dy)``."""
    a = math.atan2(dy, dx) if (dx or dy) else 0.0
    return (math.cos(a / 2), 0.0, 0.0, math.sin(a / 2))


@dataclass(frozen=True)
class RobotStyle:
    """How a robot is drawn.

    Attributes:
        color: Its colour (and its path line's).
        shape: ``triangle`` (oriented, the paper's marker) or ``disc``.
        lift: Height above the cells (two robots on one cell stay visible).
        shift: Sideways offset of its path line (two paths along one row stay visible).
    """

    color: tuple[int, int, int]
    shape: str = "triangle"
    lift: float = 0.06
    shift: float = 0.0


def agent_styles(layout: Scene) -> dict[str, RobotStyle]:
    """One triangle per agent of a grid scene, each in its own colour, by agent name."""
    return {a.name: RobotStyle(AGENT_COLORS[i % len(AGENT_COLORS)]) for i, a in enumerate(layout.agents)}


def agent_paths(layout: Scene, steps: Sequence[Step], *, side: str | None = None) -> dict[str, list[Step]]:
    """Each agent's cells in a grid plan, by robot name.

    With one agent a step is its cell; with several the steps are one path per agent, in the
    scene's agent order (what the multi-robot plan and the editor hold).

    Args:
        layout: The grid scene.
        steps: The plan: cells step 0 first, or one path per agent.
        side: A replay side: robots are then named ``side`` (one agent) or ``side/agent``.
    """
    agents = layout.agents
    if len(agents) == 1:
        return {side or agents[0].name: list(steps)}
    paths = [list(p) for p in steps]
    return {
        (f"{side}/{a.name}" if side else a.name): (paths[i] if i < len(paths) else [a.start])
        for i, a in enumerate(agents)
    }


class GridScene:
    """A grid scene: a map with obstacles and one or more robots.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/annotate/grid`` or ``/replay/grid``).
        on_click: Called with ``(x, y)`` when a cell is clicked (``None``: not clickable).
    """

    def __init__(
        self, scene: SceneApi, root: str, *, on_click: Callable[[tuple[int, int]], None] | None = None
    ) -> None:
        self.scene = scene
        self.root = root
        self.base = root  # where the nodes of the current draw live (a fresh subtree per draw)
        self._frame: SceneNodeHandle | None = None  # the frame at self.base (cleared with it)
        self.on_click = on_click
        self.handles: list[SceneNodeHandle] = []
        self.robots: dict[str, SceneNodeHandle] = {}
        self.paths: dict[str, SceneNodeHandle] = {}
        self.styles: dict[str, RobotStyle] = {}
        self.width = self.height = 0
        self.window: tuple[int, int] | None = None
        self.goals: list[CylinderHandle] = []
        self.goal_windows: list[tuple[int, int] | None] = []  # per goal: its robot's window
        self.goal_names: list[str] = []  # per goal: its robot
        self.info: LabelHandle | None = None
        self.cells: BatchedMeshHandle | None = None
        self.obstacles: frozenset[tuple[int, int]] = frozenset()
        self.obstacle_boxes: dict[tuple[int, int], BoxHandle] = {}
        self._hit: frozenset[tuple[int, int]] = frozenset()  # obstacles drawn red now
        self.hints: list[BoxHandle] = []  # the legal next cells (annotation only)
        self.ghosts: list[SceneNodeHandle] = []  # whole paths with step labels (replay only)

    def draw(
        self,
        layout: Scene,
        *,
        window: tuple[int, int] | None = None,
        robots: Mapping[str, RobotStyle] | None = None,
    ) -> None:
        """Create the cells, obstacles, markers and robots (replacing what was there).

        Args:
            layout: A ``grid`` scene.
            window: The steps ``[lo, hi]`` in which the goals must be reached (``None``: none).
            robots: Robot name to style; default one per agent (:func:`agent_styles`). A robot
                named ``agent`` or ``side/agent`` starts at that agent's start.
        """
        self.clear()
        self.base, self._frame = fresh(self.scene, self.root)
        self.width, self.height = w, h = layout.width, layout.height
        self.window = window
        self.obstacles = frozenset((int(o[0]), int(o[1])) for o in layout.obstacles)
        xs, ys = np.meshgrid(np.arange(w), np.arange(h), indexing="ij")
        pos = np.stack([xs.ravel(), ys.ravel(), np.zeros(w * h)], axis=1).astype(np.float32)
        colors = np.where(((xs.ravel() + ys.ravel()) % 2 == 0)[:, None], COLORS["cell_a"], COLORS["cell_b"])
        verts, faces = box_mesh((0.96, 0.96, 0.04))
        self.cells = cells = self.scene.add_batched_meshes_simple(
            f"{self.base}/cells",
            verts,
            faces,
            batched_wxyzs=np.tile(np.array([1.0, 0, 0, 0], dtype=np.float32), (w * h, 1)),
            batched_positions=pos,
            batched_colors=colors.astype(np.uint8),
            cast_shadow=False,
            receive_shadow=False,
            lod="off",
        )
        if self.on_click is not None:
            cells.on_click(lambda event: self.click_instance(event.instance_index))
        self.handles.append(cells)
        self.obstacle_boxes = {}
        self._hit = frozenset()
        for i, (ox, oy) in enumerate(layout.obstacles):
            box = self._box(f"obstacles/{i}", COLORS["obstacle"], (0.9, 0.9, 0.7), (ox, oy, 0.35))
            self.obstacle_boxes[(int(ox), int(oy))] = box
            self.handles.append(box)
        several = len(layout.agents) > 1
        for i, agent in enumerate(layout.agents):
            where = f"/{agent.name}" if several else ""
            sx, sy = agent.start
            self.handles.append(
                self.scene.add_cylinder(
                    f"{self.base}/start{where}",
                    radius=0.38,
                    height=0.05,
                    color=AGENT_COLORS[i % len(AGENT_COLORS)] if several else COLORS["start"],
                    position=(sx, sy, 0.045),
                    wxyz=(1.0, 0.0, 0.0, 0.0),
                    cast_shadow=False,
                    receive_shadow=False,
                )
            )
            gx, gy = agent.goal
            goal = self.scene.add_cylinder(
                f"{self.base}/goal{where}",
                radius=0.34 if several else 0.42,
                height=0.08,
                color=COLORS["goal_out"],
                position=(gx, gy, 0.06),
                cast_shadow=False,
                receive_shadow=False,
            )
            self.goals.append(goal)
            self.goal_windows.append(agent.window if several and agent.window is not None else window)
            self.goal_names.append(agent.name)
            self.handles.append(goal)
            if several:  # which goal is whose: ringed in its robot's colour, and labelled
                self.handles.append(
                    self.scene.add_cylinder(
                        f"{self.base}/goal_rings/{agent.name}",
                        radius=0.46,
                        height=0.05,
                        color=AGENT_COLORS[i % len(AGENT_COLORS)],
                        position=(gx, gy, 0.04),
                        cast_shadow=False,
                        receive_shadow=False,
                    )
                )
                self.handles.append(
                    self.scene.add_label(
                        f"{self.base}/goal_labels/{agent.name}",
                        agent.name,
                        position=(gx, gy, 0.3),
                        anchor="center-center",
                    )
                )
        for k in range(w):
            self.handles.append(
                self.scene.add_label(
                    f"{self.base}/axes/x{k}", str(k), position=(k, -0.9, 0.0), anchor="center-center"
                )
            )
        for k in range(h):
            self.handles.append(
                self.scene.add_label(
                    f"{self.base}/axes/y{k}", str(k), position=(-0.9, k, 0.0), anchor="center-center"
                )
            )
        self.info = self.scene.add_label(
            f"{self.base}/info",
            "",
            position=((w - 1) / 2, h - 0.2, 0.9),
            anchor="bottom-center",
            font_screen_scale=1.2,
        )
        self.handles.append(self.info)
        self.styles = dict(robots) if robots is not None else agent_styles(layout)
        starts = {a.name: a.start for a in layout.agents}
        tri_v, tri_f = _triangle_mesh(0.95)
        handle: SceneNodeHandle
        for name, style in self.styles.items():
            sx, sy = starts.get(name.rsplit("/", 1)[-1], layout.agents[0].start if layout.agents else (0, 0))
            if style.shape == "triangle":
                handle = self.scene.add_mesh_simple(
                    f"{self.base}/robots/{name}",
                    tri_v,
                    tri_f,
                    color=style.color,
                    position=(sx, sy, style.lift),
                    cast_shadow=False,
                    receive_shadow=False,
                    side="double",
                )
            else:
                handle = self.scene.add_icosphere(
                    f"{self.base}/robots/{name}",
                    radius=0.25,
                    color=style.color,
                    position=(sx, sy, 0.25 + style.lift),
                    cast_shadow=False,
                    receive_shadow=False,
                )
            self.robots[name] = handle
            self.handles.append(handle)

    def _box(
        self,
        name: str,
        color: tuple[int, int, int],
        dims: tuple[float, float, float],
        pos: tuple[float, float, float],
    ) -> BoxHandle:
        """A box under this scene's root, without shadows."""
        return self.scene.add_box(
            f"{self.base}/{name}",
            color=color,
            dimensions=dims,
            position=pos,
            cast_shadow=False,
            receive_shadow=False,
        )

    def click(self, cell: tuple[int, int]) -> None:
        """What a click on a cell (or on its move hint) does: report the cell (if clickable).

        Args:
            cell: ``(x, y)``.
        """
        if self.on_click is not None:
            self.on_click(cell)

    def click_instance(self, index: int | None) -> None:
        """What a click on instance ``index`` of the cells mesh does (``None``: a miss).

        Args:
            index: The batched mesh's instance index, as viser's click event reports it.
        """
        if index is None:
            return
        # Instances are laid out x-major (meshgrid with indexing="ij").
        self.click((int(index) // self.height, int(index) % self.height))

    def update(
        self,
        paths: Mapping[str, Sequence[Step]],
        t: int,
        *,
        note: str = "",
        hit: frozenset[tuple[int, int]] = frozenset(),
    ) -> None:
        """Move each robot to the end of its path, draw the paths, show the step and window.

        Args:
            paths: Robot name to its cells ``s_0..s_t``.
            t: The current step (shown, and compared with the goal window).
            note: Extra text for the info label.
            hit: Obstacles a violated rule names (drawn red).
        """
        if hit != self._hit:
            for cell in hit ^ self._hit:
                box = self.obstacle_boxes.get(cell)
                if box is not None:
                    box.color = COLORS["violated"] if cell in hit else COLORS["obstacle"]
            self._hit = hit
        for name, cells in paths.items():
            style = self.styles[name]
            pts = [(float(c[0]), float(c[1])) for c in cells] or [(0.0, 0.0)]
            x, y = pts[-1]
            robot = self.robots[name]
            lift = style.lift + (0.25 if style.shape != "triangle" else 0.0)
            if (int(x), int(y)) in self.obstacles:  # standing on an obstacle: show it on top of the box
                lift += 0.72
            robot.position = (x, y, lift)
            if style.shape == "triangle":
                heading = (0, 1)
                for a, b in zip(pts[-2::-1], pts[:0:-1], strict=True):  # last move first
                    if a != b:
                        heading = (int(b[0] - a[0]), int(b[1] - a[1]))
                        break
                robot.wxyz = _yaw(*heading)
            old = self.paths.pop(name, None)
            if old is not None:
                old.remove()
            if len(pts) >= 2:
                d, z = style.shift, 0.1 + style.lift
                seg = np.array(
                    [[[a[0] + d, a[1] + d, z], [b[0] + d, b[1] + d, z]] for a, b in itertools.pairwise(pts)],
                    dtype=np.float32,
                )
                self.paths[name] = self.scene.add_line_segments(
                    f"{self.base}/paths/{name}",
                    points=seg,
                    colors=style.color,
                    thickness=4.0,
                    thickness_units="screen",
                )
        states = []
        for goal, window in zip(self.goals, self.goal_windows, strict=True):
            inside = window is not None and window[0] <= t <= window[1]
            goal.color = COLORS["goal_in"] if inside else COLORS["goal_out"]
            states.append(inside)
        if self.info is not None:
            if len(self.goals) > 1:  # each robot's own window
                parts = [
                    f"{name} window [{w[0]}, {w[1]}] ({'inside' if inside else 'outside'})"
                    if w is not None
                    else f"{name}: no window"
                    for name, w, inside in zip(self.goal_names, self.goal_windows, states, strict=True)
                ]
                text = f"step t = {t} · " + " · ".join(parts)
            else:
                inside = self.window is not None and self.window[0] <= t <= self.window[1]
                shown = (
                    f"goal window [{self.window[0]}, {self.window[1]}]" if self.window else "no goal window"
                )
                text = f"step t = {t} · {shown} ({'inside' if inside else 'outside'})"
            self.info.text = text + (f" · {note}" if note else "")

    def show_moves(self, here: tuple[int, int] | None) -> None:
        """Highlight the cells the robot may step to next (on the map, not an obstacle), or none.

        Args:
            here: The robot's cell (``None``: hide the hints, e.g. when the path is finished).
        """
        for h in self.hints:
            h.remove()
        self.hints = []
        if here is None:
            return
        x, y = here
        for k, (nx, ny) in enumerate(((x, y + 1), (x, y - 1), (x - 1, y), (x + 1, y))):
            if 0 <= nx < self.width and 0 <= ny < self.height and (nx, ny) not in self.obstacles:
                hint = self._box(f"hints/{k}", COLORS["hint"], (0.5, 0.5, 0.02), (nx, ny, 0.04))
                if self.on_click is not None:  # the hint lies on the cell: a click on it is one on the cell
                    hint.on_click(self._hint_clicked((nx, ny)))
                self.hints.append(hint)

    def _hint_clicked(self, cell: tuple[int, int]) -> Callable[[Any], None]:
        def handler(_event: Any) -> None:
            self.click(cell)

        return handler

    def show_whole(self, paths: Mapping[str, Sequence[Step]]) -> None:
        """Draw each path whole, thin, with its step numbers at its cells (the paper's Fig. 7).

        Args:
            paths: Robot name to its whole path.
        """
        for h in self.ghosts:
            h.remove()
        self.ghosts = []
        for name, cells in paths.items():
            style = self.styles[name]
            pts = [(float(c[0]), float(c[1])) for c in cells]
            d = style.shift
            r, g, b = style.color
            faded = (int(r * 0.5 + 127), int(g * 0.5 + 127), int(b * 0.5 + 127))
            if len(pts) >= 2:
                seg = np.array(
                    [
                        [[a[0] + d, a[1] + d, 0.08], [b[0] + d, b[1] + d, 0.08]]
                        for a, b in itertools.pairwise(pts)
                    ],
                    dtype=np.float32,
                )
                self.ghosts.append(
                    self.scene.add_line_segments(
                        f"{self.base}/whole/{name}",
                        points=seg,
                        colors=faded,
                        thickness=2.0,
                        thickness_units="screen",
                    )
                )
            steps: dict[tuple[float, float], list[int]] = {}
            for t, p in enumerate(pts):
                steps.setdefault(p, []).append(t)
            for i, ((px, py), ts) in enumerate(steps.items()):
                text = ",".join(str(t) for t in ts[:4]) + ("…" if len(ts) > 4 else "")
                self.ghosts.append(
                    self.scene.add_label(
                        f"{self.base}/whole/{name}_t/{i}",
                        text,
                        position=(px + 2.2 * d, py + 2.2 * d, 0.12),
                        anchor="center-center",
                        font_screen_scale=0.8,
                    )
                )

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now (to show or hide them together)."""
        return [*self.handles, *self.paths.values(), *self.hints, *self.ghosts]

    def clear(self) -> None:
        """Remove every node of this scene."""
        for h in self.nodes():
            h.remove()
        if self._frame is not None:
            self._frame.remove()
            self._frame = None
        self.handles.clear()
        self.paths.clear()
        self.hints.clear()
        self.ghosts.clear()
        self.robots.clear()
        self.goals.clear()
        self.goal_windows.clear()
        self.goal_names.clear()
        self.info = self.cells = None


# The two replayed robots on a map with one agent: a red triangle (left) and a blue disc (right).
_REPLAY_ROBOTS = {
    "left": RobotStyle(COLORS["path"], shift=-0.1),
    "right": RobotStyle(COLORS["path_b"], shape="disc", lift=0.1, shift=0.1),
}


def _replay_styles(layout: Scene) -> dict[str, RobotStyle]:
    """One agent: a red triangle and a blue disc. Several: each agent's colour, a shape per side."""
    if len(layout.agents) == 1:
        return dict(_REPLAY_ROBOTS)
    out = {}
    for i, a in enumerate(layout.agents):
        color = AGENT_COLORS[i % len(AGENT_COLORS)]
        out[f"left/{a.name}"] = RobotStyle(color, shift=-0.1)
        out[f"right/{a.name}"] = RobotStyle(color, shape="disc", lift=0.1, shift=0.1)
    return out


class GridReplay:
    """Both sides of a replay on one map: one agent is a red triangle (left) and a blue disc
    (right); several agents keep their colours, triangles left and discs right.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/replay``).
        on_click: Called with the cell clicked (``None``: not clickable).

    Attributes:
        grid: The map.
    """

    def __init__(self, scene: SceneApi, root: str, *, on_click: Callable[[object], None] | None) -> None:
        self.grid = GridScene(scene, f"{root}/grid", on_click=on_click)
        self._drawn: tuple[Scene, PlanSide, PlanSide, bool] | None = None

    def draw(
        self,
        layout: Scene,
        sides: tuple[PlanSide, PlanSide],
        *,
        window: tuple[int, int] | None,
        labels: bool,
    ) -> CameraView:
        """Draw the map and each side's whole path with its step numbers; returns the camera.

        Args:
            layout: The grid scene.
            sides: The two sides.
            window: The goal window ``[lo, hi]`` (``None``: none).
            labels: Name each side's source in the step label too (a saved file has no panel).
        """
        self.clear()
        left, right = sides
        self.grid.draw(layout, window=window, robots=_replay_styles(layout))
        self.grid.show_whole(
            {
                **agent_paths(layout, left.steps, side="left"),
                **agent_paths(layout, right.steps, side="right"),
            }
        )
        self._drawn = (layout, left, right, labels)
        return grid_camera(layout.width, layout.height)

    def frame(self, t: int) -> None:
        """Show step ``t``: each robot at its cell, its path so far (nothing before a draw)."""
        if self._drawn is None:
            return
        layout, left, right, full = self._drawn
        paths = {
            **agent_paths(layout, left.at(t), side="left"),
            **agent_paths(layout, right.at(t), side="right"),
        }
        a, b = (s.label if full else s.verdict.status for s in (left, right))
        if len(layout.agents) == 1:
            note = f"red: {a} · blue: {b}" if full else f"red {a} · blue {b}"
        else:
            note = f"triangles: {a} · discs: {b}" if full else f"triangles {a} · discs {b}"
        self.grid.update(paths, t, note=note)

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now."""
        return self.grid.nodes()

    def clear(self) -> None:
        """Remove every node."""
        self.grid.clear()
        self._drawn = None


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _last_step(steps: Sequence[Step], agents: int) -> int:
    """A grid plan's last step: its length less one, or (several agents) its longest path's."""
    if agents > 1:
        return max((len(p) for p in steps), default=1) - 1
    return len(steps) - 1


class GridDrawer:
    """The ``grid`` kind's :class:`~workbench.scenes.common.Drawer`."""

    kind: SceneKind = "grid"
    can_wait = True  # a robot may stay on its cell for a step

    def annotation_part(self, scene: SceneApi, root: str, *, on_pick: Callable[[Step], None]) -> GridScene:
        return GridScene(scene, f"{root}/grid", on_click=on_pick)

    def pick(self, step: Step, actions: KeyActions) -> object:
        return actions.move(step)

    def draw(self, part: GridScene, entry: EnvEntry, layout: Scene) -> CameraView:
        part.draw(layout, window=entry.goal_window)
        return grid_camera(layout.width, layout.height)

    def update(
        self,
        part: GridScene,
        layout: Scene,
        steps: Sequence[Step],
        check: LiveCheck,
        *,
        t: int,
        finished: bool,
        agent: int | None,
    ) -> None:
        """Move the robots, draw the paths, and highlight the next cells of the robot the keys
        move (``agent``; ``None``: no hints, e.g. a record under review)."""
        part.update(agent_paths(layout, steps), t, hit=check.violated_cells)
        path: Sequence[Step] = ()
        if not finished and agent is not None:  # several robots: one path each, the chosen one's
            several = len(layout.agents) > 1
            path = (steps[agent] if 0 <= agent < len(steps) else ()) if several else steps
        part.show_moves((int(path[-1][0]), int(path[-1][1])) if path else None)

    def start(self, layout: Scene) -> list[Step]:
        """Every robot on its start cell (one path per robot when several share the map)."""
        if len(layout.agents) > 1:
            return [((int(a.start[0]), int(a.start[1])),) for a in layout.agents]
        sx, sy = layout.agents[0].start
        return [(sx, sy)]

    def step(self, layout: Scene, steps: Sequence[Step]) -> int:
        return _last_step(steps, len(layout.agents))

    def keys(self, layout: Scene, actions: KeyActions) -> list[KeyBinding]:
        out = [
            KeyBinding(f"Move {name}", key, None, functools.partial(actions.move_by, d))
            for name, key, d in (
                ("up", "arrowup", (0, 1)),
                ("down", "arrowdown", (0, -1)),
                ("left", "arrowleft", (-1, 0)),
                ("right", "arrowright", (1, 0)),
            )
        ]
        out.append(KeyBinding("Wait (Space)", "space", None, actions.wait))
        if len(layout.agents) > 1:  # the digit keys choose which robot moves
            for i, agent in enumerate(layout.agents[:9]):
                choose = functools.partial(actions.select_agent, i)
                out.append(KeyBinding(f"Choose robot {i + 1} ({agent.name})", str(i + 1), None, choose))
        return out

    def replay_part(
        self, scene: SceneApi, root: str, *, on_click: Callable[[object], None] | None
    ) -> GridReplay:
        return GridReplay(scene, root, on_click=on_click)

    def draw_replay(
        self,
        part: GridReplay,
        layout: Scene,
        sides: tuple[PlanSide, PlanSide],
        *,
        window: tuple[int, int] | None,
        labels: bool,
        check: Callable[[list[Step]], LiveCheck] | None,
    ) -> CameraView:
        return part.draw(layout, sides, window=window, labels=labels)

    def replay_frame(self, part: GridReplay, t: int) -> None:
        part.frame(t)

    def replay_length(self, layout: Scene, sides: tuple[PlanSide, PlanSide]) -> int:
        """A plan's last step (of several robots: its longest path's), at least 1."""
        return max(1, *(_last_step(s.steps, len(layout.agents)) for s in sides))

    def size_text(self, layout: Scene) -> str:
        what = f"{layout.width}×{layout.height}"
        if len(layout.agents) > 1:
            what += f" · {len(layout.agents)} robots"
        return what

    def guide_html(self, layout: Scene) -> str:
        if len(layout.agents) > 1:
            n = min(len(layout.agents), 9)
            robots = []
            for i, a in enumerate(layout.agents):
                hex_, name = (
                    AGENT_COLOR_HEX[i % len(AGENT_COLOR_HEX)],
                    AGENT_COLOR_NAMES[i % len(AGENT_COLOR_NAMES)],
                )
                window = f"in [{a.window[0]}, {a.window[1]}]" if a.window is not None else "(no window)"
                robots.append(
                    f"<li><b style='color:{hex_}'>▲ {_e(a.name)}</b> is {name}: from the {name} disc "
                    f"[{a.start[0]}, {a.start[1]}] to the goal ringed {name} [{a.goal[0]}, {a.goal[1]}] "
                    f"{window}</li>"
                )
            return (
                f"Move every robot to its own goal. 1–{n} choose the robot the keys and clicks move "
                "(its next cells are highlighted); click a highlighted cell or use the arrow keys, Space "
                "to wait. A goal is <span style='color:#f58c14'>●</span> outside its robot's time "
                "window, <span style='color:#28be50'>●</span> inside. Never two robots on one cell, "
                f"never swapping cells; off the dark obstacles.<ul style='margin:0'>{''.join(robots)}</ul>"
            )
        return (
            "Move the robot (▲) from the blue disc to the goal: click a highlighted cell or use "
            "the arrow keys, Space to wait. Goal <span style='color:#f58c14'>●</span> outside its "
            "time window, <span style='color:#28be50'>●</span> inside. Stay on the map and off the "
            "dark obstacles."
        )

    def keys_help(self, layout: Scene) -> tuple[str, str]:
        if len(layout.agents) > 1:
            n = min(len(layout.agents), 9)
            names = ", ".join(
                f"{i + 1} {a.name} ({AGENT_COLOR_NAMES[i % len(AGENT_COLOR_NAMES)]})"
                for i, a in enumerate(layout.agents[:9])
            )
            return f"1–{n} choose the robot ({_e(names)}) · arrow keys (or a click) move it · Space waits", ""
        return "arrow keys move the robot · Space waits", ""

    def typed_note_html(self, layout: Scene) -> str:
        return (
            f"<br>the map's own rules are checked too: stay on the {layout.width}×"
            f"{layout.height} map, avoid its {len(layout.obstacles)} obstacle(s), reach G"
        )

    def replay_marks_html(self, layout: Scene) -> tuple[str, str]:
        if len(layout.agents) > 1:  # one colour per robot, one shape per side
            robots = ", ".join(
                f'<span style="color:{AGENT_COLOR_HEX[i % len(AGENT_COLOR_HEX)]}">{_e(a.name)} '
                f"{AGENT_COLOR_NAMES[i % len(AGENT_COLOR_NAMES)]}</span>"
                for i, a in enumerate(layout.agents)
            )
            return (f"▲ triangles ({robots})", f"● discs ({robots})")
        return (
            '<span style="color:#d93025">▲</span> red triangle',
            '<span style="color:#2855e6">●</span> blue disc',
        )

    def figure(self, entry: EnvEntry, sides: tuple[PlanSide, PlanSide], fmt: str) -> bytes:
        """Both whole paths on the map (:func:`safenet_core.figures.render_figure`, as ``plans figure``)."""
        from safenet_core.figures import render_figure

        return render_figure(entry, sides, fmt)


DRAWER = GridDrawer()
"""The one ``grid`` drawer (its entry in :data:`workbench.scenes.DRAWERS`)."""
