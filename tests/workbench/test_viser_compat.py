"""workbench.viser_compat: one contract test per hook on the installed viser, and the rule that no
other workbench module names one of viser's internals (so a viser upgrade is one file to re-check)."""

from __future__ import annotations

import asyncio
import re
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

import viser

from safenet_core.errors import ConfigError
from workbench import viser_compat as vc

pytestmark = pytest.mark.gui

WORKBENCH = Path(__file__).resolve().parents[2] / "workbench"
# viser's private names (an attribute or module that starts with "_" reached on viser's objects).
_PRIVATE = re.compile(
    r"_websock_server|_websock_connection|_thread_executor|_broadcast_buffer|_server_thread"
    r"|_current_file_upload_states|_client_state_from_id|viser\.infra|viser\._messages|from viser import _"
)


@pytest.fixture(scope="module")
def server() -> Any:
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


def test_no_other_workbench_module_names_a_viser_internal() -> None:
    offenders = [
        f"{path.relative_to(WORKBENCH.parent)}:{n}: {line.strip()}"
        for path in sorted(WORKBENCH.rglob("*.py"))
        if path.name != "viser_compat.py"
        for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
        if _PRIVATE.search(line)
    ]
    assert not offenders, "viser internals outside workbench/viser_compat.py:\n" + "\n".join(offenders)


def test_the_version_gate_names_the_supported_range() -> None:
    vc.check_viser_version()  # the installed viser is supported
    vc.check_viser_version("1.1.1")
    for bad in ("1.2.0", "1.0.9", "2.0"):
        with pytest.raises(
            ConfigError, match=rf"installed: {re.escape(bad)}.*pip install 'viser>=1\.1\.1,<1\.2'"
        ):
            vc.check_viser_version(bad)


def test_the_callback_executor_is_swapped_on_the_server_its_gui_and_its_scene(server: Any) -> None:
    mine = ThreadPoolExecutor(max_workers=1)
    try:
        old = vc.swap_callback_executor(server, mine)
        assert old is not mine
        assert vc.swap_callback_executor(server, old) is mine  # all three held it
    finally:
        mine.shutdown()
    fake = SimpleNamespace(_thread_executor=mine, gui=SimpleNamespace(), scene=None)
    with pytest.raises(vc.ViserInternalsChanged, match=r"`GuiApi\._thread_executor`.*ordered callback lanes"):
        vc.swap_callback_executor(fake, mine)


def test_the_broadcast_buffer_has_the_loop_and_event_the_wakeups_need(server: Any) -> None:
    buffer = vc.broadcast_buffer(server)
    assert isinstance(buffer, vc.message_buffer_class())
    assert isinstance(buffer.event_loop, asyncio.AbstractEventLoop)
    assert isinstance(buffer.message_event, asyncio.Event)
    vc.check_event_internals()
    with pytest.raises(vc.ViserInternalsChanged, match=r"`WebsockServer\._broadcast_buffer`") as e:
        vc.broadcast_buffer(SimpleNamespace(_websock_server=SimpleNamespace()))
    assert e.value.internal == "WebsockServer._broadcast_buffer"


def test_patched_buffer_events_reach_only_that_servers_loop_and_are_undone(server: Any) -> None:
    class Marked(asyncio.Event):
        pass

    cls = vc.message_buffer_class()
    loop = vc.broadcast_buffer(server).event_loop

    def made_on_loop() -> Any:
        made: list[Any] = []
        loop.call_soon_threadsafe(lambda: made.append(cls(loop, persistent_messages=False)))
        done = threading.Event()
        loop.call_soon_threadsafe(done.set)
        assert done.wait(10) and made
        return made[0]

    undo = vc.patch_buffer_events(server, lambda lp: Marked())
    try:
        assert isinstance(vc.broadcast_buffer(server).message_event, Marked)
        assert isinstance(made_on_loop().message_event, Marked)
        other = asyncio.new_event_loop()
        try:
            assert type(cls(other, persistent_messages=False).message_event) is asyncio.Event
        finally:
            other.close()
    finally:
        undo()
    # Undone for this server: its next buffer is viser's own again (other servers a test run
    # still holds may keep the class wrapped; the wrapper then passes this loop by).
    assert type(made_on_loop().message_event) is asyncio.Event
    if not vc._BUFFERS.loops:
        assert cls.__init__.__qualname__ == "AsyncMessageBuffer.__init__" and vc._BUFFERS.original is None


def test_the_handshake_hook_wraps_visers_own_request_function() -> None:
    wrapped: list[Any] = []

    def wrap(inner: Any) -> Any:
        wrapped.append(inner)
        return inner

    srv = vc.start_server_hooking_handshake("127.0.0.1", 0, wrap)
    try:
        assert len(wrapped) == 1 and callable(wrapped[0])
        assert isinstance(srv, viser.ViserServer)
    finally:
        srv.stop()


class _RefusedBind:
    """``websockets.asyncio.server.serve(...)`` whose bind fails as a process out of descriptors
    makes every bind fail, or that waits for ``release`` first."""

    def __init__(self, release: threading.Event | None = None) -> None:
        self.release = release

    async def __aenter__(self) -> Any:
        while self.release is not None and not self.release.is_set():
            await asyncio.sleep(0.02)
        raise OSError(24, "Too many open files")

    async def __aexit__(self, *exc: Any) -> None:
        return None


def _start_in_background(host: str = "127.0.0.1") -> tuple[threading.Thread, dict[str, Any]]:
    """Start a hooked server on a thread, so that a start that never returns fails the test."""
    out: dict[str, Any] = {}

    def run() -> None:
        try:
            out["server"] = vc.start_server_hooking_handshake(host, 0, lambda inner: inner)
        except Exception as e:
            out["error"] = e

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out


def test_a_server_that_cannot_bind_is_an_error_that_says_why_not_a_wait_forever(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """CI hung in viser's constructor: its thread tried 1,000 ports, each refused, and stopped
    without saying it listens, and the constructor waited for that signal forever."""
    import websockets.asyncio.server as ws_server

    monkeypatch.setattr(ws_server, "serve", lambda *a, **k: _RefusedBind())
    thread, out = _start_in_background()
    thread.join(30)
    assert not thread.is_alive(), "the start still waits 30 s after viser's thread gave up"
    error = out.get("error")
    assert isinstance(error, vc.ServerStartError), out
    assert str(error) == (
        "the workbench's server could not start on 127.0.0.1 port 0: its server thread stopped; "
        "1000 binds failed, the last with: [Errno 24] Too many open files"
    )


def test_a_server_that_never_listens_is_an_error_after_the_start_timeout(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import websockets.asyncio.server as ws_server

    release = threading.Event()
    binds: list[_RefusedBind] = []

    def serve(*args: Any, **kwargs: Any) -> _RefusedBind:
        binds.append(_RefusedBind(release))
        return binds[-1]

    monkeypatch.setattr(ws_server, "serve", serve)
    monkeypatch.setattr(vc, "START_TIMEOUT_S", 0.5)
    try:
        thread, out = _start_in_background()
        thread.join(30)
        assert not thread.is_alive(), "the start still waits 30 s, past its 0.5 s timeout"
        assert isinstance(out.get("error"), vc.ServerStartError), out
        assert str(out["error"]) == (
            "the workbench's server could not start on 127.0.0.1 port 0: it did not listen within 0.5 s"
        )
    finally:
        release.set()  # viser's thread then tries its other 999 ports and stops
        deadline = time.monotonic() + 30
        while len(binds) < 1000 and time.monotonic() < deadline:
            time.sleep(0.02)


def test_the_wires_loop_thread_and_upload_internals_are_where_the_hooks_look(server: Any) -> None:
    wire = vc.server_wire(server)
    assert callable(wire.register_handler) and callable(wire.queue_message)
    thread = vc.server_loop_thread(server)
    assert isinstance(thread, threading.Thread) and thread.is_alive()
    start, part, ack = vc.upload_messages()
    assert all(isinstance(m, type) for m in (start, part, ack))
    table = vc.UploadTable(server.gui)
    assert "no-such-transfer" not in table and list(table.items()) == []
    with pytest.raises(vc.ViserInternalsChanged, match=r"`ClientHandle\._websock_connection`.*upload limit"):
        vc.client_wire(SimpleNamespace())
    with pytest.raises(vc.ViserInternalsChanged, match=r"`WebsockServer\._server_thread`"):
        vc.server_loop_thread(SimpleNamespace(_websock_server=SimpleNamespace()))
    with pytest.raises(vc.ViserInternalsChanged, match=r"`GuiApi\._current_file_upload_states`"):
        vc.UploadTable(SimpleNamespace())
    partial = SimpleNamespace(_current_file_upload_states={"t": {"client_id": 1, "filename": "f"}})
    with pytest.raises(vc.ViserInternalsChanged, match=r"'total_bytes'"):
        vc.UploadTable(partial).get("t")


def test_each_remaining_hook_names_the_internal_it_misses(monkeypatch: pytest.MonkeyPatch) -> None:
    """The hooks without a server-shaped fake above: a viser whose request function, buffer
    module or upload messages moved, and a Python whose ``asyncio.Event`` keeps its state elsewhere."""
    import sys

    from viser import _messages

    monkeypatch.setattr(vc, "_VISER_PROCESS_REQUEST", "no.such.function")
    with pytest.raises(vc.ViserInternalsChanged, match=r"process_request=no\.such\.function.*access check"):
        vc.start_server_hooking_handshake("127.0.0.1", 0, lambda inner: inner)
    monkeypatch.undo()

    monkeypatch.setitem(sys.modules, "viser.infra._async_message_buffer", None)  # import fails
    with pytest.raises(
        vc.ViserInternalsChanged, match=r"`viser\.infra\._async_message_buffer\.AsyncMessageBuffer`"
    ):
        vc.message_buffer_class()
    monkeypatch.undo()

    monkeypatch.delattr(_messages, "FileTransferPartAck")
    with pytest.raises(
        vc.ViserInternalsChanged, match=r"`viser\._messages\.FileTransferPartAck`.*upload limit"
    ):
        vc.upload_messages()
    monkeypatch.undo()

    class Bare:
        _value = False

    monkeypatch.setattr(asyncio, "Event", Bare)
    with pytest.raises(vc.ViserInternalsChanged, match=r"`asyncio\.Event\._waiters`.*a Python change"):
        vc.check_event_internals()
