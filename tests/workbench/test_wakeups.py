"""viser's message buffers may be woken from any thread (workbench.wakeups).

The defect: a tab's first refresh raised ``RuntimeError: deque mutated during iteration`` out of
viser's ``AsyncMessageBuffer.push`` (``asyncio.Event.set`` from a worker thread while the loop
changed the event's waiters), and the tab was never built. The stress harness below sets an event
from a thread while 30 coroutines wait on it; with viser's own ``asyncio.Event`` it raised 2 to 7
times in 3 s here (four runs), with the buffers' events after :func:`install` it must never raise.
"""

from __future__ import annotations

import asyncio
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser.infra._async_message_buffer import AsyncMessageBuffer
from viser_wsclient import FakeViserClient

from workbench.server import Workbench, WorkbenchConfig, start
from workbench.wakeups import LoopSafeEvent, install

pytestmark = pytest.mark.gui


@pytest.fixture
def wb(tmp_path: Path) -> Iterator[Workbench]:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="t"))
    yield bench
    bench.stop()


@pytest.fixture
def loop() -> Iterator[asyncio.AbstractEventLoop]:
    """An event loop running on its own thread, as viser's is."""
    ev_loop = asyncio.new_event_loop()
    thread = threading.Thread(target=ev_loop.run_forever, daemon=True)
    thread.start()
    yield ev_loop
    ev_loop.call_soon_threadsafe(ev_loop.stop)
    thread.join(10)
    ev_loop.close()


def _stress(loop: asyncio.AbstractEventLoop, event: asyncio.Event, seconds: float) -> tuple[int, int, int]:
    """Set ``event`` from this thread for ``seconds`` while 30 coroutines wait on and clear it.

    Returns:
        (RuntimeErrors raised by ``set``, sets made, wake-ups the waiters saw).
    """
    stop = threading.Event()
    woken = [0]

    async def waiter() -> None:
        while not stop.is_set():
            try:
                await asyncio.wait_for(event.wait(), 0.01)
                woken[0] += 1
            except TimeoutError:
                pass
            event.clear()

    async def waiters() -> None:
        await asyncio.gather(*(waiter() for _ in range(30)))

    done = asyncio.run_coroutine_threadsafe(waiters(), loop)
    errors = sets = 0
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as possible: the race needs a switch mid-set
    try:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                event.set()
            except RuntimeError:
                errors += 1
            sets += 1
    finally:
        sys.setswitchinterval(old)
        stop.set()
        done.result(30)
    return errors, sets, woken[0]


def test_every_buffer_viser_makes_after_install_gets_a_loop_safe_event(wb: Workbench) -> None:
    """The server's broadcast buffer (made before install) and every later buffer, tabs' included."""
    server = wb.app.server
    assert isinstance(server._websock_server._broadcast_buffer.message_event, LoopSafeEvent)
    with FakeViserClient(wb.url):
        wb.app.wait_for_clients(1)
        states = server._websock_server._client_state_from_id.values()
        assert states and all(isinstance(s.message_buffer.message_event, LoopSafeEvent) for s in states)
    install(server)  # twice is harmless: the class is patched once, the buffer's event kept
    assert isinstance(server._websock_server._broadcast_buffer.message_event, LoopSafeEvent)


def test_a_buffer_event_set_from_another_thread_never_raises_and_still_wakes(
    wb: Workbench, loop: asyncio.AbstractEventLoop
) -> None:
    # Only the workbench's own server is patched: a buffer on another event loop (another
    # viser server in the process) keeps viser's event.
    other = AsyncMessageBuffer(loop, persistent_messages=False)
    assert type(other.message_event) is asyncio.Event
    # A buffer made on the workbench server's loop gets the loop-safe event.
    ours_loop = wb.app.server._websock_server._broadcast_buffer.event_loop
    made: list[AsyncMessageBuffer] = []
    ours_loop.call_soon_threadsafe(
        lambda: made.append(AsyncMessageBuffer(ours_loop, persistent_messages=False))
    )
    deadline = time.monotonic() + 10
    while not made and time.monotonic() < deadline:
        time.sleep(0.01)
    assert made and isinstance(made[0].message_event, LoopSafeEvent)
    errors, sets, woken = _stress(loop, LoopSafeEvent(loop), 2.0)
    assert sets > 0 and errors == 0, f"{errors} of {sets} sets raised"
    assert woken > 0


def test_a_waiter_parked_before_a_foreign_set_is_woken(loop: asyncio.AbstractEventLoop) -> None:
    """The flag alone would leave it parked: the loop must be told to wake it."""
    event = LoopSafeEvent(loop)
    parked = threading.Event()

    async def wait() -> bool:
        parked.set()
        return await event.wait()

    result = asyncio.run_coroutine_threadsafe(wait(), loop)
    assert parked.wait(10)
    time.sleep(0.05)  # let it reach the waiters
    assert not result.done()
    event.set()
    assert result.result(10) is True


def test_set_on_the_loop_thread_is_the_plain_set(loop: asyncio.AbstractEventLoop) -> None:
    event = LoopSafeEvent(loop)

    async def set_then_wait() -> bool:
        event.set()
        return await asyncio.wait_for(event.wait(), 1)

    assert asyncio.run_coroutine_threadsafe(set_then_wait(), loop).result(10) is True
    assert event.is_set()


def test_a_set_after_the_loop_closed_is_quiet() -> None:
    dead = asyncio.new_event_loop()
    dead.close()
    event = LoopSafeEvent(dead)
    event.set()
    assert event.is_set()


def test_install_refuses_a_server_it_does_not_know() -> None:
    with pytest.raises(RuntimeError, match=r"`ViserServer._websock_server` is missing.*viser>=1\.1\.1,<1\.2"):
        install(object())
