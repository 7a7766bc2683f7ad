"""Python's cycle collector held off while a session loads or an export builds its rows.

Loading a log makes a dozen long-lived objects per record, and the collector's full passes scan
every object the process holds, again and again as the count grows: with it running, a cached
open of 50,000 records took 3.1 s here (median of 3), without it 2.2 s. The rows of an export are short-lived,
with a few hundred objects in cycles per 64 environments, so the collector is held off while a
chunk is made and runs as usual between chunks. Reference counting frees everything else as
usual meanwhile.
"""

from __future__ import annotations

import contextlib
import gc
import threading
from collections.abc import Iterator

__all__ = ["paused_gc"]

_lock = threading.Lock()
_pauses = 0
_was_enabled = False


@contextlib.contextmanager
def paused_gc() -> Iterator[None]:
    """Hold off the cycle collector for the block (nested and concurrent blocks are counted: it
    runs again when the last one ends, and only if it ran before the first began)."""
    global _pauses, _was_enabled
    with _lock:
        if _pauses == 0:
            _was_enabled = gc.isenabled()
            gc.disable()
        _pauses += 1
    try:
        yield
    finally:
        with _lock:
            _pauses -= 1
            if _pauses == 0 and _was_enabled:
                gc.enable()
