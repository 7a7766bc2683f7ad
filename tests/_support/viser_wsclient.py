"""A minimal websocket client that speaks viser's protocol, for tests without a browser.

It connects with viser's subprotocol, reports a camera (viser counts a client as connected after
its first camera message) and drains whatever the server sends, on a background thread.
"""

from __future__ import annotations

import asyncio
import threading
from typing import Any

__all__ = ["FakeViserClient"]


class FakeViserClient:
    """Connect to a viser server as a browser tab would.

    Args:
        url: ``http://host:port`` of the server.
    """

    def __init__(self, url: str) -> None:
        self.url = url.replace("http://", "ws://")
        self.received = 0
        self._loop = asyncio.new_event_loop()
        self._ready = threading.Event()
        self._closed: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        if not self._ready.wait(10):
            raise TimeoutError(f"could not connect to {self.url}")

    def _run(self) -> None:
        self._loop.run_until_complete(self._main())

    async def _main(self) -> None:
        import msgspec
        import viser
        import websockets
        from viser import _messages

        self._closed = asyncio.Event()
        async with websockets.connect(
            self.url,
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,  # type: ignore[list-item]
        ) as ws:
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
                    async for _ in ws:
                        self.received += 1
                except Exception:
                    return

            task = asyncio.create_task(drain())
            await self._closed.wait()
            task.cancel()

    def close(self) -> None:
        """Disconnect."""
        if self._closed is not None:
            self._loop.call_soon_threadsafe(self._closed.set)
        self._thread.join(5)

    def __enter__(self) -> FakeViserClient:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
