"""Fixtures the workbench's tests share."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest


@pytest.fixture
def scene() -> Iterator[Any]:
    """The scene API of a real viser server on a free port (stopped after the test)."""
    viser = pytest.importorskip("viser", reason="the gui extra (viser) is not installed")
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server.scene
    finally:
        server.stop()
