"""One tab's actions run strictly in the order the browser sent them.

viser hands every plain (``def``) callback to one shared thread pool, so two clicks sent back to
back from one tab (Suggest, Undo, Submit) can run in any order: a test saw the golden the user
had just undone saved in 5 of 60 tries. :class:`LaneExecutor` replaces that pool with lanes: each
lane is one worker thread, and a callback goes to the lane of the tab that triggered it. Within
a tab the order is the order of arrival; different tabs run side by side (16 lanes: the first 16
tabs get a lane each, later ones share), so one slow action never stalls every tab.

viser (pinned ``<1.2``) keeps the pool in a private attribute of the server and of its GUI and
scene APIs, set before any tab connects; :func:`install` swaps it there through
:func:`workbench.viser_compat.swap_callback_executor`, which refuses (raises
:class:`~workbench.viser_compat.ViserInternalsChanged`, naming the attribute) when it is
missing, so a viser upgrade fails loudly in the tests instead of silently losing the ordering.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from typing import Any, ParamSpec, TypeVar

from workbench.viser_compat import swap_callback_executor

__all__ = ["LaneExecutor", "install"]

P = ParamSpec("P")
T = TypeVar("T")


def _client_id(args: tuple[Any, ...]) -> int | None:
    """The tab a callback belongs to: events carry ``client_id``, connect callbacks the client."""
    if not args:
        return None
    first = args[0]
    cid = getattr(first, "client_id", None)
    if isinstance(cid, int):
        return cid
    client = getattr(first, "client", None)
    cid = getattr(client, "client_id", None)
    return cid if isinstance(cid, int) else None


class LaneExecutor(Executor):
    """An executor that runs each tab's callbacks one at a time, in submission order.

    Args:
        lanes: How many single-thread lanes tabs are spread over.
        shared_workers: Threads for callbacks that belong to no tab.
    """

    def __init__(self, lanes: int = 16, shared_workers: int = 8) -> None:
        self._lanes = [
            ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"tab-lane-{i}") for i in range(lanes)
        ]
        self._shared = ThreadPoolExecutor(max_workers=shared_workers, thread_name_prefix="viser-shared")
        self._lock = threading.Lock()

    def lane_of(self, client_id: int | None) -> Executor:
        """The executor a tab's callbacks run on."""
        if client_id is None:
            return self._shared
        return self._lanes[client_id % len(self._lanes)]

    def submit(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> Future[T]:
        """Queue ``fn(*args, **kwargs)`` on the lane of the tab its first argument names."""
        with self._lock:  # submission order is the order viser's event loop saw the messages
            return self.lane_of(_client_id(args)).submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Stop every lane."""
        for ex in [*self._lanes, self._shared]:
            ex.shutdown(wait=wait, cancel_futures=cancel_futures)


def install(server: Any, executor: LaneExecutor | None = None) -> LaneExecutor:
    """Make a viser server run each tab's callbacks in order (call before any tab connects).

    Args:
        server: A ``viser.ViserServer``.
        executor: The executor to use (default: a new :class:`LaneExecutor`).

    Raises:
        ViserInternalsChanged: This viser version keeps its callback pool elsewhere (a
            ``RuntimeError``; the message names the missing attribute).
    """
    ex = executor or LaneExecutor()
    swap_callback_executor(server, ex).shutdown(wait=False)
    return ex
