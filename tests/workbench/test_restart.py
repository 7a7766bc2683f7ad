"""Kill the real ``safenet workbench`` server mid-session (SIGKILL) and restart it on the session.

The server runs as its own process (``python -m safenet_core workbench --port 0 ...``); the test
is a tab talking viser's websocket protocol (``viser_wsclient``): it presses Suggest, Submit
golden and Next as a person would and counts a record as confirmed only once the tab shows the
"Saved as golden" notification. After the kill a torn half line is appended to the log, as a kill
mid-write would leave it; the restarted server must report and skip it, reload every confirmed
record and resume the tab where the annotator was.
"""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from viser_wsclient import FakeViserClient

from safenet_core.annotation.sessions import LOG_NAME, Session

pytestmark = pytest.mark.gui  # two server starts, about 2 s in all: not marked slow

SESSION = "crash"
TORN = b'{"record_id": "torn-by-the-kill", "kind": "golden", "env_id": "bw-'


class Served:
    """A ``safenet workbench`` process and the lines it printed up to its URL."""

    def __init__(self, sessions: Path, cwd: Path) -> None:
        self.proc = subprocess.Popen(
            [
                *(sys.executable, "-m", "safenet_core", "workbench", "--port", "0", "--store", "jsonl"),
                *("--session", SESSION, "--sessions-dir", str(sessions), "--annotator", "alice"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=cwd,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.before_url: list[str] = []
        self.url = self._wait_url()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def _wait_url(self) -> str:
        while True:
            try:
                line = self.lines.get(timeout=30)
            except queue.Empty:
                raise AssertionError(f"no URL printed; output so far: {self.before_url}") from None
            if line.startswith("open http://"):
                return line.split()[1]
            self.before_url.append(line)

    def kill(self) -> None:
        os.kill(self.proc.pid, signal.SIGKILL)
        assert self.proc.wait(10) == -signal.SIGKILL

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)


@pytest.fixture
def served(tmp_path: Path) -> Iterator[list[Served]]:
    started: list[Served] = []
    yield started
    for s in started:
        s.stop()


def _env_id(tab: FakeViserClient) -> str:
    """The open environment, from its title (set in one message, unlike the dropdown's options
    and value, which can be read between their two updates)."""
    if not tab.has_html('id="env-title"'):
        return ""
    found = re.search(r"<code>([^<]+)</code>", tab.html('id="env-title"'))
    return found.group(1) if found else ""


def _saved(n: int) -> Callable[[FakeViserClient], bool]:
    return lambda t: t.count("Saved as golden") == n


def _left(env_id: str) -> Callable[[FakeViserClient], bool]:
    # Another environment, fully drawn (the dropdown passes through other values while its
    # options are replaced, so wait for the fresh verdict too).
    return lambda t: (
        _env_id(t) not in (env_id, "") and re.search(r"step 0\b", t.html('id="verdict"')) is not None
    )


def _dropdown_on(t: FakeViserClient, env_id: str) -> bool:
    try:
        value = str(t.find("Environment", "GuiDropdownMessage").get("value", ""))
    except LookupError:
        return False
    return value.rsplit(" · ", 1)[-1] == env_id


def _ready(tab: FakeViserClient) -> None:
    # The Environment dropdown gets its value after the panels: wait for it too (it was read as
    # "" once under load), and for the progress line, which the test reads right after.
    tab.wait_for(
        lambda t: (
            t.has_html('id="verdict"')
            and t.has_html("Session <b>")
            and t.has_html("Annotated:")
            and _env_id(t) != ""
            and _dropdown_on(t, _env_id(t))
        ),
        "the tab to build",
    )


def test_sigkill_then_restart_reloads_every_confirmed_record_and_resumes(
    tmp_path: Path, served: list[Served]
) -> None:
    sessions = tmp_path / "sessions"
    first = Served(sessions, tmp_path)
    served.append(first)
    confirmed: list[str] = []
    with FakeViserClient(first.url) as tab:
        _ready(tab)
        for k in range(1, 5):
            env = _env_id(tab)
            tab.click("Suggest")
            tab.wait_for(
                lambda t: (
                    "safe</b>" in t.html('id="verdict"')
                    and not t.find("Submit golden", "GuiButtonMessage")["disabled"]
                ),
                f"the planner's safe trajectory on {env}",
            )
            tab.click("Submit golden")  # saves, then opens the next unannotated environment
            tab.wait_for(_saved(k), f"the saved confirmation {k}")
            confirmed.append(env)
            tab.wait_for(_left(env), "the next environment")
        current = _env_id(tab)
        tab.click("Suggest")  # work in progress on the current environment, never saved
        tab.wait_for(lambda t: "safe</b>" in t.html('id="verdict"'), "the unsaved trajectory")
        first.kill()
    assert len(set(confirmed)) == 4 and current not in confirmed

    log = sessions / SESSION / LOG_NAME
    with log.open("ab") as f:  # what a kill in the middle of a write leaves behind
        f.write(TORN)

    second = Served(sessions, tmp_path)
    served.append(second)
    warnings = [line for line in second.before_url if line.startswith("warning:")]
    assert len(warnings) == 1 and "last line is incomplete" in warnings[0] and f"{LOG_NAME}:5:" in warnings[0]
    with FakeViserClient(second.url) as tab:
        _ready(tab)
        assert _env_id(tab) == current  # resumed where alice was
        dropdown = tab.find("Environment", "GuiDropdownMessage")
        assert not str(dropdown["value"]).startswith("✓")
        marked = {str(o).rsplit(" · ", 1)[-1] for o in dropdown["options"] if str(o).startswith("✓ ")}
        assert marked == set(confirmed)
        session_info = tab.html("Session <b>")
        assert f"{len(confirmed)} records" in session_info and "incomplete" in session_info
        assert "blockworld: 4 / " in tab.html("Annotated:")
        # The unsaved work is back as a draft (said so), and not half-saved: no record for it.
        assert "safe</b>" in tab.html('id="verdict"')
        tab.wait_for(lambda t: t.count("Draft restored") == 1, "the notice that the draft was restored")

        # The restarted server appends on a clean line after the cut.
        tab.click("Suggest")
        tab.wait_for(
            lambda t: not t.find("Submit golden", "GuiButtonMessage")["disabled"], "a safe trajectory"
        )
        tab.click("Submit golden")
        tab.wait_for(_saved(1), "the saved confirmation after restart")
    second.stop()

    reopened = Session(sessions, SESSION, create=False)
    assert [r.env_id for r in reopened.records] == [*confirmed, current]
    assert all(r.kind == "golden" and r.annotator == "alice" for r in reopened.records)
    assert reopened.warnings == []
    lines = log.read_bytes().split(b"\n")
    assert lines[-1] == b"" and all(json.loads(x)["record_id"] for x in lines[:-1])
    assert (sessions / SESSION / f"{LOG_NAME}.torn").read_bytes() == TORN + b"\n"
