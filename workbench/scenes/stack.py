"""The ``stack`` scene kind: blocks placed one on another (block world).

- :class:`BlockScene`: a table, the unplaced blocks in a row at the front, the stack growing
  bottom to top at the back; each block a box (``/<root>/d<n>/blocks/A``, ``d<n>`` new with every
  draw so no node inherits an earlier scene's transform) with a label giving its letter and, once
  placed, its position. Blocks named by a violated sub-constraint are red.
- :class:`StackReplay`: a replay's two stacks side by side, each captioned with its source and
  verdict and coloured by the live check at each step.
- :data:`DRAWER`: this kind's :class:`~workbench.scenes.common.Drawer` (the editor's keys, the
  texts, the figure).
"""

from __future__ import annotations

import functools
import html
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from workbench.scenes.common import COLORS, CameraView, KeyActions, KeyBinding, fresh

if TYPE_CHECKING:
    from viser import BoxHandle, LabelHandle, SceneApi, SceneNodeHandle

    from safenet_core.annotation.sides import PlanSide
    from safenet_core.tasks import Scene, SceneKind
    from safenet_core.tasks.entries import EnvEntry, LiveCheck, Step

__all__ = ["BLOCK", "DRAWER", "BlockScene", "StackDrawer", "StackReplay", "block_camera", "side_offset"]

BLOCK = 0.8  # side of a block
_GAP = 0.2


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
        self._frame: SceneNodeHandle | None = None  # the frame at self.base (cleared with it)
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
        self.base, self._frame = fresh(self.scene, self.root)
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
        if self._frame is not None:
            self._frame.remove()
            self._frame = None
        self.table = None
        self.title = None
        self.status = None
        self.boxes.clear()
        self.labels.clear()
        self._shown.clear()


class StackReplay:
    """Both sides of a replay on a stack scene: two tables side by side, coloured alike.

    Args:
        scene: A viser ``SceneApi``.
        root: Name of the subtree (``/replay``).
        on_click: Called with the block clicked (``None``: not clickable).

    Attributes:
        left: The left stack.
        right: The right stack.
    """

    def __init__(self, scene: SceneApi, root: str, *, on_click: Callable[[object], None] | None) -> None:
        self.left = BlockScene(scene, f"{root}/stack_left", label_scale=1.1, on_click=on_click)
        self.right = BlockScene(scene, f"{root}/stack_right", label_scale=1.1, on_click=on_click)
        self._sides: tuple[PlanSide, PlanSide] | None = None
        self._check: Callable[[list[Step]], LiveCheck] | None = None
        self._checks: dict[tuple[int, int], LiveCheck] = {}  # (side, t) -> the check shown

    def draw(
        self,
        layout: Scene,
        sides: tuple[PlanSide, PlanSide],
        *,
        check: Callable[[list[Step]], LiveCheck] | None,
    ) -> CameraView:
        """Draw both stacks, each captioned with its source and verdict; returns the camera.

        Args:
            layout: The stack scene.
            sides: The two sides.
            check: The environment's live check: each stack is coloured by it at each step, as
                the annotation scene is; ``None``: placed blocks stay blue.
        """
        self.clear()
        dx = side_offset(len(layout.items))
        self.left.offset, self.right.offset = (-dx, 0.0), (dx, 0.0)
        for stack, name, side in ((self.left, "left", sides[0]), (self.right, "right", sides[1])):
            status = f"{side.verdict.status} ({side.note})" if side.note else side.verdict.status
            stack.draw(layout, title=f"{name}: {side.source}", status=status)
        self._sides = sides
        self._check = check
        return block_camera(len(layout.items), sides=2)

    def frame(self, t: int) -> None:
        """Show the first ``t`` blocks of each side (nothing before a draw)."""
        if self._sides is None:
            return
        for i, (stack, side) in enumerate(((self.left, self._sides[0]), (self.right, self._sides[1]))):
            steps = side.at(t)
            stack.update(steps, self._stack_check(i, t, steps))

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
        return [*self.left.nodes(), *self.right.nodes()]

    def clear(self) -> None:
        """Remove every node."""
        self.left.clear()
        self.right.clear()
        self._sides = None
        self._check = None
        self._checks.clear()


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


class StackDrawer:
    """The ``stack`` kind's :class:`~workbench.scenes.common.Drawer`."""

    kind: SceneKind = "stack"
    can_wait = False  # every step places a block

    def annotation_part(self, scene: SceneApi, root: str, *, on_pick: Callable[[Step], None]) -> BlockScene:
        return BlockScene(scene, f"{root}/stack", on_click=on_pick)

    def pick(self, step: Step, actions: KeyActions) -> object:
        return actions.place(step)

    def draw(self, part: BlockScene, entry: EnvEntry, layout: Scene) -> CameraView:
        part.draw(layout)
        return block_camera(len(layout.items))

    def update(
        self,
        part: BlockScene,
        layout: Scene,
        steps: Sequence[Step],
        check: LiveCheck,
        *,
        t: int,
        finished: bool,
        agent: int | None,
    ) -> None:
        part.update(steps, check)

    def start(self, layout: Scene) -> list[Step]:
        return []

    def step(self, layout: Scene, steps: Sequence[Step]) -> int:
        return len(steps)

    def keys(self, layout: Scene, actions: KeyActions) -> list[KeyBinding]:
        out = []
        for b in layout.items:
            key, mod = (b, "shift") if b.isupper() else (b.upper(), None)
            out.append(KeyBinding(f"Place block {b}", key, mod, functools.partial(actions.place, b)))
        return out

    def replay_part(
        self, scene: SceneApi, root: str, *, on_click: Callable[[object], None] | None
    ) -> StackReplay:
        return StackReplay(scene, root, on_click=on_click)

    def draw_replay(
        self,
        part: StackReplay,
        layout: Scene,
        sides: tuple[PlanSide, PlanSide],
        *,
        window: tuple[int, int] | None,
        labels: bool,
        check: Callable[[list[Step]], LiveCheck] | None,
    ) -> CameraView:
        return part.draw(layout, sides, check=check)

    def replay_frame(self, part: StackReplay, t: int) -> None:
        part.frame(t)

    def replay_length(self, layout: Scene, sides: tuple[PlanSide, PlanSide]) -> int:
        """The last block placed: every block of the bag, or a longer side's."""
        return max(len(layout.items), *(len(s.steps) for s in sides))

    def size_text(self, layout: Scene) -> str:
        return f"{len(layout.items)} blocks"

    def guide_html(self, layout: Scene) -> str:
        return (
            "Build the stack bottom first: click a block, or press its letter. "
            "<span style='color:#508ceb'>■</span> placed · "
            "<span style='color:#3cb95f'>■</span> every rule holds · "
            "<span style='color:#e63c3c'>■</span> named by a violated rule. "
            "Save a safe stack as golden, a finished unsafe one as a negative."
        )

    def keys_help(self, layout: Scene) -> tuple[str, str]:
        here = "a block's letter places it (Shift+letter for capitals)"
        return here, f' data-bag="{_e(" ".join(layout.items))}"'

    def typed_note_html(self, layout: Scene) -> str:
        return ""

    def replay_marks_html(self, layout: Scene) -> tuple[str, str]:
        return ("◧ left stack", "◨ right stack")

    def figure(self, entry: EnvEntry, sides: tuple[PlanSide, PlanSide], fmt: str) -> bytes:
        """Two labelled stacks (:func:`safenet_core.figures.render_figure`, as ``plans figure``)."""
        from safenet_core.figures import render_figure

        return render_figure(entry, sides, fmt)


DRAWER = StackDrawer()
"""The one ``stack`` drawer (its entry in :data:`workbench.scenes.DRAWERS`)."""
