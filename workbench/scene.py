"""3D scenes for the two tasks, drawn with viser (one scene per browser tab).

- :class:`BlockScene`: a table, the unplaced blocks in a row at the front, the stack growing
  bottom to top at the back; each block a box (``/<root>/blocks/A``) with a label giving its
  letter and, once placed, its position. Blocks named by a violated sub-constraint are red.
- :class:`GridScene`: the map as one batched mesh of cells (``/<root>/cells``), obstacles raised,
  start and goal markers, robots as oriented triangles (or discs), the path so far as a line,
  and a label with the current step and the goal window ``[lo, hi]``; the goal marker is green
  while the current step is inside the window.

Each draw creates the nodes once; :meth:`update` only moves and recolours them, so an edit
costs a few small messages. Nothing here decides a verdict: colours follow the controller's
:class:`~safenet_core.annotation.entries.LiveCheck`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from safenet_core.tasks import Scene, get_task
from safenet_core.annotation.entries import EnvEntry, LiveCheck, Step

__all__ = [
    "BLOCK",
    "COLORS",
    "BlockScene",
    "CameraView",
    "GridScene",
    "RobotStyle",
    "add_lights",
    "block_camera",
    "grid_camera",
    "scene_of",
    "side_offset",
]

BLOCK = 0.8  # side of a block
_GAP = 0.2
COLORS: dict[str, tuple[int, int, int]] = {
    "table": (176, 146, 110),
    "unplaced": (205, 210, 220),
    "placed": (80, 140, 235),
    "violated": (230, 60, 60),
    "safe": (60, 185, 95),
    "cell_a": (236, 238, 242),
    "cell_b": (218, 222, 230),
    "obstacle": (70, 74, 84),
    "start": (80, 140, 235),
    "goal_in": (40, 190, 80),
    "goal_out": (245, 140, 20),
    "path": (220, 40, 40),
    "path_b": (40, 90, 230),
    "hint": (150, 215, 160),
}


def scene_of(entry: EnvEntry) -> Scene:
    """What the workbench draws for an environment: its task's :meth:`~safenet_core.tasks.Task.scene`.

    A typed bag has no core environment (its rules are a free formula): it draws as the stack of
    its blocks.

    Args:
        entry: The environment.
    """
    if entry.env is None:
        return Scene(kind="stack", items=entry.blocks)
    return get_task(entry.task).scene(entry.env)


@dataclass(frozen=True)
class CameraView:
    """Where the camera should be to frame a scene.

    Attributes:
        position: Camera position.
        look_at: The point it looks at.
        fov: Vertical field of view in radians (viser's default is 75°).
    """

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov: float = math.radians(75.0)


def side_offset(n: int) -> float:
    """How far left and right of the centre two tables of ``n`` blocks stand in a replay."""
    return (max(n, 3) * (BLOCK + _GAP) + 0.6) / 2 + 0.5


def block_camera(n: int, *, sides: int = 1) -> CameraView:
    """A camera that frames ``n`` blocks (or two stacks side by side)."""
    width = max(n, 3) * (BLOCK + _GAP) * sides
    height = n * BLOCK
    dist = max(width, height) * 0.85 + 2.5
    # The control panel covers the right of the window: aim right of the centre so the scene
    # sits in the free part.
    shift = width * (0.22 if sides > 1 else 0.12)
    if sides > 1:
        # Two stacks: a far camera with a narrow view sees both nearly head-on (square to the
        # camera); the default wide angle showed the left stack's side.
        far, fov = 3.6, math.radians(22.0)
        return CameraView((shift, -dist * far, height * 0.5 + 2.5), (shift, 0.0, height * 0.35), fov)
    return CameraView((shift, -dist, height * 0.5 + 2.5), (shift, 0.0, height * 0.35))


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


def add_lights(scene: Any) -> None:
    """Even lighting without an environment map: an ambient light and one from the camera side.

    Args:
        scene: A viser ``SceneApi``.
    """
    scene.configure_environment_map(None)  # building it costs ~5 s of the first frame on software WebGL
    scene.add_light_ambient("/lights/ambient", intensity=1.0)
    scene.add_light_directional("/lights/front", intensity=1.2, position=(0.0, -10.0, 8.0))


def _box_mesh(extents: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.uint32)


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


class BlockScene:
    """A block world: table, unplaced row, stack.

    Args:
        scene: A viser ``SceneApi`` (``client.scene`` or ``server.scene``).
        root: Name of the subtree (``/annotate`` or ``/replay/left``).
        offset: Where the table's centre is.
        on_click: Called with a block label when a block is clicked (``None``: not clickable).
    """

    def __init__(
        self,
        scene: Any,
        root: str,
        *,
        offset: tuple[float, float] = (0.0, 0.0),
        on_click: Callable[[str], None] | None = None,
    ) -> None:
        self.scene = scene
        self.root = root
        self.offset = offset
        self.on_click = on_click
        self.boxes: dict[str, Any] = {}
        self.labels: dict[str, Any] = {}
        self._shown: dict[str, tuple[Any, ...]] = {}  # what each block shows now (position, colour, text)
        self.blocks: tuple[str, ...] = ()
        self.title: Any = None
        self.table: Any = None

    def _slot(self, label: str, steps: Sequence[Step]) -> tuple[float, float, float]:
        ox, oy = self.offset
        if label in steps:
            k = list(steps).index(label)
            return (ox, oy + 1.0, BLOCK / 2 + k * (BLOCK + 0.02))
        i = self.blocks.index(label)
        n = len(self.blocks)
        return (ox + (i - (n - 1) / 2) * (BLOCK + _GAP), oy - 1.2, BLOCK / 2)

    def draw(self, entry: EnvEntry, title: str | None = None) -> None:
        """Create the table and one box and label per block (replacing what was there).

        Args:
            entry: The block-world environment.
            title: A caption above the table (replay: the source and its verdict).
        """
        self.clear()
        self.blocks = entry.blocks
        n = len(self.blocks)
        ox, oy = self.offset
        width = max(n, 3) * (BLOCK + _GAP) + 0.6
        self.table = self.scene.add_box(
            f"{self.root}/table",
            color=COLORS["table"],
            dimensions=(width, 4.0, 0.1),
            position=(ox, oy, -0.05),
            receive_shadow=False,
            cast_shadow=False,
        )
        for b in self.blocks:
            box = self.scene.add_box(
                f"{self.root}/blocks/{b}",
                color=COLORS["unplaced"],
                dimensions=(BLOCK, BLOCK, BLOCK),
                position=self._slot(b, ()),
                cast_shadow=False,
                receive_shadow=False,
            )
            if self.on_click is not None:
                box.on_click(self._clicker(b))
            self.boxes[b] = box
            self.labels[b] = self.scene.add_label(
                f"{self.root}/labels/{b}",
                b,
                position=self._label_pos(self._slot(b, ())),
                anchor="center-center",
                font_screen_scale=1.5,
                depth_test=False,
            )
        if title is not None:
            self.title = self.scene.add_label(
                f"{self.root}/title",
                title,
                position=(ox, oy - 2.2, 0.1),
                anchor="top-center",
                font_screen_scale=1.2,
            )

    def _clicker(self, label: str) -> Callable[[Any], None]:
        def handler(_event: Any) -> None:
            assert self.on_click is not None
            self.on_click(label)

        return handler

    @staticmethod
    def _label_pos(p: tuple[float, float, float]) -> tuple[float, float, float]:
        return (p[0], p[1] - BLOCK / 2 - 0.01, p[2])

    def update(
        self, steps: Sequence[Step], check: LiveCheck | None = None, *, title: str | None = None
    ) -> None:
        """Move blocks to the stack or the row, label positions, colour by the check.

        Args:
            steps: The placed blocks, bottom first.
            check: The live check (colours); ``None``: placed blocks are blue.
            title: A new caption.
        """
        violated = check.violated_blocks if check is not None else frozenset()
        done_safe = check is not None and check.complete and check.status == "safe"
        order = list(steps)
        for b, box in self.boxes.items():
            placed = b in order
            p = self._slot(b, order)
            if b in violated:
                color = COLORS["violated"]
            elif placed:
                color = COLORS["safe"] if done_safe else COLORS["placed"]
            else:
                color = COLORS["unplaced"]
            text = f"{b} · {order.index(b) + 1}" if placed else b
            # An edit moves one block: only what changed is sent (a position set costs ~0.2 ms).
            was = self._shown.get(b, (None, None, None))
            self._shown[b] = (p, color, text)
            label = self.labels[b]
            if was[0] != p:
                box.position = p
                label.position = self._label_pos(p)
            if was[1] != color:
                box.color = color
            if was[2] != text:
                label.text = text
        if title is not None and self.title is not None:
            self.title.text = title

    def clear(self) -> None:
        """Remove every node of this scene."""
        for h in [*self.boxes.values(), *self.labels.values()]:
            h.remove()
        if self.table is not None:
            self.table.remove()
            self.table = None
        if self.title is not None:
            self.title.remove()
            self.title = None
        self.boxes.clear()
        self.labels.clear()
        self._shown.clear()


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


class GridScene:
    """A path-planning map with one or more robots.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/annotate`` or ``/replay``).
        on_click: Called with ``(x, y)`` when a cell is clicked (``None``: not clickable).
    """

    def __init__(
        self, scene: Any, root: str, *, on_click: Callable[[tuple[int, int]], None] | None = None
    ) -> None:
        self.scene = scene
        self.root = root
        self.on_click = on_click
        self.handles: list[Any] = []
        self.robots: dict[str, Any] = {}
        self.paths: dict[str, Any] = {}
        self.styles: dict[str, RobotStyle] = {}
        self.width = self.height = 0
        self.window: tuple[int, int] | None = None
        self.goal: Any = None
        self.info: Any = None
        self.cells: Any = None
        self.obstacles: frozenset[tuple[int, int]] = frozenset()
        self.obstacle_boxes: dict[tuple[int, int], Any] = {}
        self._hit: frozenset[tuple[int, int]] = frozenset()  # obstacles drawn red now
        self.hints: list[Any] = []  # the legal next cells (annotation only)
        self.ghosts: list[Any] = []  # whole paths with step labels (replay only)

    def draw(self, entry: EnvEntry, robots: dict[str, RobotStyle] | None = None) -> None:
        """Create the cells, obstacles, markers and robots (replacing what was there).

        Args:
            entry: The path-planning environment.
            robots: Robot name to style; default one red triangle called ``robot``.
        """
        self.clear()
        env = entry.path_env
        self.width, self.height = env.width, env.height
        self.window = entry.goal_window
        self.obstacles = frozenset((int(o[0]), int(o[1])) for o in env.obstacles)
        w, h = env.width, env.height
        xs, ys = np.meshgrid(np.arange(w), np.arange(h), indexing="ij")
        pos = np.stack([xs.ravel(), ys.ravel(), np.zeros(w * h)], axis=1).astype(np.float32)
        colors = np.where(((xs.ravel() + ys.ravel()) % 2 == 0)[:, None], COLORS["cell_a"], COLORS["cell_b"])
        verts, faces = _box_mesh((0.96, 0.96, 0.04))
        self.cells = self.scene.add_batched_meshes_simple(
            f"{self.root}/cells",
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
            self.cells.on_click(self._cell_clicked)
        self.handles.append(self.cells)
        self.obstacle_boxes = {}
        self._hit = frozenset()
        for i, (ox, oy) in enumerate(env.obstacles):
            box = self._box(f"obstacles/{i}", COLORS["obstacle"], (0.9, 0.9, 0.7), (ox, oy, 0.35))
            self.obstacle_boxes[(int(ox), int(oy))] = box
            self.handles.append(box)
        sx, sy = env.start
        self.handles.append(
            self.scene.add_cylinder(
                f"{self.root}/start",
                radius=0.38,
                height=0.05,
                color=COLORS["start"],
                position=(sx, sy, 0.045),
                wxyz=(1.0, 0.0, 0.0, 0.0),
                cast_shadow=False,
                receive_shadow=False,
            )
        )
        gx, gy = env.goal
        self.goal = self.scene.add_cylinder(
            f"{self.root}/goal",
            radius=0.42,
            height=0.08,
            color=COLORS["goal_out"],
            position=(gx, gy, 0.06),
            cast_shadow=False,
            receive_shadow=False,
        )
        self.handles.append(self.goal)
        for k in range(w):
            self.handles.append(
                self.scene.add_label(
                    f"{self.root}/axes/x{k}", str(k), position=(k, -0.9, 0.0), anchor="center-center"
                )
            )
        for k in range(h):
            self.handles.append(
                self.scene.add_label(
                    f"{self.root}/axes/y{k}", str(k), position=(-0.9, k, 0.0), anchor="center-center"
                )
            )
        self.info = self.scene.add_label(
            f"{self.root}/info",
            "",
            position=((w - 1) / 2, h - 0.2, 0.9),
            anchor="bottom-center",
            font_screen_scale=1.2,
        )
        self.handles.append(self.info)
        self.styles = robots or {"robot": RobotStyle(COLORS["path"])}
        tri_v, tri_f = _triangle_mesh(0.95)
        for name, style in self.styles.items():
            if style.shape == "triangle":
                handle = self.scene.add_mesh_simple(
                    f"{self.root}/robots/{name}",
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
                    f"{self.root}/robots/{name}",
                    radius=0.25,
                    color=style.color,
                    position=(sx, sy, 0.25 + style.lift),
                    cast_shadow=False,
                    receive_shadow=False,
                )
            self.robots[name] = handle
            self.handles.append(handle)

    def _box(
        self, name: str, color: tuple[int, int, int], dims: tuple[float, float, float], pos: tuple[float, ...]
    ) -> Any:
        """A box under this scene's root, without shadows."""
        return self.scene.add_box(
            f"{self.root}/{name}",
            color=color,
            dimensions=dims,
            position=pos,
            cast_shadow=False,
            receive_shadow=False,
        )

    def _cell_clicked(self, event: Any) -> None:
        i = event.instance_index
        if i is None or self.on_click is None:
            return
        # Instances are laid out x-major (meshgrid with indexing="ij").
        self.on_click((int(i) // self.height, int(i) % self.height))

    def update(
        self,
        paths: dict[str, Sequence[Step]],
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
            pts = [(float(c[0]), float(c[1])) for c in cells if not isinstance(c, str)] or [(0.0, 0.0)]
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
                    f"{self.root}/paths/{name}",
                    points=seg,
                    colors=style.color,
                    thickness=4.0,
                    thickness_units="screen",
                )
        inside = self.window is not None and self.window[0] <= t <= self.window[1]
        if self.goal is not None:
            self.goal.color = COLORS["goal_in"] if inside else COLORS["goal_out"]
        if self.info is not None:
            window = f"goal window [{self.window[0]}, {self.window[1]}]" if self.window else "no goal window"
            state = "inside" if inside else "outside"
            self.info.text = f"step t = {t} · {window} ({state})" + (f" · {note}" if note else "")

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
            if self.on_click is not None:
                self.on_click(cell)

        return handler

    def show_whole(self, paths: dict[str, Sequence[Step]]) -> None:
        """Draw each path whole, thin, with its step numbers at its cells (the paper's Fig. 7).

        Args:
            paths: Robot name to its whole path.
        """
        for h in self.ghosts:
            h.remove()
        self.ghosts = []
        for name, cells in paths.items():
            style = self.styles[name]
            pts = [(float(c[0]), float(c[1])) for c in cells if not isinstance(c, str)]
            d = style.shift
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
                        f"{self.root}/whole/{name}",
                        points=seg,
                        colors=tuple(int(c * 0.5 + 127) for c in style.color),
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
                        f"{self.root}/whole/{name}_t/{i}",
                        text,
                        position=(px + 2.2 * d, py + 2.2 * d, 0.12),
                        anchor="center-center",
                        font_screen_scale=0.8,
                    )
                )

    def clear(self) -> None:
        """Remove every node of this scene."""
        for h in [*self.handles, *self.paths.values(), *self.hints, *self.ghosts]:
            h.remove()
        self.handles.clear()
        self.paths.clear()
        self.hints.clear()
        self.ghosts.clear()
        self.robots.clear()
        self.goal = self.info = self.cells = None
