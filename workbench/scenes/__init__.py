"""One drawer per scene kind, chosen from one table (:data:`DRAWERS`).

A task says what to draw as a :class:`~safenet_core.tasks.Scene` whose ``kind`` is a
:data:`~safenet_core.tasks.SceneKind`; everything the workbench does that differs between kinds
(the annotation scene, the editor's start and keys, the replay and its saved HTML file, the
panels' texts, the figure) is that kind's :class:`~workbench.scenes.common.Drawer`, one module
each (:mod:`workbench.scenes.stack`, :mod:`workbench.scenes.grid`). Generic code asks
:func:`drawer_for` and never compares kinds itself: a new kind is one module and one row here
(``tests/workbench/test_drawers.py`` keeps both true).
"""

from __future__ import annotations

from collections.abc import Mapping

from safenet_core.errors import ConfigError
from safenet_core.tasks import Scene, SceneKind
from workbench.scenes import grid, stack
from workbench.scenes.common import Drawer, KeyActions, KeyBinding, Part

__all__ = ["DRAWERS", "Drawer", "KeyActions", "KeyBinding", "Part", "drawer_for"]

DRAWERS: Mapping[SceneKind, Drawer] = {
    "stack": stack.DRAWER,
    "grid": grid.DRAWER,
}
"""The one table from a scene kind to its drawer."""


def drawer_for(layout: Scene) -> Drawer:
    """The drawer of a scene's kind.

    Args:
        layout: The scene.

    Raises:
        ConfigError: A kind the workbench has no drawer for.
    """
    found = DRAWERS.get(layout.kind)
    if found is None:
        kinds = " and ".join(repr(k) for k in DRAWERS)
        raise ConfigError(f"the workbench draws {kinds} scenes, not {layout.kind!r}")
    return found
