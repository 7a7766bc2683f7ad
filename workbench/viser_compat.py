"""Every use of viser's private names, in one module, for the viser versions in :data:`SUPPORTED_VISER`.

The workbench needs three things viser does not offer, and reaches into viser for them here and
nowhere else: :mod:`workbench.ordering` (one ordered callback lane per tab),
:mod:`workbench.wakeups` (buffers woken safely from any thread) and :mod:`workbench.viser_guard`
(the access check and the upload limit) call the hooks below and touch no private name. Each
hook checks the internals it needs and raises :class:`ViserInternalsChanged` naming the one that
is missing, and ``tests/workbench/test_viser_compat.py`` has one contract test per hook, so a
viser upgrade is this file to re-check. :func:`check_viser_version` is the one version gate.

What viser would need so that this module could go, written as the upstream reports (against
viser 1.1.1, ``src/viser``):

1. **A thread-safe push.** ``AsyncMessageBuffer.push`` (``infra/_async_message_buffer.py``)
   calls ``self.message_event.set()`` on the caller's thread, and then again through
   ``event_loop.call_soon_threadsafe``. Every ``handle.value = ...`` or ``scene.add_*`` made from
   a ``def`` callback (which viser itself runs on its thread pool) pushes from a worker thread.
   ``asyncio.Event`` is not thread-safe: ``set()`` walks the event's waiter deque while the event
   loop, awaiting ``message_event.wait()`` in the client's send task, appends to it and removes
   from it. With 8 tabs connecting at once a tab's first build died with ``RuntimeError: deque
   mutated during iteration``; a plain ``asyncio.Event`` set from a thread while 30 coroutines
   wait on it raises it 2 to 7 times in 3 seconds. *Ask:* set the event only on the loop
   (``call_soon_threadsafe``), and keep a thread-safe flag (or counter) for the synchronous
   readers the first ``set()`` serves. Workaround here: every buffer of a patched server gets a
   :class:`~workbench.wakeups.LoopSafeEvent` when it is made (:func:`patch_buffer_events`).
2. **An executor argument.** ``ViserServer.__init__`` makes ``self._thread_executor =
   ThreadPoolExecutor(max_workers=32)`` and hands the same pool to ``server.gui``,
   ``server.scene`` and each ``ClientHandle``'s APIs; every ``def`` callback is submitted to it,
   so two messages one tab sends back to back (Undo, then Submit) can run in either order: a test
   saw an undone golden saved in 5 of 60 tries. *Ask:* ``ViserServer(..., thread_executor=...)``
   (any ``concurrent.futures.Executor``), or callbacks of one client run in arrival order.
   Workaround here: :func:`swap_callback_executor` replaces the private pool on the server, its
   GUI and its scene before any tab connects (clients copy it from the server when made).
3. **A handshake hook and an upload hook.** viser serves its page and its websocket on one port
   through ``websockets.asyncio.server.serve(..., process_request=viser_http_server)``, where
   ``viser_http_server`` is a closure inside ``WebsockServer._background_worker``; nothing lets
   an application refuse a request (a token, an ``Origin``) before viser answers it or upgrades
   it. Uploads: ``GuiApi._handle_file_transfer_start`` records every ``FileTransferStartUpload``
   in ``_current_file_upload_states`` whatever its declared ``size_bytes``, and the parts are
   kept until the last one arrives, so a page can make the server buffer any amount. *Ask:* a
   ``process_request``-style callback on ``ViserServer`` (path and headers in, allow or an HTTP
   status out), and a maximum upload size (or an ``on_upload_start`` hook that can refuse it).
   Workaround here: :func:`start_server_hooking_handshake` wraps ``serve`` while the server
   starts and recognises viser's closure by its ``__qualname__``; :class:`UploadTable` reads and
   drops entries of the private uploads table.

Private names used, all here: ``ViserServer._thread_executor``, ``GuiApi._thread_executor``,
``SceneApi._thread_executor``, ``ViserServer._websock_server``,
``WebsockServer._broadcast_buffer``, ``WebsockServer._server_thread``,
``viser.infra._async_message_buffer.AsyncMessageBuffer`` (its ``__init__``, ``event_loop``,
``message_event``), the closure ``WebsockServer._background_worker.<locals>.viser_http_server``,
``GuiApi._current_file_upload_states`` (its keys ``client_id``, ``filename``, ``total_bytes``,
``transferred_bytes``), ``ClientHandle._websock_connection``, ``register_handler`` and
``queue_message`` of both websocket interfaces, and ``viser._messages.FileTransferStartUpload``,
``FileTransferPart`` and ``FileTransferPartAck``; besides viser, the module global
``websockets.asyncio.server.serve`` and CPython's ``asyncio.Event._value``/``_waiters`` (those
two in :mod:`workbench.wakeups`, checked by :func:`check_event_internals`).
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import re
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor
from typing import Any

from safenet_core.errors import ConfigError, SafenetError

__all__ = [
    "START_TIMEOUT_S",
    "SUPPORTED_VISER",
    "ServerStartError",
    "UploadTable",
    "ViserInternalsChanged",
    "broadcast_buffer",
    "check_event_internals",
    "check_viser_version",
    "client_wire",
    "message_buffer_class",
    "patch_buffer_events",
    "server_wire",
    "start_server_hooking_handshake",
    "swap_callback_executor",
    "upload_messages",
]

SUPPORTED_VISER = (">=1.1.1", "<1.2")
"""The viser versions these hooks were written against (as in ``pyproject.toml``)."""
_LOW, _HIGH = (1, 1, 1), (1, 2)
_VISER_PROCESS_REQUEST = "WebsockServer._background_worker.<locals>.viser_http_server"


class ServerStartError(SafenetError, RuntimeError):
    """viser's server did not start listening: its thread stopped or did not answer in time."""


class ViserInternalsChanged(RuntimeError):
    """An internal of viser a hook needs is missing or changed; the message names it."""

    def __init__(self, internal: str, hook: str) -> None:
        super().__init__(
            f"viser's `{internal}` is missing or changed, which {hook} needs: this viser version is "
            f"not supported (the workbench supports viser{','.join(SUPPORTED_VISER)}; see "
            "workbench/viser_compat.py)"
        )
        self.internal = internal


def _version_tuple(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in re.findall(r"\d+", text.split("+")[0])[:3])


def check_viser_version(installed: str | None = None) -> None:
    """Refuse a viser outside :data:`SUPPORTED_VISER`, whose internals these hooks were not checked on.

    Args:
        installed: The version to check (default: the installed viser's).

    Raises:
        ConfigError: Another viser version is installed (the message names it and the range).
    """
    if installed is None:
        import viser

        installed = str(viser.__version__)
    if not _LOW <= _version_tuple(installed) < _HIGH:
        raise ConfigError(
            f"the workbench's viser hooks are written for viser{','.join(SUPPORTED_VISER)} (installed: "
            f"{installed}); install it with: pip install 'viser{','.join(SUPPORTED_VISER)}'"
        )


# -- 2. the callback executor ----------------------------------------------------------------------


def _executor_holders(server: Any) -> list[tuple[str, Any]]:
    holders = [("ViserServer", server), ("GuiApi", getattr(server, "gui", None))]
    holders.append(("SceneApi", getattr(server, "scene", None)))
    for name, h in holders:
        if not isinstance(getattr(h, "_thread_executor", None), Executor):
            raise ViserInternalsChanged(f"{name}._thread_executor", "the ordered callback lanes")
    return holders


def swap_callback_executor(server: Any, executor: Executor) -> Executor:
    """Make ``server`` (its GUI, its scene, and every tab made later) run ``def`` callbacks on
    ``executor``; returns the executor it used before (call before any tab connects).

    Args:
        server: A ``viser.ViserServer``.
        executor: Where callbacks run from now on.

    Raises:
        ViserInternalsChanged: viser keeps its callback pool elsewhere.
    """
    holders = _executor_holders(server)
    old: Executor = server._thread_executor
    for _, h in holders:
        h._thread_executor = executor
    return old


# -- 1. message buffers ----------------------------------------------------------------------------


def message_buffer_class() -> Any:
    """viser's ``AsyncMessageBuffer`` class.

    Raises:
        ViserInternalsChanged: The private module or class moved.
    """
    try:
        from viser.infra._async_message_buffer import AsyncMessageBuffer
    except ImportError:
        raise ViserInternalsChanged(
            "viser.infra._async_message_buffer.AsyncMessageBuffer", "the loop-safe wakeups"
        ) from None
    return AsyncMessageBuffer


def broadcast_buffer(server: Any) -> Any:
    """The server's broadcast buffer (every tab's persistent messages); it has ``event_loop`` and
    ``message_event``.

    Raises:
        ViserInternalsChanged: The server keeps it elsewhere, or it lacks those attributes.
    """
    hook = "the loop-safe wakeups"
    wire = getattr(server, "_websock_server", None)
    if wire is None:
        raise ViserInternalsChanged("ViserServer._websock_server", hook)
    buffer = getattr(wire, "_broadcast_buffer", None)
    if not isinstance(buffer, message_buffer_class()):
        raise ViserInternalsChanged("WebsockServer._broadcast_buffer", hook)
    if not isinstance(getattr(buffer, "message_event", None), asyncio.Event):
        raise ViserInternalsChanged("AsyncMessageBuffer.message_event", hook)
    if not isinstance(getattr(buffer, "event_loop", None), asyncio.AbstractEventLoop):
        raise ViserInternalsChanged("AsyncMessageBuffer.event_loop", hook)
    return buffer


def check_event_internals() -> None:
    """Refuse a Python whose ``asyncio.Event`` keeps its flag or waiters elsewhere.

    Raises:
        ViserInternalsChanged: ``asyncio.Event`` has no ``_value`` or ``_waiters``.
    """
    event = asyncio.Event()
    for name in ("_value", "_waiters"):
        if not hasattr(event, name):
            raise ViserInternalsChanged(f"asyncio.Event.{name}", "the loop-safe wakeups (a Python change)")


class _BufferPatch:
    """The one ``AsyncMessageBuffer.__init__`` wrapper, in place while any server is patched.

    A buffer made on the event loop of a patched server gets ``make_event(loop)`` as its
    ``message_event``; a buffer of any other server in the process is left as viser makes it.
    Each server is one entry (its loop); the class is restored when the last entry goes.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.loops: dict[asyncio.AbstractEventLoop, Callable[[asyncio.AbstractEventLoop], asyncio.Event]] = {}
        self.original: Any = None

    def add(
        self, loop: asyncio.AbstractEventLoop, make: Callable[[asyncio.AbstractEventLoop], asyncio.Event]
    ) -> None:
        with self.lock:
            self._prune()
            self.loops[loop] = make
            cls = message_buffer_class()
            if self.original is None:
                original = cls.__init__
                loops = self.loops

                def __init__(buffer: Any, *args: Any, **kwargs: Any) -> None:
                    original(buffer, *args, **kwargs)
                    make_event = loops.get(buffer.event_loop)
                    if make_event is not None:
                        buffer.message_event = make_event(buffer.event_loop)

                self.original = original
                cls.__init__ = __init__

    def remove(self, loop: asyncio.AbstractEventLoop) -> None:
        with self.lock:
            self.loops.pop(loop, None)
            self._prune()
            if not self.loops and self.original is not None:
                message_buffer_class().__init__ = self.original
                self.original = None

    def _prune(self) -> None:
        for loop in [lp for lp in self.loops if lp.is_closed()]:  # a server stopped without removing
            del self.loops[loop]


_BUFFERS = _BufferPatch()


def patch_buffer_events(
    server: Any, make_event: Callable[[asyncio.AbstractEventLoop], asyncio.Event]
) -> Callable[[], None]:
    """Give every message buffer of ``server`` an event from ``make_event``: its broadcast buffer
    now, each tab's buffer as viser makes it. Other servers in the process are not touched.

    Args:
        server: A started ``viser.ViserServer`` (before any tab connects).
        make_event: Makes the event for a buffer of the given event loop.

    Returns:
        A function that undoes it for this server (the class is restored with the last server).

    Raises:
        ViserInternalsChanged: viser keeps its buffers or their event elsewhere.
    """
    check_event_internals()
    buffer = broadcast_buffer(server)
    loop = buffer.event_loop
    _BUFFERS.add(loop, make_event)
    if type(buffer.message_event) is asyncio.Event:
        buffer.message_event = make_event(loop)
    return lambda: _BUFFERS.remove(loop)


# -- 3. the handshake and uploads ------------------------------------------------------------------

_serve_lock = threading.Lock()

START_TIMEOUT_S = 60.0
"""How long :func:`start_server_hooking_handshake` waits for viser's server to listen."""


class _RecordedServe:
    """``websockets.asyncio.server.serve(...)`` as viser enters it, keeping each failed bind."""

    def __init__(self, inner: Any, refused: list[OSError]) -> None:
        self._inner = inner
        self._refused = refused

    async def __aenter__(self) -> Any:
        try:
            return await self._inner.__aenter__()
        except OSError as e:
            self._refused.append(e)
            raise

    async def __aexit__(self, *exc: Any) -> Any:
        return await self._inner.__aexit__(*exc)


def start_server_hooking_handshake(
    host: str, port: int, wrap: Callable[[Callable[[Any, Any], Any]], Callable[[Any, Any], Any]]
) -> Any:
    """Start a ``viser.ViserServer`` whose ``process_request`` (HTTP and websocket handshakes)
    is ``wrap(viser's own)``.

    viser's constructor waits, without a timeout, for its server thread to say it listens; a
    thread that cannot bind (viser tries 1,000 ports, then gives up: every try fails alike when
    the process has no file descriptor left) or that dies never says so, and the constructor
    would wait forever. Here the wait ends as soon as that thread has stopped, or after
    :data:`START_TIMEOUT_S`, with :class:`ServerStartError` naming the last bind failure.

    Args:
        host: Interface to bind.
        port: TCP port (0: a free one; a busy one becomes the next free one, as in viser).
        wrap: Builds the handshake function from viser's (``(connection, request) -> response``).

    Raises:
        ConfigError: An unsupported viser version.
        ViserInternalsChanged: viser did not start through the hooked call.
        ServerStartError: The server did not start listening.
    """
    check_viser_version()
    import viser
    import websockets.asyncio.server as ws_server

    with _serve_lock:
        original = ws_server.serve
        wrapped = 0
        loop_threads: list[threading.Thread] = []
        refused: list[OSError] = []

        def serve(*args: Any, **kwargs: Any) -> Any:
            nonlocal wrapped
            inner = kwargs.get("process_request")
            if inner is not None and getattr(inner, "__qualname__", "") == _VISER_PROCESS_REQUEST:
                kwargs["process_request"] = wrap(inner)
                wrapped += 1
                loop_threads.append(threading.current_thread())
                return _RecordedServe(original(*args, **kwargs), refused)
            return original(*args, **kwargs)

        def make() -> Any:
            # viser prints a banner with the URL but without the token (a URL that answers 403):
            # the workbench prints its own.
            with contextlib.redirect_stdout(io.StringIO()):
                return viser.ViserServer(host=host, port=port, verbose=False)

        ws_server.serve = serve  # type: ignore[misc,assignment]
        try:
            server = _started(make, loop_threads, refused, f"{host or '0.0.0.0'} port {port}")
        finally:
            ws_server.serve = original  # type: ignore[misc]
    if not wrapped:
        server.stop()
        raise ViserInternalsChanged(
            f"websockets.asyncio.server.serve(process_request={_VISER_PROCESS_REQUEST})", "the access check"
        )
    return server


def _started(
    make: Callable[[], Any], loop_threads: list[threading.Thread], refused: list[OSError], where: str
) -> Any:
    """``make()`` run on a helper thread, waited for until viser's loop thread has stopped or
    :data:`START_TIMEOUT_S` has passed (then :class:`ServerStartError`)."""
    done = threading.Event()
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["server"] = make()
        except BaseException as e:  # handed to the caller below
            box["error"] = e
        finally:
            done.set()

    threading.Thread(target=run, name="viser-start", daemon=True).start()
    deadline = time.monotonic() + START_TIMEOUT_S
    while not done.wait(0.05):
        stopped = bool(loop_threads) and not loop_threads[0].is_alive()
        if stopped or time.monotonic() > deadline:
            late = f"it did not listen within {START_TIMEOUT_S:g} s"
            what = "its server thread stopped" if stopped else late
            last = f"; {len(refused)} binds failed, the last with: {refused[-1]}" if refused else ""
            unseen = "" if loop_threads else "; its thread never reached its bind"
            raise ServerStartError(f"the workbench's server could not start on {where}: {what}{last}{unseen}")
    if "error" in box:
        raise box["error"]
    return box["server"]


def server_wire(server: Any) -> Any:
    """The server's websocket interface (``register_handler``, ``queue_message``) for its GUI.

    Raises:
        ViserInternalsChanged: It is kept elsewhere.
    """
    return _wire(getattr(server, "_websock_server", None), "ViserServer._websock_server")


def client_wire(client: Any) -> Any:
    """One tab's websocket connection (``register_handler``, ``queue_message``) for its GUI.

    Raises:
        ViserInternalsChanged: It is kept elsewhere.
    """
    return _wire(getattr(client, "_websock_connection", None), "ClientHandle._websock_connection")


def server_loop_thread(server: Any) -> threading.Thread:
    """The thread that runs the server's event loop (what it prints when it stops comes from there).

    Raises:
        ViserInternalsChanged: The server keeps its loop's thread elsewhere.
    """
    thread = getattr(getattr(server, "_websock_server", None), "_server_thread", None)
    if not isinstance(thread, threading.Thread):
        raise ViserInternalsChanged("WebsockServer._server_thread", "the private server's silence")
    return thread


def _wire(wire: Any, name: str) -> Any:
    if wire is None:
        raise ViserInternalsChanged(name, "the upload limit")
    for method in ("register_handler", "queue_message"):
        if not callable(getattr(wire, method, None)):
            raise ViserInternalsChanged(f"{name}.{method}", "the upload limit")
    return wire


def upload_messages() -> tuple[Any, Any, Any]:
    """viser's ``FileTransferStartUpload``, ``FileTransferPart`` and ``FileTransferPartAck``.

    Raises:
        ViserInternalsChanged: One of them is gone.
    """
    from viser import _messages

    names = ("FileTransferStartUpload", "FileTransferPart", "FileTransferPartAck")
    for name in names:
        if not isinstance(getattr(_messages, name, None), type):
            raise ViserInternalsChanged(f"viser._messages.{name}", "the upload limit")
    start, part, ack = (getattr(_messages, n) for n in names)
    return start, part, ack


class UploadTable:
    """One ``GuiApi``'s table of uploads in progress, read and dropped by transfer id.

    Args:
        gui: A ``viser`` ``GuiApi`` (``server.gui`` or a tab's ``client.gui``).

    Raises:
        ViserInternalsChanged: The GUI keeps its uploads elsewhere.
    """

    KEYS = ("client_id", "filename", "total_bytes", "transferred_bytes")

    def __init__(self, gui: Any) -> None:
        table = getattr(gui, "_current_file_upload_states", None)
        if not isinstance(table, dict):
            raise ViserInternalsChanged("GuiApi._current_file_upload_states", "the upload limit")
        self._table: dict[str, dict[str, Any]] = table

    def __contains__(self, transfer: str) -> bool:
        return transfer in self._table

    def get(self, transfer: str) -> dict[str, Any] | None:
        """The state of one upload (``client_id``, ``filename``, ``total_bytes``,
        ``transferred_bytes``), or ``None``."""
        state = self._table.get(transfer)
        if state is not None:
            missing = [k for k in self.KEYS if k not in state]
            if missing:
                raise ViserInternalsChanged(
                    f"GuiApi._current_file_upload_states[...][{missing[0]!r}]", "the upload limit"
                )
        return state

    def pop(self, transfer: str) -> dict[str, Any] | None:
        """Drop an upload (viser then ignores its later parts); its state, or ``None``."""
        state = self.get(transfer)
        self._table.pop(transfer, None)
        return state

    def items(self) -> Iterator[tuple[str, dict[str, Any]]]:
        """Every upload in progress (a copy: the loop may add one meanwhile)."""
        for transfer in list(self._table):
            state = self.get(transfer)
            if state is not None:
                yield transfer, state
