"""3D scenes drawn with viser (one scene per browser tab), each kind by its drawer.

A task describes what to draw as a :class:`~safenet_core.tasks.Scene` (:func:`scene_of`); this
module never asks which task it holds, nor which kind of scene: each kind's drawer
(:mod:`workbench.scenes`, one module per kind, picked from one table) draws it.

:class:`EnvScene` is the annotation scene of one environment (any kind);
:class:`ReplayScene` and :func:`draw_replay` draw the two sides of a replay, both in the app
and in the standalone HTML file (:func:`replay_html`). Each draw creates the nodes once;
``update`` only moves and recolours them, so an edit costs a few small messages. Nothing here
decides a verdict: colours follow the controller's :class:`~safenet_core.tasks.entries.LiveCheck`.

Each kind's drawing classes live in its module and are named here too, for the app and the
tests: :class:`BlockScene` (``stack``), :class:`GridScene` (``grid``).
"""

from __future__ import annotations

import base64
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from safenet_core.annotation.sides import PlanSide
from safenet_core.tasks import Scene
from safenet_core.tasks.entries import EnvEntry, LiveCheck, Step
from workbench.scenes import DRAWERS, drawer_for
from workbench.scenes.common import AGENT_COLOR_HEX, AGENT_COLOR_NAMES, AGENT_COLORS, COLORS, CameraView
from workbench.scenes.grid import GridReplay, GridScene, RobotStyle, agent_paths, grid_camera
from workbench.scenes.stack import BLOCK, BlockScene, StackReplay, block_camera, side_offset

if TYPE_CHECKING:
    from viser import SceneApi, SceneNodeHandle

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


def add_lights(scene: SceneApi) -> None:
    """Even lighting without an environment map: an ambient light and one from the camera side.

    Args:
        scene: A viser ``SceneApi``.
    """
    scene.configure_environment_map(None)  # building it costs ~5 s of the first frame on software WebGL
    # viser's default lights stay (the scene's look), without their shadows: no node casts or
    # receives one, yet their three cascaded shadow maps were drawn on every frame.
    scene.configure_default_lights(True, cast_shadow=False)
    scene.add_light_ambient("/lights/ambient", intensity=1.0)
    scene.add_light_directional("/lights/front", intensity=1.2, position=(0.0, -10.0, 8.0))


class EnvScene:
    """The annotation scene of one environment, drawn by its scene kind's drawer.

    Every kind's drawing is made once (:meth:`~workbench.scenes.common.Drawer.annotation_part`);
    a draw clears them all and draws into the one of the environment's kind.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/annotate``).
        on_pick: Called with the step a click chose (a block's label, a cell or its move hint);
            the drawer's :meth:`~workbench.scenes.common.Drawer.pick` says what it does.

    Attributes:
        parts: Each kind's drawing, by kind (empty while another kind is shown).
        layout: What is drawn now (``None`` before the first draw).
    """

    def __init__(
        self,
        scene: SceneApi,
        root: str,
        *,
        on_pick: Callable[[Step], None],
    ) -> None:
        self.parts: dict[str, Any] = {
            kind: d.annotation_part(scene, root, on_pick=on_pick) for kind, d in DRAWERS.items()
        }
        self.layout: Scene | None = None

    @property
    def stack(self) -> BlockScene:
        """The ``stack`` kind's drawing."""
        part: BlockScene = self.parts["stack"]
        return part

    @property
    def grid(self) -> GridScene:
        """The ``grid`` kind's drawing."""
        part: GridScene = self.parts["grid"]
        return part

    def draw(self, entry: EnvEntry) -> CameraView:
        """Draw an environment (replacing what was there); returns the camera that frames it.

        Raises:
            ConfigError: Its task draws a kind of scene the workbench does not know.
        """
        layout = scene_of(entry)
        self.clear()
        self.layout = layout
        drawer = drawer_for(layout)
        return drawer.draw(self.parts[drawer.kind], entry, layout)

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
        drawer = drawer_for(self.layout)
        drawer.update(self.parts[drawer.kind], self.layout, steps, check, t=t, finished=finished, agent=agent)

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now."""
        return [n for part in self.parts.values() for n in part.nodes()]

    def clear(self) -> None:
        """Remove every node (nothing is drawn until the next draw)."""
        for part in self.parts.values():
            part.clear()


class ReplayScene:
    """Both sides of a replay in one viser scene, drawn by the scene kind's drawer: two stacks
    side by side, or one grid with each side's robots (one agent: a red triangle left and a
    blue disc right; several: each agent's colour, triangles left and discs right).

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/replay``).
        on_click: Called with the block or cell clicked (``None``: not clickable); a replay is
            never edited, the app says so.

    Attributes:
        parts: Each kind's replay drawing, by kind.
    """

    def __init__(
        self, scene: SceneApi, root: str = "/replay", *, on_click: Callable[[object], None] | None = None
    ) -> None:
        self.parts: dict[str, Any] = {
            kind: d.replay_part(scene, root, on_click=on_click) for kind, d in DRAWERS.items()
        }
        self._drawn: Scene | None = None

    @property
    def left(self) -> BlockScene:
        """The left stack (the ``stack`` kind's replay drawing)."""
        part: StackReplay = self.parts["stack"]
        return part.left

    @property
    def right(self) -> BlockScene:
        """The right stack."""
        part: StackReplay = self.parts["stack"]
        return part.right

    @property
    def grid(self) -> GridScene:
        """The map (the ``grid`` kind's replay drawing)."""
        part: GridReplay = self.parts["grid"]
        return part.grid

    def draw(
        self,
        layout: Scene,
        sides: tuple[PlanSide, PlanSide],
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
        drawer = drawer_for(layout)
        part = self.parts[drawer.kind]
        cam = drawer.draw_replay(part, layout, sides, window=window, labels=labels, check=check)
        self._drawn = layout
        return cam

    def frame(self, t: int) -> None:
        """Show step ``t`` of the replay drawn last (nothing before a draw).

        Args:
            t: The step.
        """
        if self._drawn is None:
            return
        drawer = drawer_for(self._drawn)
        drawer.replay_frame(self.parts[drawer.kind], t)

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now."""
        return [n for part in self.parts.values() for n in part.nodes()]

    def clear(self) -> None:
        """Remove every node."""
        for part in self.parts.values():
            part.clear()
        self._drawn = None


def draw_replay(
    scene: ReplayScene, entry: EnvEntry, sides: tuple[PlanSide, PlanSide], *, labels: bool = False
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


def replay_html(entry: EnvEntry, sides: tuple[PlanSide, PlanSide], *, fps: float = 2.0) -> bytes:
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
        layout = scene_of(entry)
        for t in range(drawer_for(layout).replay_length(layout, sides) + 1):
            replay.frame(t)
            serializer.insert_sleep(1.0 / fps)
        payload = base64.b64encode(serializer.serialize()).decode("ascii")
    client = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_text(encoding="utf-8")
    inject = f"<script>window.__VISER_EMBED_DATA__ = {payload!r};</script>"
    return client.replace("</head>", inject + "</head>", 1).encode("utf-8")
