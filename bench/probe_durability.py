"""Probe: the session log under SIGKILL and under many tabs at once — records confirmed, lost, interleaved.

1. **SIGKILL rounds** — a writer process runs the UI's own save path (the annotation controller:
   Suggest, Submit golden, which re-checks, appends, flushes and fsyncs before it confirms) in a
   loop and prints each confirmed record id; it is killed with SIGKILL at a random moment, the
   session is reopened (torn tail cut and reported, every record re-checked), and the next round
   appends to the same log. Lost = confirmed ids missing after the reopen.
2. **Concurrent tabs** — a real in-process workbench with N websocket tabs (``FakeViserClient``),
   each a different annotator pressing Suggest and Submit golden as fast as the socket takes
   them, while "Next after saving" moves each to its next environment. Afterwards every line of
   the log must parse, the lines must equal the confirmations, and no record may be duplicated.

3. **A full disk** (root: the sessions folder on a small tmpfs) — N tabs save in three phases:
   with space, after a filler file took every free byte, and after it was deleted. A refused save
   must say so in words and leave the log as it was; afterwards the reopened session must hold
   exactly the confirmed records, every line parsing.
4. **Readers racing a live server** — while N tabs save, other threads keep opening the same
   session read-only, as ``session list`` and ``session export`` do, and a second process keeps
   opening it for writing. No tab may see an internal error and nothing confirmed may be lost.

Targets (issues 10 and 29): 0 records lost, 0 interleaved lines, 0 duplicates, 0 internal
errors. Printed as PASS/FAIL; the exit status does not depend on them.

Run::

    .venv/bin/python bench/probe_durability.py            # 20 kill rounds, 8 tabs: about a minute
    .venv/bin/python bench/probe_durability.py --rounds 5 --tabs 4
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "_support"))

from safenet_core.annotation.sessions import Session

__all__ = [
    "database_restart",
    "full_disk",
    "kill_rounds",
    "main",
    "readers_racing",
    "tabs_at_once",
    "two_servers",
]

_WRITER = textwrap.dedent(
    """
    import sys
    from workbench.catalog import demo_catalog
    from workbench.controller import AnnotationController
    from safenet_core.annotation.sessions import Session
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, Session(sys.argv[1], "probe", store=sys.argv[3] or None), "w")
    i = 0
    while True:
        ctl.set_annotator(f"r{sys.argv[2]}a{i}")
        ctl.open(catalog.ids()[i % len(catalog)])
        ctl.suggest()
        record = ctl.submit()
        print(f"confirmed {record.record_id}", flush=True)
        i += 1
    """
)


def kill_rounds(rounds: int, seed: int = 0, store: str = "jsonl") -> dict[str, Any]:
    """Kill a writing process ``rounds`` times; count confirmed, recovered and lost records."""
    rng = random.Random(seed)
    confirmed: list[str] = []
    torn = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            proc = subprocess.Popen(
                [sys.executable, "-c", _WRITER, tmp, str(k), store],
                stdout=subprocess.PIPE,
                text=True,
                bufsize=1,
            )
            assert proc.stdout is not None
            deadline = time.monotonic() + rng.uniform(0.5, 2.5)
            got = []
            while time.monotonic() < deadline:
                line = proc.stdout.readline()
                if line.startswith("confirmed"):
                    got.append(line.split()[1])
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(10)
            got += [x.split()[1] for x in proc.stdout.read().splitlines() if x.startswith("confirmed")]
            confirmed += got
            reopened = Session(tmp, "probe", store=store)
            torn += sum("incomplete" in w for w in reopened.warnings)
            reopened.close()
        final = {r.record_id for r in Session(tmp, "probe", store=store).records}
    lost = [c for c in confirmed if c not in final]
    return {
        "store": _kind(store),
        "rounds": rounds,
        "confirmed": len(confirmed),
        "recovered": len(final),
        "lost": len(lost),
        "torn": torn,
    }


class _Tabs:
    """A live in-process workbench over ``root`` with ``n`` websocket tabs, each its own annotator."""

    def __init__(self, root: Path, name: str, n: int, store: str = "jsonl", prefix: str = "") -> None:
        from viser_wsclient import FakeViserClient

        from workbench.server import WorkbenchConfig, start

        self.wb = start(WorkbenchConfig(port=0, sessions_dir=root, session=name, store=store))
        self.clients = [FakeViserClient(self.wb.url) for _ in range(n)]
        for i, tab in enumerate(self.wb.app.wait_for_clients(n, timeout=60)):
            tab.ctl.set_annotator(f"{prefix}tab{i}")
        for c in self.clients:
            c.wait_for(lambda t: t.has_html('id="verdict"'), "the tab to build")

    def answered(self) -> int:
        return sum(
            c.count("Saved as golden") + c.count("Already saved") + c.count("Not done") for c in self.clients
        )

    def save(self, rounds: int) -> None:
        """Suggest then Submit golden ``rounds`` times from every tab; wait for every answer."""
        want = self.answered() + rounds * len(self.clients)
        for _ in range(rounds):
            for c in self.clients:
                c.set_value("Suggest", True, "GuiButtonMessage")
                c.set_value("Submit golden", True, "GuiButtonMessage")
        deadline = time.monotonic() + 120
        while self.answered() < want and time.monotonic() < deadline:
            time.sleep(0.05)

    def count(self, title: str) -> int:
        return sum(c.count(title) for c in self.clients)

    def said(self, text: str) -> int:
        """Notifications whose body holds ``text``."""
        return sum(text in body for c in self.clients for _, body in list(c.notifications))

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.wb.stop()


def _kind(store: str) -> str:
    return "postgresql" if store.startswith("postgres") else store


def _read_log(root: Path, name: str, store: str) -> tuple[list[dict[str, Any]], int]:
    """The log's lines as JSON, and how many did not parse (JSON Lines: the file's own bytes)."""
    if _kind(store) == "jsonl":
        data = (root / name / "records.jsonl").read_bytes()
    else:
        with Session(root, name, check=False, read_only=True, store=store) as s:
            data = s.export_log()
    parsed, bad = [], 0
    for line in data.decode("utf-8").splitlines():
        try:
            parsed.append(json.loads(line))
        except ValueError:
            bad += 1
    return parsed, bad


def full_disk(
    n_tabs: int, saves_per_phase: int, size_kib: int = 1024, store: str = "jsonl"
) -> dict[str, Any] | None:
    """Tabs saving while the disk under the session fills and is freed (``None``: no tmpfs here)."""
    with tempfile.TemporaryDirectory() as tmp:
        mnt = Path(tmp)
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(mnt)], capture_output=True
        )
        if done.returncode != 0:
            return None
        try:
            tabs = _Tabs(mnt, "disk", n_tabs, store)
            try:
                tabs.save(saves_per_phase)
                filler = mnt / "filler"
                with filler.open("wb", buffering=0) as f:
                    while True:
                        try:
                            f.write(b"x" * 4096)
                        except OSError:
                            break
                tabs.save(saves_per_phase)
                for _ in range(50):  # the log's last page may still take a record or two
                    if tabs.said("the disk is full"):
                        break
                    tabs.save(1)
                refused = tabs.said("the disk is full")
                filler.unlink()
                tabs.save(saves_per_phase)
                confirmed = tabs.count("Saved as golden")
                internal = tabs.count("Internal error")
            finally:
                tabs.close()
            parsed, bad = _read_log(mnt, "disk", store)
            with Session(mnt, "disk", store=store) as reopened:
                recovered = len(reopened.records)
        finally:
            subprocess.run(["umount", "-l", str(mnt)], check=False)
    return {
        "store": _kind(store),
        "tabs": n_tabs,
        "confirmed": confirmed,
        "refused_full": refused,
        "recovered": recovered,
        "lines": len(parsed),
        "bad_lines": bad,
        "lost": max(0, confirmed - recovered),
        "internal_errors": internal,
    }


def readers_racing(n_tabs: int, saves_per_tab: int, store: str = "jsonl") -> dict[str, Any]:
    """Tabs saving while readers (``session list``/``export``) and a second writer open the session."""
    import threading

    from safenet_core.annotation.export import export_session

    stop = threading.Event()
    opened = [0]
    failures: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        tabs = _Tabs(root, "live", n_tabs, store)

        def read() -> None:
            k = 0
            while not stop.is_set():
                try:
                    with Session(root, "live", create=False, read_only=True, store=store) as s:
                        if k % 5 == 0:
                            export_session(s, root / f"export-{threading.get_ident()}")
                    opened[0] += 1
                except Exception as e:
                    failures.append(f"{type(e).__name__}: {e}")
                k += 1

        code = (
            "import sys, time; from safenet_core.annotation.sessions import Session\n"
            "end = time.monotonic() + float(sys.argv[2])\n"
            "while time.monotonic() < end:\n"
            "    with Session(sys.argv[1], 'live', store=sys.argv[3]) as s: s.set_current('other', 'x')\n"
        )
        readers = [threading.Thread(target=read, daemon=True) for _ in range(2)]
        for t in readers:
            t.start()
        writer = subprocess.Popen(
            [sys.executable, "-c", code, tmp, "30", store], stderr=subprocess.PIPE, text=True
        )
        try:
            tabs.save(saves_per_tab)
            confirmed = tabs.count("Saved as golden")
            internal = tabs.count("Internal error")
        finally:
            stop.set()
            for t in readers:
                t.join(30)
            writer.kill()
            _, err = writer.communicate(30)
            tabs.close()
        if "Traceback" in err:
            failures.append("the second writer: " + err.strip().splitlines()[-1])
        parsed, bad = _read_log(root, "live", store)
        with Session(root, "live", store=store) as reopened:
            recovered = len(reopened.records)
    return {
        "store": _kind(store),
        "tabs": n_tabs,
        "confirmed": confirmed,
        "recovered": recovered,
        "lines": len(parsed),
        "bad_lines": bad,
        "reader_opens": opened[0],
        "reader_failures": len(failures),
        "internal_errors": internal,
        "lost": max(0, confirmed - recovered),
        "first_failure": failures[0] if failures else None,
    }


def tabs_at_once(n_tabs: int, saves_per_tab: int, store: str = "jsonl") -> dict[str, Any]:
    """``n_tabs`` annotators saving through the websocket at the same time."""
    with tempfile.TemporaryDirectory() as tmp:
        tabs = _Tabs(Path(tmp), "tabs", n_tabs, store)
        try:
            tabs.save(saves_per_tab)
            said = tabs.count("Saved as golden")
        finally:
            tabs.close()
        parsed, bad = _read_log(Path(tmp), "tabs", store)
    keys = [(r["env_id"], r["annotator"], tuple(map(str, r["trajectory"]))) for r in parsed]
    return {
        "store": _kind(store),
        "tabs": n_tabs,
        "confirmed": said,
        "lines": len(parsed) + bad,
        "interleaved": bad,
        "duplicates": len(keys) - len(set(keys)),
    }


def database_restart(n_tabs: int, saves_per_phase: int, server: Any, url: str) -> dict[str, Any]:
    """PostgreSQL only: tabs save, the database server is killed (no shutdown) and saves go on
    while it is down, then it is started again and the tabs save once more."""
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        tabs = _Tabs(root, "db", n_tabs, url)
        try:
            tabs.save(saves_per_phase)
            before = tabs.count("Saved as golden")
            server.stop("immediate")
            try:
                tabs.save(saves_per_phase)
                refused = (
                    tabs.said("was not saved") + tabs.said("refused the save") + tabs.said("unreachable")
                )
                down = tabs.count("Saved as golden") - before
            finally:
                server.start()
            after_restart = tabs.count("Saved as golden")
            tabs.save(saves_per_phase)
            resumed = tabs.count("Saved as golden") - after_restart
            confirmed = tabs.count("Saved as golden")
            internal = tabs.count("Internal error")
        finally:
            tabs.close()
        parsed, bad = _read_log(root, "db", url)
        with Session(root, "db", store=url) as reopened:
            recovered = len(reopened.records)
    return {
        "store": "postgresql",
        "tabs": n_tabs,
        "confirmed": confirmed,
        "confirmed_while_down": down,
        "refused_while_down": refused,
        "resumed": resumed,
        "recovered": recovered,
        "lines": len(parsed),
        "bad_lines": bad,
        "lost": max(0, confirmed - recovered),
        "internal_errors": internal,
    }


def _serve_child(root: str, store: str, prefix: str, n_tabs: int, start_at: float, seconds: float) -> None:
    """One of :func:`two_servers`' processes: a workbench with ``n_tabs`` tabs saving for ``seconds``
    from ``start_at`` (wall clock); prints what it confirmed and when it learned the other's saves."""
    tabs = _Tabs(Path(root), "team", n_tabs, store, prefix)
    learned: list[float] = []  # seconds from the other server's save to this server's session knowing it

    def heard(record: Any) -> None:
        if record.kind == "golden" and not record.annotator.startswith(prefix):
            learned.append(time.time() - record.saved_at)

    tabs.wb.app.session.on_change(heard)
    try:
        time.sleep(max(0.0, start_at - time.time()))
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            tabs.save(1)
        time.sleep(2.0)  # let the last of the other server's saves arrive
        out = {
            "confirmed": tabs.count("Saved as golden"),
            "internal_errors": tabs.count("Internal error"),
            "not_done": tabs.count("Not done"),
            "learned": sorted(learned),
        }
    finally:
        tabs.close()
    print("RESULT " + json.dumps(out), flush=True)


def two_servers(store: str, n_tabs: int, seconds: float, root: Path | None = None) -> dict[str, Any]:
    """Two workbench processes on one session (``store``: sqlite, or a PostgreSQL URL, where each
    has its own sessions folder as on two machines), ``n_tabs`` tabs each, saving for ``seconds``:
    every confirmed record in the log once, and how soon each server learned the other's saves."""
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) if root is None else root
        shared = _kind(store) != "postgresql"
        folders = [base / "a", base / ("a" if shared else "b")]
        Session(folders[0], "team", store=store).close()  # created once, before both start
        start_at = time.time() + 20.0  # both servers and their tabs are up by then
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    __file__,
                    "--serve-child",
                    str(f),
                    store,
                    f"s{k}",
                    str(n_tabs),
                    str(start_at),
                    str(seconds),
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for k, f in enumerate(folders)
        ]
        results, errors = [], []
        for p in procs:
            out, err = p.communicate(timeout=seconds + 180)
            found = [line for line in out.splitlines() if line.startswith("RESULT ")]
            if p.returncode != 0 or not found:
                errors.append(err.strip().splitlines()[-1] if err.strip() else f"exit {p.returncode}")
                continue
            results.append(json.loads(found[-1][len("RESULT ") :]))
        parsed, bad = _read_log(folders[0], "team", store)
        with Session(folders[0], "team", store=store) as reopened:
            recovered = len(reopened.records)
    keys = [(r["env_id"], r["annotator"], tuple(map(str, r["trajectory"]))) for r in parsed]
    ids = [r["record_id"] for r in parsed]
    learned = sorted(x for r in results for x in r["learned"])
    confirmed = sum(r["confirmed"] for r in results)

    def pct(q: float) -> float | None:
        return round(learned[min(len(learned) - 1, int(q * len(learned)))], 3) if learned else None

    return {
        "store": _kind(store),
        "servers": 2,
        "tabs_each": n_tabs,
        "seconds": seconds,
        "confirmed": [r["confirmed"] for r in results],
        "lines": len(parsed),
        "bad_lines": bad,
        "recovered": recovered,
        "duplicates": (len(keys) - len(set(keys))) + (len(ids) - len(set(ids))),
        "lost": max(0, confirmed - recovered),
        "internal_errors": sum(r["internal_errors"] for r in results),
        "learned_n": len(learned),
        "learned_p50_s": pct(0.5),
        "learned_p95_s": pct(0.95),
        "learned_max_s": round(learned[-1], 3) if learned else None,
        "server_errors": errors,
    }


def _fresh_db(base: str) -> str:
    """A new, empty database on the server of ``base`` (its URL)."""
    import uuid

    import psycopg

    name = f"probe_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(base, autocommit=True) as db:
        db.execute(f"CREATE DATABASE {name}")
    return f"{base.rpartition('/')[0]}/{name}"


def main(argv: list[str] | None = None) -> int:
    """Run the probes on one store and print the figures.

    Args:
        argv: ``--store S``, ``--rounds N``, ``--tabs N``, ``--saves N``, ``--two-servers SECONDS``,
            ``--json FILE``.
    """
    if argv is None and sys.argv[1:2] == ["--serve-child"]:
        root, store, prefix, n, start_at, seconds = sys.argv[2:8]
        _serve_child(root, store, prefix, int(n), float(start_at), float(seconds))
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--store",
        choices=("jsonl", "sqlite", "postgresql"),
        default="jsonl",
        help="the session store probed (default jsonl; postgresql starts a throwaway server, as root)",
    )
    ap.add_argument("--pg-url", help="with --store postgresql: this server instead of a throwaway one")
    ap.add_argument("--rounds", type=int, default=20, help="SIGKILL rounds (default 20)")
    ap.add_argument("--tabs", type=int, default=8, help="concurrent tabs (default 8)")
    ap.add_argument("--saves", type=int, default=10, help="saves per tab (default 10)")
    ap.add_argument(
        "--two-servers",
        type=float,
        default=60.0,
        metavar="SECONDS",
        help="sqlite/postgresql: two workbench processes on one session save this long (default 60; 0 skips)",
    )
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    with contextlib.ExitStack() as stack:
        server = None
        if args.store == "postgresql":
            import pg_support

            if args.pg_url:
                server = pg_support.Cluster(url=args.pg_url)
            else:
                why = pg_support.why_not()
                if why is not None:
                    raise SystemExit(f"--store postgresql: {why}")
                server = stack.enter_context(pg_support.cluster())

        def store() -> str:
            return _fresh_db(server.url) if server is not None else args.store

        return _run(args, store, server)
    return 0


def _run(args: argparse.Namespace, store: Any, server: Any) -> int:
    print(f"store: {args.store}")
    kills = kill_rounds(args.rounds, store=store())
    verdict = "PASS" if kills["lost"] == 0 else "FAIL"
    print(
        f"SIGKILL: {kills['rounds']} rounds, {kills['confirmed']} records confirmed, {kills['recovered']} "
        f"recovered, {kills['lost']} lost, {kills['torn']} torn tails reported  target 0 lost  {verdict}"
    )
    tabs = tabs_at_once(args.tabs, args.saves, store=store())
    verdict = (
        "PASS"
        if tabs["interleaved"] == 0 and tabs["duplicates"] == 0 and tabs["lines"] == tabs["confirmed"]
        else "FAIL"
    )
    print(
        f"concurrent tabs: {tabs['tabs']} tabs, {tabs['confirmed']} records confirmed, "
        f"{tabs['lines']} lines, {tabs['interleaved']} interleaved, {tabs['duplicates']} duplicates"
        f"  target 0 / 0  {verdict}"
    )
    disk = (
        None if args.store == "postgresql" else full_disk(args.tabs, max(1, args.saves // 2), store=store())
    )
    if args.store == "postgresql":
        print("full disk: not run (the database server's disk is not the session folder's)")
    elif disk is None:
        print("full disk: skipped (mounting a small tmpfs needs root)")
    else:
        ok = disk["lost"] == 0 and disk["bad_lines"] == 0 and disk["internal_errors"] == 0
        ok = ok and disk["lines"] == disk["confirmed"] == disk["recovered"] and disk["refused_full"] > 0
        print(
            f"full disk: {disk['tabs']} tabs, {disk['confirmed']} confirmed, {disk['refused_full']} refused "
            f"'the disk is full', {disk['recovered']} recovered, {disk['lines']} lines ({disk['bad_lines']} "
            f"bad), {disk['lost']} lost, {disk['internal_errors']} internal errors  target 0 lost, 0 bad, "
            f"0 internal  {'PASS' if ok else 'FAIL'}"
        )
    race = readers_racing(args.tabs, args.saves, store=store())
    ok = race["lost"] == 0 and race["reader_failures"] == 0 and race["internal_errors"] == 0
    ok = ok and race["lines"] == race["confirmed"] == race["recovered"]
    print(
        f"readers racing: {race['tabs']} tabs, {race['confirmed']} confirmed, {race['recovered']} recovered, "
        f"{race['reader_opens']} read-only opens, {race['reader_failures']} reader failures, "
        f"{race['internal_errors']} internal errors, {race['lost']} lost  target 0 / 0 / 0  "
        f"{'PASS' if ok else 'FAIL'}"
        + (f"  first failure: {race['first_failure']}" if race["first_failure"] else "")
    )
    restart = None
    if server is not None and server.folder is not None:
        restart = database_restart(args.tabs, max(1, args.saves // 2), server, store())
        ok = restart["lost"] == 0 and restart["internal_errors"] == 0 and restart["bad_lines"] == 0
        ok = ok and restart["refused_while_down"] > 0 and restart["resumed"] > 0
        ok = ok and restart["lines"] == restart["confirmed"] == restart["recovered"]
        print(
            f"database restart: {restart['tabs']} tabs, {restart['confirmed']} confirmed "
            f"({restart['confirmed_while_down']} while down), {restart['refused_while_down']} refused in "
            f"words while down, {restart['resumed']} confirmed after the restart, {restart['recovered']} "
            f"recovered, {restart['lost']} lost, {restart['internal_errors']} internal errors  "
            f"target 0 lost, saving resumes  {'PASS' if ok else 'FAIL'}"
        )
    pair = None
    if args.two_servers > 0 and args.store != "jsonl":
        pair = two_servers(store(), args.tabs, args.two_servers)
        ok = pair["lost"] == 0 and pair["duplicates"] == 0 and pair["internal_errors"] == 0
        ok = ok and not pair["server_errors"] and pair["lines"] == sum(pair["confirmed"]) == pair["recovered"]
        ok = ok and pair["learned_max_s"] is not None and pair["learned_max_s"] <= 1.0
        p = pair
        print(
            f"two servers: {p['tabs_each']} tabs each for {p['seconds']:g} s, confirmed "
            f"{' + '.join(map(str, p['confirmed']))}, {p['lines']} lines, {p['recovered']} recovered, "
            f"{p['duplicates']} duplicates, {p['lost']} lost, {p['internal_errors']} internal errors; "
            f"the other server knew a save after p50 {p['learned_p50_s']} s, p95 {p['learned_p95_s']} s, "
            f"max {p['learned_max_s']} s ({p['learned_n']} saves)  target 0 lost, 0 duplicates, "
            f"within 1 s  {'PASS' if ok else 'FAIL'}"
            + (f"  errors: {p['server_errors']}" if p["server_errors"] else "")
        )
    if args.json:
        report = {
            "store": args.store,
            "sigkill": kills,
            "tabs": tabs,
            "full_disk": disk,
            "readers_racing": race,
            "database_restart": restart,
            "two_servers": pair,
        }
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
