"""Who may use a running workbench: the token, the Origin check, downloads, early upload refusal.

The websocket tests go through viser's real handshake (:class:`FakeViserClient`, which speaks
viser's protocol and can send any Origin or cookie); the browser test opens the printed URL in
headless Chromium. The upload test measures the peak memory of a real ``safenet workbench``
process while a client pushes an oversize file at it.
"""

from __future__ import annotations

import argparse
import http.server
import re
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

from session_support import record
from viser_wsclient import FakeViserClient

from safenet_core.errors import ConfigError
from workbench import cli as workbench_cli
from workbench.security import AccessPolicy, normalize_origin
from workbench.server import Workbench, WorkbenchConfig, access_lines, start
from workbench.uploads import MAX_UPLOAD_BYTES

pytestmark = pytest.mark.gui
TOKEN = "test-token-0123456789"


@pytest.fixture
def wb(tmp_path: Path) -> Iterator[Workbench]:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="sec", token=TOKEN))
    yield bench
    bench.stop()


def _base(wb: Workbench) -> str:
    return f"http://localhost:{wb.server.get_port()}/"


def _get(url: str, headers: dict[str, str] | None = None) -> tuple[int, dict[str, str], bytes]:
    req = urllib.request.Request(url, headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read(4000)
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), e.read()


def _refused(url: str, **kwargs: object) -> str:
    with pytest.raises(ConnectionError) as info:
        FakeViserClient(url, **kwargs).close()  # type: ignore[arg-type]
    return str(info.value)


# -- the policy on its own -------------------------------------------------------------------------


def test_origins_of_this_server_are_allowed_and_others_refused() -> None:
    policy = AccessPolicy("127.0.0.1", "t" * 10, frozenset({"https://wb.example.org"}))
    for origin in (
        "http://localhost:8080",
        "http://127.0.0.1:8080",
        "http://[::1]:8080",
        "https://wb.example.org",
    ):
        assert policy.origin_allowed(origin, 8080), origin
    for origin in (
        "http://evil.example",
        "http://localhost:9999",  # another local app on another port
        "http://localhost.evil.example:8080",
        "null",
        "file://",
        "http://wb.example.org",  # the proxy's origin is allowed over https only
        "",
    ):
        assert not policy.origin_allowed(origin, 8080), origin


def test_the_token_comes_from_the_query_a_header_or_the_ports_cookie() -> None:
    policy = AccessPolicy("127.0.0.1", TOKEN)
    ok = policy.check
    assert ok(f"/?token={TOKEN}", {}, 8080) is None
    assert ok("/", {"Authorization": f"token {TOKEN}"}, 8080) is None
    assert ok("/", {"Cookie": f"a=b; safenet-workbench-8080={TOKEN}"}, 8080) is None
    assert ok("/", {"Cookie": f"safenet-workbench-8081={TOKEN}"}, 8080) is not None  # another server's
    assert ok("/?token=wrong-token", {}, 8080) is not None
    assert ok("/", {"Cookie": '"unterminated'}, 8080) is not None
    assert policy.set_cookie(f"/?token={TOKEN}", {}, 8080) == (
        f"safenet-workbench-8080={TOKEN}; Path=/; HttpOnly; SameSite=Strict"
    )
    assert policy.set_cookie("/", {"Cookie": f"safenet-workbench-8080={TOKEN}"}, 8080) is None


def test_bad_flags_get_clear_errors() -> None:
    parser = argparse.ArgumentParser()
    workbench_cli.register(parser.add_subparsers())
    for argv, match in (
        (["--token", "short"], "8 to 256"),
        (["--token", "has space in it"], "8 to 256"),
        (["--allow-origin", "*"], "not an origin"),
        (["--allow-origin", "https://wb.example.org/path"], "not an origin"),
    ):
        with pytest.raises(ConfigError, match=match):
            workbench_cli.config_from_args(parser.parse_args(["workbench", *argv]))
    with pytest.raises(SystemExit):
        parser.parse_args(["workbench", "--token", TOKEN, "--no-token"])
    config = workbench_cli.config_from_args(parser.parse_args(["workbench", "--no-token"]))
    assert config.require_token is False and config.token is None
    assert normalize_origin("HTTPS://WB.example.org/") == "https://wb.example.org"


def test_an_unsupported_viser_is_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    import viser

    from workbench.viser_guard import check_viser_version

    check_viser_version()
    monkeypatch.setattr(viser, "__version__", "1.2.0")
    with pytest.raises(ConfigError, match=re.escape("viser>=1.1.1,<1.2")):
        check_viser_version()


# -- through viser's real handshake ----------------------------------------------------------------


def test_a_websocket_from_a_foreign_origin_is_refused_even_with_the_token(wb: Workbench) -> None:
    assert "403" in _refused(wb.url, origin="http://evil.example")
    assert "403" in _refused(wb.url, origin=f"http://localhost:{wb.server.get_port() + 1}")
    assert wb.server.get_clients() == {}
    with FakeViserClient(wb.url, origin=f"http://localhost:{wb.server.get_port()}"):
        assert len(wb.app.wait_for_clients(1)) == 1


def test_a_websocket_without_the_token_is_refused(wb: Workbench) -> None:
    assert "403" in _refused(_base(wb))
    assert "403" in _refused(_base(wb) + "?token=not-the-token")
    assert "403" in _refused(_base(wb), headers={"Cookie": "safenet-workbench-1=" + TOKEN})
    assert wb.server.get_clients() == {}
    with FakeViserClient(wb.url):  # the printed URL: ?token=...
        assert len(wb.app.wait_for_clients(1)) == 1


def test_the_page_needs_the_token_and_then_sets_the_cookie(wb: Workbench) -> None:
    status, _, body = _get(_base(wb))
    assert status == 403 and b"token" in body
    assert _get(_base(wb) + "assets/index.js")[0] == 403
    status, headers, body = _get(wb.url)
    assert status == 200 and b"<html" in body.lower()
    cookie = headers["Set-Cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    name_value = cookie.split(";", 1)[0]
    assert _get(_base(wb), {"Cookie": name_value})[0] == 200
    with FakeViserClient(_base(wb), headers={"Cookie": name_value}):  # how the page connects
        assert len(wb.app.wait_for_clients(1)) == 1


def test_downloads_need_the_token(wb: Workbench, tmp_path: Path) -> None:
    wb.app.session.append(record(annotator="someone"))  # a log with a line to download
    log = wb.app.session.export_log()
    assert log.count(b"\n") == 1
    for attempt in ({"url": _base(wb)}, {"url": wb.url, "origin": "http://evil.example"}):
        assert "403" in _refused(**attempt)
    with FakeViserClient(wb.url, origin=f"http://127.0.0.1:{wb.server.get_port()}") as tab:
        tab.wait_for(lambda t: any(g.get("label") == "Download raw log" for g in t.gui.values()), "the GUI")
        tab.click("Download raw log")
        tab.wait_for(lambda t: bool(t.downloads), "the download")
        assert tab.downloads == {"sec-records.jsonl": log}


def test_no_token_still_checks_the_origin(tmp_path: Path) -> None:
    bench = start(WorkbenchConfig(port=0, sessions_dir=tmp_path, session="open", require_token=False))
    try:
        assert "token" not in bench.url and bench.token is None
        assert "403" in _refused(bench.url, origin="http://evil.example")
        with FakeViserClient(bench.url):
            assert len(bench.app.wait_for_clients(1)) == 1
        assert any("--no-token" in line for line in access_lines(WorkbenchConfig(require_token=False), bench))
    finally:
        bench.stop()


def test_all_interfaces_warns_and_prints_the_reachable_urls(tmp_path: Path) -> None:
    config = WorkbenchConfig(host="0.0.0.0", port=0, sessions_dir=tmp_path, session="lan", token=TOKEN)
    bench = start(config)
    try:
        lines = access_lines(config, bench)
        assert lines[0].startswith("warning: --host 0.0.0.0 serves the workbench to the network")
        assert lines[1] == f"open http://localhost:{bench.server.get_port()}/?token={TOKEN}"
        assert all(re.fullmatch(rf"  or http://[\d.]+:\d+/\?token={TOKEN}", line) for line in lines[2:])
        for url in bench.also:  # each printed address is reachable and is an allowed origin
            with FakeViserClient(url, origin=url.split("/?")[0]):
                pass
    finally:
        bench.stop()


@pytest.mark.parametrize(
    ("host", "message"),
    [
        ("a" * 70, r"--host 'a{60}…' is not an address or a name this machine resolves \(.*label too long"),
        ("192.0.2.1", r"cannot listen on --host '192.0.2.1' \(address 192.0.2.1\): Cannot assign"),
    ],
)
def test_a_host_this_machine_cannot_listen_on_is_refused_before_the_server_starts(
    tmp_path: Path, host: str, message: str
) -> None:
    """viser's server thread ended without a word on such a host and the start waited forever (a
    name past DNS's 63-character label also printed a thread's traceback)."""
    t = time.monotonic()
    with pytest.raises(ConfigError, match=message):
        start(WorkbenchConfig(host=host, port=0, sessions_dir=tmp_path, session="h", token=TOKEN))
    assert time.monotonic() - t < 10
    assert not (tmp_path / "h").exists()  # refused before the session was opened


# -- uploads -------------------------------------------------------------------------------------


def test_an_upload_that_lies_about_its_size_or_parts_is_cut_off(wb: Workbench) -> None:
    with FakeViserClient(wb.url) as tab:
        tab.upload("Import file", "liar.jsonl", b"x", size=8 * 2**20, declared=2**20)
        tab.wait_for(lambda t: any("declared size" in b for _, b in t.notifications), "the refusal")
        (client,) = wb.server.get_clients().values()
        assert client.gui._current_file_upload_states == {}  # nothing of it is kept
        tab.upload("Import file", "crumbs.jsonl", b"x", size=2**18, chunk=256)  # 1,024 parts
        tab.wait_for(lambda t: any("too many parts" in b for _, b in t.notifications), "the refusal")
        assert client.gui._current_file_upload_states == {}


def _memory(pid: int) -> dict[str, int]:
    text = Path(f"/proc/{pid}/status").read_text()
    return {k: int(v.split()[0]) * 1024 for k, v in re.findall(r"^(VmHWM|VmRSS):\s+(.*)$", text, re.M)}


def upload_peak(sessions: Path, size: int) -> tuple[int, float, list[tuple[str, str]]]:
    """Peak memory growth (bytes) of a real server while one tab uploads ``size`` bytes.

    Returns ``(growth, seconds, notifications)``; the server runs as ``safenet workbench``.
    """
    proc = subprocess.Popen(
        [sys.executable, "-m", "safenet_core", "workbench", "--port", "0", "--sessions-dir", str(sessions)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout is not None
        url = ""
        while not url:
            line = proc.stdout.readline()
            assert line, "the server exited before printing its URL"
            url = line.split()[1] if line.startswith("open http://") else ""
        with FakeViserClient(url) as tab:
            tab.shown("Import file", "GuiUploadButtonMessage")  # the tab is built before the baseline
            time.sleep(1.0)
            before = _memory(proc.pid)["VmRSS"]
            Path(f"/proc/{proc.pid}/clear_refs").write_text("5")  # reset the peak (VmHWM) to now
            t0 = time.monotonic()
            tab.upload("Import file", "big.jsonl", b'{"x": 1}\n', size=size)
            tab.wait_for(lambda t: any("upload limit" in b for _, b in t.notifications), "the refusal", 120)
            seconds = time.monotonic() - t0
            time.sleep(1.0)  # the parts still in flight arrive and are dropped
            peak = _memory(proc.pid)["VmHWM"]
            notes = list(tab.notifications)
        return peak - before, seconds, notes
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.slow
def test_an_oversize_upload_is_refused_before_it_is_buffered(tmp_path: Path) -> None:
    size = 6 * MAX_UPLOAD_BYTES  # 120 MiB; buffering it as viser does costs twice that
    growth, _, notes = upload_peak(tmp_path, size)
    assert ("Not done", f"big.jsonl is {size / 2**20:.1f} MiB; the upload limit is 20 MiB") in notes
    assert growth < 48 * 2**20, f"the server grew by {growth / 2**20:.0f} MiB for a refused upload"


def test_an_upload_under_the_limit_still_imports(wb: Workbench) -> None:
    env_id = wb.app.catalog.ids()[0]
    row = f'{{"env_id": "{env_id}", "source": "sec-test", "output": "anything"}}\n'
    with FakeViserClient(wb.url) as tab:
        tab.upload("Import file", "plans.jsonl", row.encode() * 3000)  # 3 parts
        tab.wait_for(
            lambda t: any("plans.jsonl" in b or "plans.jsonl" in h for h, b in t.notifications), "the import"
        )
    assert wb.app.plans.get(env_id, "sec-test") is not None


# -- a real browser ----------------------------------------------------------------------------------


class _Page(http.server.BaseHTTPRequestHandler):
    """A page on another origin that opens the workbench's websocket with the right token."""

    target = ""
    protocol = ""

    def do_GET(self) -> None:
        body = (
            "<html><body><p id=s>waiting</p><script>"
            f"const ws = new WebSocket({self.target!r}, [{self.protocol!r}]);"
            "ws.onopen = () => document.getElementById('s').textContent = 'opened';"
            "ws.onerror = () => document.getElementById('s').textContent = 'refused';"
            "</script></body></html>"
        ).encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, *args: object) -> None:
        pass


@pytest.mark.browser
def test_in_a_browser_the_printed_url_connects_and_the_bare_one_does_not(
    wb: Workbench, tmp_path: Path
) -> None:
    from browser_support import chromium_or_skip, close, launch

    chromium_or_skip()
    import viser
    from playwright.sync_api import sync_playwright

    _Page.target = f"ws://localhost:{wb.server.get_port()}/?token={TOKEN}"
    _Page.protocol = f"viser-v{viser.__version__}"
    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), _Page)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    with sync_playwright() as p:
        ctx, profile = launch(p)
        try:
            bare = ctx.new_page()
            response = bare.goto(_base(wb))
            assert response is not None and response.status == 403
            assert "token" in bare.content() and bare.get_by_text("Connected").count() == 0

            page = ctx.new_page()
            page.goto(wb.url)
            page.get_by_text("Connected").first.wait_for(timeout=30_000)
            assert len(wb.app.wait_for_clients(1, timeout=30)) == 1

            # An oversize file through viser's own upload button: refused, and the button works after.
            big = tmp_path / "big.jsonl"
            big.write_bytes(b"{}\n" * (7 * 2**20 + 1))  # 21 MiB
            page.get_by_role("tab", name="Session", exact=True).click()
            page.locator("input[type=file]").first.set_input_files(str(big))
            page.get_by_text("the upload limit is 20 MiB").first.wait_for(timeout=30_000)
            # viser's own notice, once the page has sent every part, is hidden: the refusal stands alone.
            notice = page.locator("[role=alert]", has_text="File uploaded successfully.")
            notice.first.wait_for(state="attached", timeout=30_000)
            assert not notice.first.is_visible()
            row = tmp_path / "plans.jsonl"
            env_id = wb.app.catalog.ids()[0]
            row.write_text(f'{{"env_id": "{env_id}", "source": "browser/after", "output": "x"}}\n')
            page.locator("input[type=file]").first.set_input_files(str(row))
            end = time.monotonic() + 15
            while wb.app.plans.get(env_id, "browser/after") is None and time.monotonic() < end:
                time.sleep(0.1)
            assert wb.app.plans.get(env_id, "browser/after") is not None

            # A page of another site, with the token and the browser's cookie, is still refused.
            other = ctx.new_page()
            other.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
            other.wait_for_function("document.getElementById('s').textContent !== 'waiting'", timeout=15_000)
            assert other.text_content("#s") == "refused"
            assert len(wb.server.get_clients()) == 1
        finally:
            close(ctx, profile)
            evil.shutdown()
