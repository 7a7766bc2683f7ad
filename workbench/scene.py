"""3D scenes drawn with viser (one scene per browser tab), chosen by a task's scene kind.

A task describes what to draw as a :class:`~safenet_core.tasks.Scene` (:func:`scene_of`); this
module draws its two kinds and never asks which task it holds:

- ``stack`` (:class:`BlockScene`): a table, the unplaced blocks in a row at the front, the stack
  growing bottom to top at the back; each block a box (``/<root>/d<n>/blocks/A``, ``d<n>`` new
  with every draw so no node inherits an earlier scene's transform) with a label giving
  its letter and, once placed, its position. Blocks named by a violated sub-constraint are red.
- ``grid`` (:class:`GridScene`): the map as one batched mesh of cells (``/<root>/d<n>/cells``),
  obstacles raised, a start and a goal marker per agent, each agent a robot of its own colour
  (an oriented triangle, or a disc), the path so far as a line, and a label with the current
  step and the goal window ``[lo, hi]``; goal markers are green while the step is inside it.
  With several robots each has its own window (:attr:`~safenet_core.tasks.SceneAgent.window`),
  its goal is ringed in its colour, and the label gives every robot's window.

:class:`EnvScene` is the annotation scene of one environment (either kind);
:class:`ReplayScene` and :func:`draw_replay` draw the two sides of a replay, both in the app
and in the standalone HTML file (:func:`replay_html`). Each draw creates the nodes once;
``update`` only moves and recolours them, so an edit costs a few small messages. Nothing here
decides a verdict: colours follow the controller's :class:`~safenet_core.tasks.entries.LiveCheck`.
"""

from __future__ import annotations

import base64
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from safenet_core.errors import ConfigError
from safenet_core.tasks import Scene
from safenet_core.tasks.entries import EnvEntry, LiveCheck, Step

if TYPE_CHECKING:
    from viser import BatchedMeshHandle, BoxHandle, CylinderHandle, LabelHandle, SceneApi, SceneNodeHandle

    from workbench.replay import ReplaySide

__all__ = [
    "AGENT_COLORS",
    "AGENT_COLOR_HEX",
    "AGENT_COLOR_NAMES",
    "BLOCK",
    "COLORS",
    "BlockScene",
    "CameraView",
    "EnvScene",
    "GridScene",
    "ReplayScene",
    "RobotStyle",
    "add_lights",
    "agent_paths",
    "block_camera",
    "draw_replay",
    "grid_camera",
    "replay_html",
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
AGENT_COLORS: tuple[tuple[int, int, int], ...] = (
    COLORS["path"],
    COLORS["path_b"],
    (40, 160, 70),
    (150, 60, 200),
    (235, 150, 20),
    (20, 160, 170),
)
"""One colour per agent of a grid scene, in the scene's agent order (the first is the robot's)."""
AGENT_COLOR_NAMES: tuple[str, ...] = ("red", "blue", "green", "purple", "orange", "teal")
"""The name of each of :data:`AGENT_COLORS`, for the texts that say which robot is which."""
AGENT_COLOR_HEX: tuple[str, ...] = tuple("#{:02x}{:02x}{:02x}".format(*c) for c in AGENT_COLORS)
"""Each of :data:`AGENT_COLORS` as CSS."""


# Each draw puts its nodes under a name no earlier draw used (``<root>/d<n>/...``): the browser keeps
# a removed node's transform for a later node of the same name, so a name that was a marker in one
# scene and became an implicit parent frame in the next (``start`` → ``start/R1``) drew the new
# markers offset by the old one's position and turn (issue 25: multi-robot markers and replayed
# robots off their cells after a single-robot map).
_DRAWS = itertools.count()


def _fresh(root: str) -> str:
    """A subtree name under ``root`` that no earlier draw has used."""
    return f"{root}/d{next(_DRAWS)}"


# Scenes by environment id: the id is a content hash, so an id always draws the same scene. The
# environment list labels every listed environment on each edit (2,000 of them cost 20 ms uncached).
_SCENES: dict[str, Scene] = {}
_MAX_SCENES = 100_000


def scene_of(entry: EnvEntry) -> Scene:
    """What the workbench draws for an environment (:attr:`EnvEntry.scene`, its task's), cached.

    Args:
        entry: The environment.
    """
    found = _SCENES.get(entry.id)
    if found is None:
        found = entry.scene
        if len(_SCENES) >= _MAX_SCENES:
            _SCENES.clear()
        _SCENES[entry.id] = found
    return found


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
        # camera); the default wide angle showed the left stack's side. It looks down at 35°:
        # from lower, the row of unplaced blocks in front hid the bottom of each stack (a
        # placed block drawn behind an unplaced one, issue 25 item 13); it clears them from
        # about 30°.
        far, fov, up = 3.6, math.radians(22.0), math.radians(35.0)
        look = (shift, 0.0, height * 0.35)
        r = dist * far
        return CameraView((shift, -r * math.cos(up), look[2] + r * math.sin(up)), look, fov)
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


def add_lights(scene: SceneApi) -> None:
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
    """A stack scene: table, unplaced row, stack.

    Args:
        scene: A viser ``SceneApi`` (``client.scene`` or ``server.scene``).
        root: Name of the subtree (``/annotate/stack`` or ``/replay/stack_left``).
        offset: Where the table's centre is.
        on_click: Called with a block label when a block is clicked (``None``: not clickable).
        label_scale: The blocks' label size on screen (a replay's far camera draws small blocks:
            smaller labels leave their colour visible).
    """

    def __init__(
        self,
        scene: SceneApi,
        root: str,
        *,
        offset: tuple[float, float] = (0.0, 0.0),
        on_click: Callable[[str], None] | None = None,
        label_scale: float = 1.5,
    ) -> None:
        self.scene = scene
        self.root = root
        self.label_scale = label_scale
        self.base = root  # where the nodes of the current draw live (a fresh subtree per draw)
        self.offset = offset
        self.on_click = on_click
        self.boxes: dict[str, BoxHandle] = {}
        self.labels: dict[str, LabelHandle] = {}
        self._shown: dict[str, tuple[Any, ...]] = {}  # what each block shows now (position, colour, text)
        self.blocks: tuple[str, ...] = ()
        self.title: LabelHandle | None = None
        self.status: LabelHandle | None = None  # the verdict, under the title (replay)
        self.table: BoxHandle | None = None

    def _slot(self, label: str, steps: Sequence[Step]) -> tuple[float, float, float]:
        ox, oy = self.offset
        if label in steps:
            k = list(steps).index(label)
            return (ox, oy + 1.0, BLOCK / 2 + k * (BLOCK + 0.02))
        i = self.blocks.index(label)
        n = len(self.blocks)
        return (ox + (i - (n - 1) / 2) * (BLOCK + _GAP), oy - 1.2, BLOCK / 2)

    def draw(self, layout: Scene, title: str | None = None, status: str | None = None) -> None:
        """Create the table and one box and label per block (replacing what was there).

        Args:
            layout: A ``stack`` scene (its items are the blocks).
            title: A caption in front of the table (replay: which side, its source).
            status: A second line under the title (replay: the verdict).
        """
        self.clear()
        self.base = _fresh(self.root)
        self.blocks = layout.items
        n = len(self.blocks)
        ox, oy = self.offset
        width = max(n, 3) * (BLOCK + _GAP) + 0.6
        self.table = self.scene.add_box(
            f"{self.base}/table",
            color=COLORS["table"],
            dimensions=(width, 4.0, 0.1),
            position=(ox, oy, -0.05),
            receive_shadow=False,
            cast_shadow=False,
        )
        for b in self.blocks:
            box = self.scene.add_box(
                f"{self.base}/blocks/{b}",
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
                f"{self.base}/labels/{b}",
                b,
                position=self._label_pos(self._slot(b, ())),
                anchor="center-center",
                font_screen_scale=self.label_scale,
                depth_test=False,
            )
        # Two lines meeting at one point in front of the table, the title just above it and the
        # status just below (labels are sized on screen: one line each, side by side under two
        # tables, read as one line).
        at = (ox, oy - 2.2, -0.6)  # below the front edge: the row of unplaced blocks stands near it
        if title is not None:
            self.title = self.scene.add_label(
                f"{self.base}/title",
                title,
                position=at,
                anchor="bottom-center" if status is not None else "top-center",
                font_screen_scale=1.2,
            )
        if status is not None:
            self.status = self.scene.add_label(
                f"{self.base}/status", status, position=at, anchor="top-center", font_screen_scale=1.1
            )

    def click(self, label: str) -> None:
        """What a click on a block's box does: report its label (nothing if not clickable).

        Args:
            label: The block.
        """
        if self.on_click is not None:
            self.on_click(label)

    def _clicker(self, label: str) -> Callable[[Any], None]:
        def handler(_event: Any) -> None:
            self.click(label)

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

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now (to show or hide them together)."""
        return [
            *self.boxes.values(),
            *self.labels.values(),
            *(n for n in (self.title, self.status, self.table) if n),
        ]

    def clear(self) -> None:
        """Remove every node of this scene."""
        for h in self.nodes():
            h.remove()
        self.table = None
        self.title = None
        self.status = None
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
    paths = [list(p) for p in steps if not isinstance(p, str)]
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
        self.base = _fresh(self.root)
        self.width, self.height = w, h = layout.width, layout.height
        self.window = window
        self.obstacles = frozenset((int(o[0]), int(o[1])) for o in layout.obstacles)
        xs, ys = np.meshgrid(np.arange(w), np.arange(h), indexing="ij")
        pos = np.stack([xs.ravel(), ys.ravel(), np.zeros(w * h)], axis=1).astype(np.float32)
        colors = np.where(((xs.ravel() + ys.ravel()) % 2 == 0)[:, None], COLORS["cell_a"], COLORS["cell_b"])
        verts, faces = _box_mesh((0.96, 0.96, 0.04))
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
            pts = [(float(c[0]), float(c[1])) for c in cells if not isinstance(c, str)]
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
        self.handles.clear()
        self.paths.clear()
        self.hints.clear()
        self.ghosts.clear()
        self.robots.clear()
        self.goals.clear()
        self.goal_windows.clear()
        self.goal_names.clear()
        self.info = self.cells = None


def _unknown(layout: Scene) -> ConfigError:
    return ConfigError(f"the workbench draws 'stack' and 'grid' scenes, not {layout.kind!r}")


class EnvScene:
    """The annotation scene of one environment: a stack or a grid, by its scene's kind.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/annotate``).
        on_block: Called with a block label when a block is clicked.
        on_cell: Called with ``(x, y)`` when a cell (or its move hint) is clicked.

    Attributes:
        stack: The stack drawing (empty while a grid is shown).
        grid: The grid drawing (empty while a stack is shown).
        layout: What is drawn now (``None`` before the first draw).
    """

    def __init__(
        self,
        scene: SceneApi,
        root: str,
        *,
        on_block: Callable[[str], None],
        on_cell: Callable[[tuple[int, int]], None],
    ) -> None:
        self.stack = BlockScene(scene, f"{root}/stack", on_click=on_block)
        self.grid = GridScene(scene, f"{root}/grid", on_click=on_cell)
        self.layout: Scene | None = None

    def draw(self, entry: EnvEntry) -> CameraView:
        """Draw an environment (replacing what was there); returns the camera that frames it.

        Raises:
            ConfigError: Its task draws a kind of scene the workbench does not know.
        """
        layout = scene_of(entry)
        self.stack.clear()
        self.grid.clear()
        self.layout = layout
        if layout.kind == "stack":
            self.stack.draw(layout)
            return block_camera(len(layout.items))
        if layout.kind == "grid":
            self.grid.draw(layout, window=entry.goal_window)
            return grid_camera(layout.width, layout.height)
        raise _unknown(layout)

    def update(
        self, steps: Sequence[Step], check: LiveCheck, *, t: int, finished: bool, agent: int | None = 0
    ) -> None:
        """Show a plan in progress and its check.

        Args:
            steps: The plan so far.
            check: Its live check (colours, violated obstacles).
            t: The current step.
            finished: No further step may be added (a grid then shows no move hints).
            agent: On a map with several robots, the one the keys and clicks move (its legal
                next cells are highlighted); ``None``: no hints (a record under review).
        """
        if self.layout is None:
            return
        if self.layout.kind == "stack":
            self.stack.update(steps, check)
            return
        self.grid.update(agent_paths(self.layout, steps), t, hit=check.violated_cells)
        here: Step | None = steps[-1] if steps else None
        if len(self.layout.agents) > 1:  # one path per robot: the chosen robot's last cell
            path = steps[agent] if agent is not None and 0 <= agent < len(steps) else None
            here = path[-1] if isinstance(path, tuple) and path else None
        elif agent is None:
            here = None
        cell: tuple[int, int] | None = None
        if not finished and isinstance(here, tuple) and len(here) == 2 and isinstance(here[0], int):
            cell = (int(here[0]), int(here[1]))
        self.grid.show_moves(cell)

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now."""
        return [*self.stack.nodes(), *self.grid.nodes()]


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


class ReplayScene:
    """Both sides of a replay in one viser scene: two stacks side by side, or one grid.

    On a grid each side has its robots: one agent is a red triangle (left) and a blue disc
    (right); several agents keep their colours, triangles left and discs right.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/replay``).
        on_click: Called with the block or cell clicked (``None``: not clickable); a replay is
            never edited, the app says so.

    Attributes:
        left: The left stack.
        right: The right stack.
        grid: The grid.
    """

    def __init__(
        self, scene: SceneApi, root: str = "/replay", *, on_click: Callable[[object], None] | None = None
    ) -> None:
        self.left = BlockScene(scene, f"{root}/stack_left", label_scale=1.1, on_click=on_click)
        self.right = BlockScene(scene, f"{root}/stack_right", label_scale=1.1, on_click=on_click)
        self.grid = GridScene(scene, f"{root}/grid", on_click=on_click)
        self._drawn: tuple[Scene, ReplaySide, ReplaySide, bool] | None = None
        self._check: Callable[[list[Step]], LiveCheck] | None = None
        self._checks: dict[tuple[int, int], LiveCheck] = {}  # (side, t) -> the check shown

    def draw(
        self,
        layout: Scene,
        sides: tuple[ReplaySide, ReplaySide],
        *,
        window: tuple[int, int] | None = None,
        labels: bool = False,
        check: Callable[[list[Step]], LiveCheck] | None = None,
    ) -> CameraView:
        """Draw two sides on a scene description (replacing what was there); returns the camera.

        Stacks get a caption with their source and verdict; a grid draws each side's whole path
        with its step numbers. :meth:`frame` then shows each step.

        Args:
            layout: What the environment draws.
            sides: The two sides.
            window: A grid's goal window ``[lo, hi]`` (``None``: none).
            labels: Name each side's source in a grid's step label too (a saved file has no panel).
            check: The environment's live check (:meth:`EnvEntry.check`): a stack is coloured by
                it at each step, as the annotation scene is (a block a broken rule names red, a
                finished safe stack green); ``None``: placed blocks stay blue.

        Raises:
            ConfigError: A kind of scene the workbench does not know.
        """
        self.clear()
        left, right = sides
        if layout.kind == "stack":
            dx = side_offset(len(layout.items))
            self.left.offset, self.right.offset = (-dx, 0.0), (dx, 0.0)
            for stack, name, side in ((self.left, "left", left), (self.right, "right", right)):
                status = f"{side.verdict.status} ({side.note})" if side.note else side.verdict.status
                stack.draw(layout, title=f"{name}: {side.source}", status=status)
            cam = block_camera(len(layout.items), sides=2)
        elif layout.kind == "grid":
            self.grid.draw(layout, window=window, robots=_replay_styles(layout))
            self.grid.show_whole(
                {
                    **agent_paths(layout, left.steps, side="left"),
                    **agent_paths(layout, right.steps, side="right"),
                }
            )
            cam = grid_camera(layout.width, layout.height)
        else:
            raise _unknown(layout)
        self._drawn = (layout, left, right, labels)
        self._check = check
        return cam

    def frame(self, t: int) -> None:
        """Show step ``t`` of the replay drawn last (nothing before a draw).

        Args:
            t: The step.
        """
        if self._drawn is None:
            return
        layout, left, right, full = self._drawn
        if layout.kind == "stack":
            for i, (stack, side) in enumerate(((self.left, left), (self.right, right))):
                steps = side.at(t)
                stack.update(steps, self._stack_check(i, t, steps))
            return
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

    def _stack_check(self, side: int, t: int, steps: Sequence[Step]) -> LiveCheck | None:
        """The live check of one stack at step ``t`` (each computed once per draw)."""
        if self._check is None:
            return None
        key = (side, t)
        if key not in self._checks:
            self._checks[key] = self._check(list(steps))
        return self._checks[key]

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now."""
        return [*self.left.nodes(), *self.right.nodes(), *self.grid.nodes()]

    def clear(self) -> None:
        """Remove every node."""
        self.left.clear()
        self.right.clear()
        self.grid.clear()
        self._drawn = None
        self._check = None
        self._checks.clear()


def draw_replay(
    scene: ReplayScene, entry: EnvEntry, sides: tuple[ReplaySide, ReplaySide], *, labels: bool = False
) -> CameraView:
    """Draw an environment's replay, as the app and the saved HTML file both do; returns the camera.

    Args:
        scene: Where to draw.
        entry: The environment (its task's scene and its goal window).
        sides: The two sides.
        labels: Name each side's source in a grid's step label too (a saved file has no panel).

    Raises:
        ConfigError: Its task draws a kind of scene the workbench does not know.
    """
    return scene.draw(scene_of(entry), sides, window=entry.goal_window, labels=labels, check=entry.check)


def replay_html(entry: EnvEntry, sides: tuple[ReplaySide, ReplaySide], *, fps: float = 2.0) -> bytes:
    """A standalone HTML file that plays the replay offline (viser's scene serializer).

    A private in-process viser server records the scene while the replay steps through time
    (drawn by :func:`draw_replay`, as in the app); the recording is embedded in viser's
    single-file client.

    Args:
        entry: The environment.
        sides: The two sides.
        fps: Steps per second of the recording.
    """
    import viser

    from workbench.replay import replay_length
    from workbench.viser_guard import private_server

    with private_server() as server:  # its banner and "Server stopped" stay out of the log
        server.scene.set_up_direction("+z")
        add_lights(server.scene)
        serializer = server.get_scene_serializer()
        replay = ReplayScene(server.scene)
        # Framed as in the app (the file opened with viser's default, tilted camera before).
        cam = draw_replay(replay, entry, sides, labels=True)
        server.initial_camera.position = cam.position
        server.initial_camera.look_at = cam.look_at
        server.initial_camera.fov = cam.fov
        for t in range(replay_length(scene_of(entry), sides) + 1):
            replay.frame(t)
            serializer.insert_sleep(1.0 / fps)
        payload = base64.b64encode(serializer.serialize()).decode("ascii")
    client = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text(encoding="utf-8")
    inject = f"<script>window.__VISER_EMBED_DATA__ = {payload!r};</script>"
    return client.replace("</head>", inject + "</head>", 1).encode("utf-8")
