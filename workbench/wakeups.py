"""viser's message buffers wake their event loop safely from any thread.

viser (pinned ``<1.2``) queues a GUI or scene update on the thread that makes it (the workbench's
callbacks and tab builds run on worker threads) and then calls ``set()`` on the buffer's
``asyncio.Event`` from that thread. ``asyncio.Event`` is not thread-safe: ``set`` walks the
event's waiters while the event loop adds and removes them. A CI run saw ``RuntimeError: deque
mutated during iteration`` raised out of a tab's first refresh, so the tab was never built (8
tabs connecting at once); a stress test of a plain ``asyncio.Event`` set from one thread while 30
coroutines wait on it raised it 2 to 7 times in 3 seconds (four runs).

:class:`LoopSafeEvent` is an ``asyncio.Event`` whose ``set`` from another thread only raises the
flag (what viser reads at once) and hands the waking of the waiters to the loop
(``call_soon_threadsafe``, at most one wake outstanding, so a burst of updates costs one); on the
loop's own thread it is the plain ``set``. :func:`install` gives one to every message buffer of
one server: its broadcast buffer now, and each tab's buffer as viser makes it (through
:func:`workbench.viser_compat.patch_buffer_events`, per server and undone by the function it
returns). Like :mod:`workbench.ordering`, it refuses (raises) when this viser version keeps its
buffers elsewhere, so an upgrade fails loudly in the tests instead of silently racing again.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

from workbench.viser_compat import patch_buffer_events

__all__ = ["LoopSafeEvent", "install"]


class LoopSafeEvent(asyncio.Event):
    """An ``asyncio.Event`` that any thread may ``set``.

    Args:
        loop: The event loop whose coroutines wait on it.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop
        self._wake_pending = False

    def set(self) -> None:
        """Raise the flag and wake the waiters (on the loop's thread, whichever thread calls)."""
        try:
            running: asyncio.AbstractEventLoop | None = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._home:
            super().set()
            return
        self._value = True
        if self._wake_pending:  # a wake not yet run reads the flag after this: it wakes them
            return
        self._wake_pending = True
        with contextlib.suppress(RuntimeError):  # a closed loop: nothing waits on it any more
            self._home.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        """On the loop: wake whoever waits, unless the flag was cleared since (then it was seen)."""
        self._wake_pending = False
        if self._value:
            for fut in self._waiters:
                if not fut.done():
                    fut.set_result(True)


def install(server: Any) -> Callable[[], None]:
    """Make every message buffer of ``server`` safe to wake from any thread (before tabs connect).

    Only this server's buffers change (its broadcast buffer now, each tab's as viser makes it, on
    the server's event loop); another server in the same process keeps viser's own events.
    Installing twice on one server is harmless.

    Args:
        server: A ``viser.ViserServer``.

    Returns:
        Undo: later buffers of this server get viser's own event again (buffers made meanwhile
        keep theirs, on which coroutines may wait), and viser's class is as it was once no
        server is patched.

    Raises:
        ViserInternalsChanged: This viser version keeps its buffers or their event elsewhere (a
            ``RuntimeError``; the message names the missing internal).
    """
    return patch_buffer_events(server, LoopSafeEvent)
