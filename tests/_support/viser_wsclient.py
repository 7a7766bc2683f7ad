"""A minimal websocket client that speaks viser's protocol, for tests without a browser.

It connects with viser's subprotocol, reports a camera (viser counts a client as connected after
its first camera message) and reads whatever the server sends on a background thread. It keeps
what a tab would show of the GUI: every component (its props and value, updated as the server
changes them) and every notification, and it can press buttons and set inputs the way viser's
page does (a ``GuiUpdateMessage`` with the new value), so a test can drive a server in another
process through the UI path.

Wire format read here (viser 1.1, ``infra/_infra.py``): 8 bytes decompressed size, 8 bytes
compressed size, a zstd-compressed msgpack ``{"messages": [...]}``, then raw binary buffers
(numpy arrays; their placeholders are left as they are, the GUI never uses them).
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from typing import Any

__all__ = ["FakeViserClient"]


class FakeViserClient:
    """Connect to a viser server as a browser tab would.

    Args:
        url: ``http://host:port`` of the server; a ``?token=…`` in it goes to the websocket.
        origin: The ``Origin`` header to send, as a browser page would (default: none).
        headers: More handshake headers (e.g. ``Cookie``).

    Attributes:
        received: How many websocket frames arrived.
        gui: Every GUI component by uuid: its props, ``value`` and message ``type``.
        notifications: ``(title, body)`` of every notification shown, in order.
        downloads: Every file the server sent to download, by name, once all its parts arrived.

    Raises:
        ConnectionError: The server refused the connection or did not answer in 10 s.
    """

    def __init__(self, url: str, *, origin: str | None = None, headers: dict[str, str] | None = None) -> None:
        self.url = url.replace("http://", "ws://")
        self.origin = origin
        self.headers = dict(headers or {})
        self.received = 0
        self.gui: dict[str, dict[str, Any]] = {}
        self.notifications: list[tuple[str, str]] = []
        self.downloads: dict[str, bytes] = {}
        self._incoming: dict[str, tuple[str, int, dict[int, bytes]]] = {}
        self._state = threading.Condition()
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._closed: asyncio.Event | None = None
        self._ws: Any = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        if not self._ready.wait(10) or self._ws is None:
            raise ConnectionError(f"could not connect to {self.url}: {self._error!r}")

    def _run(self) -> None:
        try:
            self._loop.run_until_complete(self._main())
        except BaseException as e:  # refused, or the server went away: tests see it in the message
            self._error = e
            self._ready.set()
        finally:  # the loop's selector, self-pipe and resolver thread go with it
            self._loop.run_until_complete(self._loop.shutdown_default_executor())
            self._loop.close()

    async def _main(self) -> None:
        import msgspec
        import viser
        import websockets
        from viser import _messages

        self._closed = asyncio.Event()
        async with websockets.connect(
            self.url,
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            max_size=None,
            origin=self.origin,  # type: ignore[arg-type]
            additional_headers=self.headers,
        ) as ws:
            self._ws = ws
            cam = _messages.ViewerCameraMessage(
                wxyz=(1.0, 0.0, 0.0, 0.0),
                position=(0.0, -10.0, 5.0),
                fov=1.0,
                near=0.01,
                far=1000.0,
                image_height=720,
                image_width=1280,
                look_at=(0.0, 0.0, 0.0),
                up_direction=(0.0, 0.0, 1.0),
            )
            await ws.send(msgspec.msgpack.encode(cam.as_serializable_dict()))
            self._ready.set()

            async def drain() -> None:
                try:
                    async for frame in ws:
                        self.received += 1
                        if isinstance(frame, bytes):
                            self._apply(self._decode(frame))
                except Exception as e:
                    self._error = e
                    with self._state:
                        self._state.notify_all()

            task = asyncio.create_task(drain())
            await self._closed.wait()
            task.cancel()

    @staticmethod
    def _decode(frame: bytes) -> list[dict[str, Any]]:
        import msgspec
        import zstandard

        size = int.from_bytes(frame[:8], "little")
        compressed = int.from_bytes(frame[8:16], "little")
        inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], max_output_size=size)
        payload = msgspec.msgpack.decode(inner)
        messages = payload.get("messages", ()) if isinstance(payload, dict) else ()
        return [m for m in messages if isinstance(m, dict)]

    def _apply(self, messages: list[dict[str, Any]]) -> None:
        with self._state:
            for m in messages:
                kind = str(m.get("type", ""))
                uuid = str(m.get("uuid") or "")
                if kind == "GuiUpdateMessage" and uuid in self.gui:
                    self.gui[uuid].update(m.get("updates") or {})
                elif kind == "GuiRemoveMessage":
                    self.gui.pop(uuid, None)
                elif kind.startswith("Gui") and isinstance(m.get("props"), dict) and uuid:
                    entry = dict(m["props"])
                    entry["type"] = kind
                    if "value" in m:
                        entry["value"] = m["value"]
                    self.gui[uuid] = entry
                elif kind == "FileTransferStartDownload":
                    if int(m["part_count"]) == 0:
                        self.downloads[str(m["filename"])] = b""
                    else:
                        self._incoming[str(m["transfer_uuid"])] = (
                            str(m["filename"]),
                            int(m["part_count"]),
                            {},
                        )
                elif kind == "FileTransferPart" and str(m.get("transfer_uuid")) in self._incoming:
                    name, count, parts = self._incoming[str(m["transfer_uuid"])]
                    parts[int(m["part_index"])] = bytes(m["content"])
                    if len(parts) == count:
                        self.downloads[name] = b"".join(parts[i] for i in range(count))
                        del self._incoming[str(m["transfer_uuid"])]
                elif kind == "NotificationShowMessage":
                    props = m.get("props") or {}
                    self.notifications.append((str(props.get("title", "")), str(props.get("body", ""))))
            self._state.notify_all()

    # -- reading the GUI -------------------------------------------------------------------------

    def wait_for(self, cond: Callable[[FakeViserClient], bool], what: str, timeout: float = 20.0) -> None:
        """Block until ``cond(self)`` holds (re-checked whenever a frame arrives).

        Args:
            cond: The condition, on this client's GUI state.
            what: What is awaited, for the error message.
            timeout: Seconds to wait at most.

        Raises:
            AssertionError: It did not hold in time (or the connection dropped).
        """
        end = time.monotonic() + timeout
        with self._state:
            while not cond(self):
                left = end - time.monotonic()
                if left <= 0 or self._error is not None:
                    raise AssertionError(f"timed out waiting for {what} (connection error: {self._error!r})")
                self._state.wait(min(left, 0.2))

    def find(self, label: str, kind: str | None = None) -> dict[str, Any]:
        """The one component with this label (and message type, e.g. ``GuiButtonMessage``).

        Raises:
            LookupError: None or several match.
        """
        hits = self._labelled(label, kind)
        if len(hits) != 1:
            raise LookupError(f"{len(hits)} GUI components labelled {label!r} ({kind or 'any type'})")
        return hits[0]

    def _labelled(self, label: str, kind: str | None) -> list[dict[str, Any]]:
        with self._state:
            return [
                {"uuid": u, **g}
                for u, g in self.gui.items()
                if g.get("label") == label and (kind is None or g["type"] == kind)
            ]

    def shown(self, label: str, kind: str | None = None, timeout: float = 20.0) -> dict[str, Any]:
        """``find``, once the component has arrived: a page acts only on what it has drawn.

        A tab is built on the server before its messages reach this client, so acting right
        after ``wait_for_clients`` would race the frames still on the wire.

        Raises:
            AssertionError: No single component with this label arrived in time.
        """
        self.wait_for(
            lambda t: len(t._labelled(label, kind)) == 1,
            f"the {kind or 'component'} labelled {label!r}",
            timeout,
        )
        return self.find(label, kind)

    def html(self, contains: str) -> str:
        """The content of the one HTML component whose content contains ``contains``.

        Raises:
            LookupError: None or several match.
        """
        with self._state:
            hits = [
                str(g["content"])
                for g in self.gui.values()
                if g["type"] == "GuiHtmlMessage" and contains in str(g.get("content", ""))
            ]
        if len(hits) != 1:
            raise LookupError(f"{len(hits)} HTML components contain {contains!r}")
        return hits[0]

    def has_html(self, contains: str) -> bool:
        """Whether exactly one HTML component contains ``contains``."""
        try:
            self.html(contains)
        except LookupError:
            return False
        return True

    def count(self, title: str) -> int:
        """How many notifications with this title were shown."""
        with self._state:
            return sum(t == title for t, _ in self.notifications)

    # -- acting ----------------------------------------------------------------------------------

    def _send(self, message: Any) -> None:
        import msgspec

        if self._ws is None:
            raise RuntimeError("not connected")
        data = msgspec.msgpack.encode(message.as_serializable_dict())
        asyncio.run_coroutine_threadsafe(self._ws.send(data), self._loop).result(10)

    def set_value(self, label: str, value: Any, kind: str | None = None) -> None:
        """Set an input as the page does when the user changes it.

        Args:
            label: The input's label.
            value: The new value.
            kind: The component's message type, when labels repeat across types.
        """
        self._update(self.shown(label, kind)["uuid"], value)

    def _update(self, uuid: str, value: Any) -> None:
        from viser import _messages

        self._send(_messages.GuiUpdateMessage(uuid, {"value": value}))

    def click(self, label: str) -> None:
        """Press the button with this label (refuses a disabled one, as the page would)."""
        button = self.shown(label, "GuiButtonMessage")
        if button.get("disabled"):
            raise AssertionError(f"button {label!r} is disabled")
        self._update(button["uuid"], True)

    def upload(
        self,
        label: str,
        name: str,
        content: bytes = b"",
        *,
        size: int | None = None,
        declared: int | None = None,
        chunk: int = 512 * 1024,
    ) -> None:
        """Upload a file through an upload button, as viser's page does (512 KiB parts).

        Args:
            label: The upload button's label.
            name: The file name.
            content: The file; with ``size`` it is repeated to fill ``size`` bytes, so a large
                upload is sent without holding it in memory.
            size: The file size (default ``len(content)``).
            declared: The size the first message announces (default: the true size; a hostile
                client may lie).
            chunk: The part size (viser's page: 512 KiB).
        """
        import uuid as uuidlib

        from viser import _messages

        button = self.shown(label, "GuiUploadButtonMessage")["uuid"]
        total = len(content) if size is None else size
        parts = -(-total // chunk)
        transfer = str(uuidlib.uuid4())
        self._send(
            _messages.FileTransferStartUpload(
                button,
                transfer,
                name,
                "application/octet-stream",
                parts,
                total if declared is None else declared,
            )
        )
        filler = (content * (chunk // max(len(content), 1) + 1))[:chunk] if size is not None else b""
        for i in range(parts):
            n = min(chunk, total - i * chunk)
            data = filler[:n] if size is not None else content[i * chunk : i * chunk + n]
            self._send(_messages.FileTransferPart(button, transfer, i, data))

    def close(self) -> None:
        """Disconnect."""
        if self._closed is not None:
            with contextlib.suppress(RuntimeError):  # the loop has closed: already disconnected
                self._loop.call_soon_threadsafe(self._closed.set)
        self._thread.join(5)

    def __enter__(self) -> FakeViserClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
