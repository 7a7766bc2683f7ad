"""The access check and the upload limit, put in front of viser (1.1 only).

viser 1.1 offers no hook for the websocket handshake and none for upload sizes, so:

- :func:`start_guarded_server` starts a ``viser.ViserServer`` whose HTTP and websocket
  handshakes pass an :class:`~workbench.security.AccessPolicy` first. viser serves its page and
  its websocket on one port through the ``websockets`` library, handing ``serve()`` a
  ``process_request`` function; while the server starts, that call is wrapped (under a lock, and
  only for viser's own call) so that the policy runs before viser's function. The wrapper is
  removed as soon as the server listens, and the guard is there before the first connection can
  be accepted.
- :func:`limit_uploads` refuses an upload whose declared size is over the limit as soon as its
  first message arrives, instead of after viser has buffered every part. viser's page still
  sends the parts (it does not wait for the server), and the server drops each one as it
  arrives; a client that sends more than it declared, or splits a file into parts of a few
  bytes, is cut off too.
- :func:`private_server` runs a short-lived in-process server (the one that records a replay
  as a standalone HTML file) without writing into the workbench's log: viser prints its banner
  and "Server stopped" with ``rich.print`` whatever ``verbose`` says, so ``rich.print`` is
  wrapped once to drop what the private server's threads print (its creator's, while it runs,
  and its own event loop's); every other print goes through.

Every viser internal they touch is reached through :mod:`workbench.viser_compat`
(the only module that names one), which also holds the version gate
(:func:`~workbench.viser_compat.check_viser_version`, named here too); the tests in
``tests/workbench/test_security.py`` prove each hook works on the installed viser.
"""

from __future__ import annotations

import contextlib
import http
import threading
from collections.abc import Callable, Iterator
from typing import Any

from workbench.security import AccessPolicy
from workbench.viser_compat import (
    SUPPORTED_VISER,
    UploadTable,
    check_viser_version,
    client_wire,
    server_loop_thread,
    server_wire,
    start_server_hooking_handshake,
    upload_messages,
)

__all__ = [
    "SUPPORTED_VISER",
    "check_viser_version",
    "limit_uploads",
    "private_server",
    "start_guarded_server",
]

_MIN_PART_BYTES = 4096  # viser's page sends 512 KiB parts; far more parts is a hostile client


_silenced: set[int] = set()  # idents of the threads whose rich.print is dropped
_silence_lock = threading.Lock()
_rich_original: list[Any] = []  # (rich.print as it was, the wrap) while a private server runs
_private_servers = 0  # private servers running now: the wrap is undone when the last one stops


def _silence_rich() -> None:
    """Wrap ``rich.print`` so the threads in :data:`_silenced` print nothing, while a private
    server runs (the caller holds :data:`_silence_lock`; :func:`_unsilence_rich` undoes it)."""
    import rich

    global _private_servers
    _private_servers += 1
    if _rich_original:
        return
    original = rich.print

    def print_unless_silenced(*args: Any, **kwargs: Any) -> None:
        if threading.get_ident() not in _silenced:
            original(*args, **kwargs)

    _rich_original.append((original, print_unless_silenced))
    rich.print = print_unless_silenced


def _unsilence_rich() -> None:
    """One private server stopped; the last one puts ``rich.print`` back (the caller holds the lock)."""
    import rich

    global _private_servers
    _private_servers -= 1
    if _private_servers == 0 and _rich_original:
        original, wrap = _rich_original.pop()
        if rich.print is wrap:  # else someone wrapped it since: theirs stays
            rich.print = original


@contextlib.contextmanager
def private_server() -> Iterator[Any]:
    """A private ``viser.ViserServer`` on 127.0.0.1 (an ephemeral port) that prints nothing.

    It is stopped when the block ends. What it prints (its banner, "Server stopped") is dropped;
    the workbench's own server and everything else print as before.

    Yields:
        The running server.
    """
    import viser

    me = threading.get_ident()
    with _silence_lock:
        _silence_rich()
        nested = me in _silenced
        _silenced.add(me)
    loop: int | None = None
    try:
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        loop = server_loop_thread(server).ident
        if loop is not None:
            with _silence_lock:
                _silenced.add(loop)
        try:
            yield server
        finally:
            server.stop()  # joins its event loop's thread, which prints "Server stopped" last
    finally:
        with _silence_lock:
            if not nested:
                _silenced.discard(me)
            if loop is not None:
                _silenced.discard(loop)
            _unsilence_rich()


def _first(headers: Any, name: str) -> str | None:
    values = headers.get_all(name)
    if len(values) > 1 and name != "Cookie":
        raise ValueError(f"several {name} headers")
    return "; ".join(values) if values else None


def _guard(inner: Callable[[Any, Any], Any], policy: AccessPolicy) -> Callable[[Any, Any], Any]:
    def process_request(connection: Any, request: Any) -> Any:
        port = int(connection.local_address[1])
        try:
            headers = {
                name: value
                for name in ("Origin", "Upgrade", "Cookie", "Authorization")
                if (value := _first(request.headers, name)) is not None
            }
        except ValueError as e:
            return connection.respond(http.HTTPStatus.BAD_REQUEST, f"{e}\n")
        refusal = policy.check(request.path, headers, port)
        if refusal is not None:
            return connection.respond(http.HTTPStatus.FORBIDDEN, refusal.reason + "\n")
        response = inner(connection, request)
        cookie = policy.set_cookie(request.path, headers, port)
        if response is not None and cookie is not None:
            response.headers["Set-Cookie"] = cookie
        return response

    return process_request


def start_guarded_server(host: str, port: int, policy: AccessPolicy) -> Any:
    """A started ``viser.ViserServer`` whose every request passes ``policy`` first.

    Args:
        host: Interface to bind.
        port: TCP port (0: a free one; a busy one becomes the next free one, as in viser).
        policy: Who may connect.

    Raises:
        ConfigError: An unsupported viser version.
        ViserInternalsChanged: viser did not start through the hooked call (a changed viser; a
            ``RuntimeError``).
    """
    return start_server_hooking_handshake(host, port, lambda inner: _guard(inner, policy))


def limit_uploads(server: Any, max_bytes: int, refuse: Callable[[int, str], None]) -> None:
    """Refuse uploads over ``max_bytes`` before their parts are buffered.

    A refused transfer is dropped from viser's table of uploads in progress, so every later part
    of it is ignored on arrival; the page is told it is finished (its button works again) and
    ``refuse`` says why. This covers the server's GUI and every tab's own GUI (``client.gui``).

    Args:
        server: The ``viser.ViserServer``.
        max_bytes: The largest upload kept.
        refuse: Called as ``refuse(client_id, message)`` for each refused upload.
    """
    check_viser_version()
    _limit(server.gui, server_wire(server), max_bytes, refuse)

    async def hook_tab(client: Any) -> None:  # async: runs on viser's loop, before any tab message
        _limit(client.gui, client_wire(client), max_bytes, refuse)

    server.on_client_connect(hook_tab)


def _limit(gui: Any, wire: Any, max_bytes: int, refuse: Callable[[int, str], None]) -> None:
    """Hook one viser ``GuiApi`` (its uploads table) through the interface its messages come by."""
    start_message, part_message, ack_message = upload_messages()
    uploads = UploadTable(gui)

    def drop(client_id: int, message: Any, why: str) -> None:
        state = uploads.pop(message.transfer_uuid)
        if state is None:
            return
        total = max(int(state["total_bytes"]), 0)
        wire.queue_message(
            ack_message(
                source_component_uuid=message.source_component_uuid,
                transfer_uuid=message.transfer_uuid,
                transferred_bytes=total,
                total_bytes=total,
            )
        )
        refuse(client_id, why)

    def on_start(client_id: int, message: Any) -> None:
        if message.transfer_uuid not in uploads:
            return  # viser ignored it (not an upload button of this GUI)
        size = int(message.size_bytes)
        others = sum(
            int(s["total_bytes"])
            for t, s in list(uploads.items())
            if s["client_id"] == client_id and t != message.transfer_uuid
        )
        name = str(message.filename)
        if int(message.part_count) > size // _MIN_PART_BYTES + 1:
            drop(client_id, message, f"{name}: split into too many parts")
        elif size < 0 or size > max_bytes:
            drop(
                client_id,
                message,
                f"{name} is {size / 2**20:.1f} MiB; the upload limit is {max_bytes // 2**20} MiB",
            )
        elif others + size > max_bytes:
            drop(client_id, message, f"{name}: wait until the upload in progress has finished")

    def on_part(client_id: int, message: Any) -> None:
        state = uploads.get(message.transfer_uuid)
        if state is not None and state["transferred_bytes"] > min(int(state["total_bytes"]), max_bytes):
            drop(client_id, message, f"{state['filename']}: more data arrived than the file's declared size")

    wire.register_handler(start_message, on_start)
    wire.register_handler(part_message, on_part)
