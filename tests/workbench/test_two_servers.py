"""Two workbench servers on one session in SQLite or PostgreSQL (as two processes would be: each
its own Session): a save on one reaches the other's tabs by polling, and the same save is never
written twice."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser_wsclient import FakeViserClient

from safenet_core.annotation.sessions import Session
from workbench.app import POLL_SECONDS, ClientApp
from workbench.server import Workbench, WorkbenchConfig, start

pytestmark = pytest.mark.gui


@pytest.fixture(params=["sqlite", "postgresql"])
def store(request: pytest.FixtureRequest) -> str:
    return str(request.getfixturevalue("pg_url")) if request.param == "postgresql" else str(request.param)


@pytest.fixture
def servers(tmp_path: Path, store: str) -> Iterator[tuple[Workbench, Workbench]]:
    # PostgreSQL: two sessions folders, as on two machines (they share the database, not the folder).
    folders = [tmp_path / "m0", tmp_path / ("m1" if store.startswith("postgresql") else "m0")]
    configs = [
        WorkbenchConfig(port=0, sessions_dir=f, session="t", annotator="alice", store=store) for f in folders
    ]
    made = [start(c) for c in configs]
    yield made[0], made[1]
    for wb in made:
        wb.stop()


def _click(button: object) -> None:
    button.value = True  # type: ignore[attr-defined]


def _wait(tab: ClientApp, text: str, timeout: float = 5.0) -> float:
    """Seconds until the tab's progress shows ``text`` (fails after ``timeout``)."""
    start_at = time.monotonic()
    while text not in tab.panels.annotate.progress.content:
        assert time.monotonic() - start_at < timeout, tab.panels.annotate.progress.content
        time.sleep(0.02)
    return time.monotonic() - start_at


def test_a_save_on_one_server_reaches_the_other_servers_tabs(
    servers: tuple[Workbench, Workbench], tmp_path: Path, store: str
) -> None:
    one, two = servers
    assert one.app.session.store == two.app.session.store == store.split(":")[0]
    with FakeViserClient(one.url), FakeViserClient(two.url):
        (a,) = one.app.wait_for_clients(1)
        (b,) = two.app.wait_for_clients(1)
        for tab in (a, b):
            tab.panels.annotate.advance.value = False
        _click(a.panels.annotate.suggest_button)
        _click(a.panels.annotate.submit_button)
        assert a.notes[-1][0] == "Saved as golden"
        seen = _wait(b, "1 / 14")
        assert seen < 2 * POLL_SECONDS + 1.0  # polled twice a second; the redraw is on b's thread
        # The same save on the other server is the saved record: nothing is written twice.
        _click(b.panels.annotate.suggest_button)
        _click(b.panels.annotate.submit_button)
        assert b.notes[-1][0] == "Already saved"
        # A second annotator on the other server: both servers count the agreement.
        b.ctl.set_annotator("bob")
        _click(b.panels.annotate.suggest_button)
        _click(b.panels.annotate.submit_button)
        assert b.notes[-1][0] == "Saved as golden"
        _wait(a, "agreement here: 1/1")
    log = Session(tmp_path / "m0", "t", check=False, read_only=True, store=store).log
    assert sorted(r.annotator for r in log) == ["alice", "bob"]
