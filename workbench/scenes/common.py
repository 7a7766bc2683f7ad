"""What every scene kind's drawer shares: colours, the camera, fresh node names, and the
:class:`Drawer` protocol each kind's module implements (:mod:`workbench.scenes`).

A drawer is everything the workbench does that differs between one kind of
:class:`~safenet_core.tasks.Scene` and another: the annotation scene (draw, update), the editor's
start and step count, the keys, the replay (its parts, its frames, its length; the saved HTML
file is recorded from the same hooks), the texts the panels show, and the figure. Generic code
looks the drawer up by kind in one table and never compares kinds itself.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from viser import SceneApi, SceneNodeHandle

    from safenet_core.annotation.sides import PlanSide
    from safenet_core.tasks import Scene, SceneKind
    from safenet_core.tasks.entries import EnvEntry, LiveCheck, Step

__all__ = [
    "AGENT_COLORS",
    "AGENT_COLOR_HEX",
    "AGENT_COLOR_NAMES",
    "COLORS",
    "CameraView",
    "Drawer",
    "KeyActions",
    "KeyBinding",
    "Part",
    "box_mesh",
    "fresh",
]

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


def fresh(scene: SceneApi, root: str) -> tuple[str, SceneNodeHandle]:
    """A subtree name under ``root`` that no earlier draw has used, and a frame there: removing it
    after the draw's nodes takes the group frames viser made above them (``…/d2/obstacles``)
    too, which otherwise stayed in every tab, 3 to 5 per environment opened."""
    name = f"{root}/d{next(_DRAWS)}"
    return name, scene.add_frame(name, show_axes=False)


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


def box_mesh(extents: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The vertices and faces of a box (for batched meshes)."""
    import trimesh

    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices, dtype=np.float32), np.asarray(m.faces, dtype=np.uint32)


@dataclass(frozen=True)
class KeyBinding:
    """One key of an environment: a command in viser's palette with its hotkey.

    Attributes:
        label: The command's name (``"Place block A"``, ``"Move up"``).
        key: viser's hotkey name (``"A"``, ``"arrowup"``, ``"space"``).
        modifier: ``"shift"`` or ``None``.
        action: What it does (one call into the controller).
    """

    label: str
    key: Any  # viser's literal key and modifier names: Any spares restating its private aliases
    modifier: Any
    action: Callable[[], object]


@dataclass(frozen=True)
class KeyActions:
    """The edits a drawer's keys and clicks may bind (the app gives the tab's controller's methods).

    Attributes:
        place: Put a block on the stack, by label.
        move: Move the chosen robot to a cell (a click on it).
        move_by: Move the chosen robot one cell, by ``(dx, dy)``.
        wait: The chosen robot stays one step.
        select_agent: Choose the robot the keys move (0-based).
    """

    place: Callable[[str], object]
    move: Callable[[tuple[int, int]], object]
    move_by: Callable[[tuple[int, int]], object]
    wait: Callable[[], object]
    select_agent: Callable[[int], object]


class Part(Protocol):
    """What a drawer draws into: nodes it can list (to show or hide together) and remove."""

    def nodes(self) -> list[SceneNodeHandle]:
        """Every node drawn now."""
        ...

    def clear(self) -> None:
        """Remove every node."""
        ...


class Drawer(Protocol):
    """Everything the workbench does that differs between scene kinds (one module per kind).

    Attributes:
        kind: The kind of scene it draws.
        can_wait: Whether a step may stay where it is (the *Wait* button).
    """

    kind: SceneKind
    can_wait: bool

    # -- the annotation scene --------------------------------------------------------------------

    def annotation_part(self, scene: SceneApi, root: str, *, on_pick: Callable[[Step], None]) -> Part:
        """The drawing this kind's annotation scene lives in (under ``root``), made once per tab;
        a click on something an edit can choose calls ``on_pick`` with that step (a block's
        label, a cell)."""
        ...

    def pick(self, step: Step, actions: KeyActions) -> object:
        """What choosing ``step`` in the scene (:meth:`annotation_part`'s ``on_pick``) does."""
        ...

    def draw(self, part: Any, entry: EnvEntry, layout: Scene) -> CameraView:
        """Draw an environment into :meth:`annotation_part`'s drawing; returns the camera."""
        ...

    def update(
        self,
        part: Any,
        layout: Scene,
        steps: Sequence[Step],
        check: LiveCheck,
        *,
        t: int,
        finished: bool,
        agent: int | None,
    ) -> None:
        """Show a plan in progress and its check (see :meth:`workbench.scene.EnvScene.update`)."""
        ...

    # -- the editor ------------------------------------------------------------------------------

    def start(self, layout: Scene) -> list[Step]:
        """The trajectory before the first edit."""
        ...

    def step(self, layout: Scene, steps: Sequence[Step]) -> int:
        """The step a trajectory has reached (blocks placed, or moves made)."""
        ...

    def keys(self, layout: Scene, actions: KeyActions) -> list[KeyBinding]:
        """The keys that edit this scene's plan."""
        ...

    # -- the replay (in the app and in the saved HTML file) --------------------------------------

    def replay_part(self, scene: SceneApi, root: str, *, on_click: Callable[[object], None] | None) -> Part:
        """The drawing both sides of a replay live in (under ``root``)."""
        ...

    def draw_replay(
        self,
        part: Any,
        layout: Scene,
        sides: tuple[PlanSide, PlanSide],
        *,
        window: tuple[int, int] | None,
        labels: bool,
        check: Callable[[list[Step]], LiveCheck] | None,
    ) -> CameraView:
        """Draw two sides (see :meth:`workbench.scene.ReplayScene.draw`); returns the camera."""
        ...

    def replay_frame(self, part: Any, t: int) -> None:
        """Show step ``t`` of the replay :meth:`draw_replay` drew last."""
        ...

    def replay_length(self, layout: Scene, sides: tuple[PlanSide, PlanSide]) -> int:
        """The last time step of a replay."""
        ...

    # -- texts (escaped HTML) --------------------------------------------------------------------

    def size_text(self, layout: Scene) -> str:
        """The size of an environment in the environment list (``"6 blocks"``, ``"5×4"``)."""
        ...

    def guide_html(self, layout: Scene) -> str:
        """Short instructions and the colour legend."""
        ...

    def keys_help(self, layout: Scene) -> tuple[str, str]:
        """The keys sentence of this kind, and extra attributes of the keys line (``data-bag``)."""
        ...

    def typed_note_html(self, layout: Scene) -> str:
        """What a typed environment of this kind checks besides its formula (``""``: nothing)."""
        ...

    def replay_marks_html(self, layout: Scene) -> tuple[str, str]:
        """Which mark in the replay scene is the left side, and which the right."""
        ...

    # -- the figure ------------------------------------------------------------------------------

    def figure(self, entry: EnvEntry, sides: tuple[PlanSide, PlanSide], fmt: str) -> bytes:
        """The publication figure of a replay (``pdf`` or ``png``)."""
        ...
