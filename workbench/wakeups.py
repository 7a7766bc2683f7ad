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
loop's own thread it is the plain ``set``. :func:`install` gives one to every message buffer: the
server's broadcast buffer now, and each tab's buffer as viser makes it. Like
:mod:`workbench.ordering`, it refuses (raises) when this viser version keeps its buffers
elsewhere, so an upgrade fails loudly in the tests instead of silently racing again.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

__all__ = ["LoopSafeEvent", "install"]

_MARK = "_safenet_loop_safe_events"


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


def _buffer_class() -> Any:
    try:
        from viser.infra._async_message_buffer import AsyncMessageBuffer
    except ImportError as e:  # pragma: no cover - only a viser upgrade gets here
        raise RuntimeError(
            f"viser has no AsyncMessageBuffer ({e}): this viser version is not supported "
            "(the workbench pins viser<1.2)"
        ) from e
    return AsyncMessageBuffer


def _patch_buffer_class(cls: Any) -> None:
    """Every buffer viser makes from now on gets a :class:`LoopSafeEvent` (once per process)."""
    if getattr(cls, _MARK, False):
        return
    made = cls.__init__

    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        made(self, *args, **kwargs)
        self.message_event = LoopSafeEvent(self.event_loop)

    cls.__init__ = __init__
    setattr(cls, _MARK, True)


def install(server: Any) -> None:
    """Make every message buffer of ``server`` safe to wake from any thread (before tabs connect).

    Args:
        server: A ``viser.ViserServer``.

    Raises:
        RuntimeError: This viser version keeps its buffers or their event elsewhere.
    """
    cls = _buffer_class()
    buffer = getattr(getattr(server, "_websock_server", None), "_broadcast_buffer", None)
    if not isinstance(buffer, cls) or not isinstance(getattr(buffer, "message_event", None), asyncio.Event):
        raise RuntimeError(
            "viser's server has no broadcast buffer with a `message_event`: this viser version is "
            "not supported (the workbench pins viser<1.2)"
        )
    if not hasattr(asyncio.Event(), "_waiters"):  # pragma: no cover - a Python that changed Event
        raise RuntimeError("this Python's asyncio.Event keeps no `_waiters`: LoopSafeEvent cannot wake them")
    _patch_buffer_class(cls)
    if not isinstance(buffer.message_event, LoopSafeEvent):
        buffer.message_event = LoopSafeEvent(buffer.event_loop)
