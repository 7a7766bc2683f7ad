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

__all__ = ["full_disk", "kill_rounds", "main", "readers_racing", "tabs_at_once"]

_WRITER = textwrap.dedent(
    """
    import sys
    from workbench.catalog import demo_catalog
    from workbench.controller import AnnotationController
    from safenet_core.annotation.sessions import Session
    catalog = demo_catalog()
    ctl = AnnotationController(catalog, Session(sys.argv[1], "probe"), "w")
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


def kill_rounds(rounds: int, seed: int = 0) -> dict[str, Any]:
    """Kill a writing process ``rounds`` times; count confirmed, recovered and lost records."""
    rng = random.Random(seed)
    confirmed: list[str] = []
    torn = 0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(rounds):
            proc = subprocess.Popen(
                [sys.executable, "-c", _WRITER, tmp, str(k)], stdout=subprocess.PIPE, text=True, bufsize=1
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
            reopened = Session(tmp, "probe")
            torn += sum("incomplete" in w for w in reopened.warnings)
        final = {r.record_id for r in Session(tmp, "probe").records}
    lost = [c for c in confirmed if c not in final]
    return {
        "rounds": rounds,
        "confirmed": len(confirmed),
        "recovered": len(final),
        "lost": len(lost),
        "torn": torn,
    }


class _Tabs:
    """A live in-process workbench over ``root`` with ``n`` websocket tabs, each its own annotator."""

    def __init__(self, root: Path, name: str, n: int) -> None:
        from viser_wsclient import FakeViserClient

        from workbench.server import WorkbenchConfig, start

        self.wb = start(WorkbenchConfig(port=0, sessions_dir=root, session=name))
        self.clients = [FakeViserClient(self.wb.url) for _ in range(n)]
        for i, tab in enumerate(self.wb.app.wait_for_clients(n, timeout=60)):
            tab.ctl.set_annotator(f"tab{i}")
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


def _read_log(path: Path) -> tuple[list[dict[str, Any]], int]:
    """The log's lines as JSON, and how many did not parse."""
    parsed, bad = [], 0
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            parsed.append(json.loads(line))
        except ValueError:
            bad += 1
    return parsed, bad


def full_disk(n_tabs: int, saves_per_phase: int, size_kib: int = 1024) -> dict[str, Any] | None:
    """Tabs saving while the disk under the session fills and is freed (``None``: no tmpfs here)."""
    with tempfile.TemporaryDirectory() as tmp:
        mnt = Path(tmp)
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(mnt)], capture_output=True
        )
        if done.returncode != 0:
            return None
        try:
            tabs = _Tabs(mnt, "disk", n_tabs)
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
            parsed, bad = _read_log(mnt / "disk" / "records.jsonl")
            recovered = len(Session(mnt, "disk").records)
        finally:
            subprocess.run(["umount", "-l", str(mnt)], check=False)
    return {
        "tabs": n_tabs,
        "confirmed": confirmed,
        "refused_full": refused,
        "recovered": recovered,
        "lines": len(parsed),
        "bad_lines": bad,
        "lost": max(0, confirmed - recovered),
        "internal_errors": internal,
    }


def readers_racing(n_tabs: int, saves_per_tab: int) -> dict[str, Any]:
    """Tabs saving while readers (``session list``/``export``) and a second writer open the session."""
    import threading

    from safenet_core.annotation.export import export_session

    stop = threading.Event()
    opened = [0]
    failures: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        tabs = _Tabs(root, "live", n_tabs)

        def read() -> None:
            k = 0
            while not stop.is_set():
                try:
                    s = Session(root, "live", create=False, read_only=True)
                    if k % 5 == 0:
                        export_session(s, root / f"export-{threading.get_ident()}")
                    opened[0] += 1
                except Exception as e:
                    failures.append(f"{type(e).__name__}: {e}")
                k += 1

        code = (
            "import sys, time; from safenet_core.annotation.sessions import Session\n"
            "end = time.monotonic() + float(sys.argv[2])\n"
            "while time.monotonic() < end: Session(sys.argv[1], 'live').set_current('other', 'x')\n"
        )
        readers = [threading.Thread(target=read, daemon=True) for _ in range(2)]
        for t in readers:
            t.start()
        writer = subprocess.Popen([sys.executable, "-c", code, tmp, "30"], stderr=subprocess.PIPE, text=True)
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
        parsed, bad = _read_log(root / "live" / "records.jsonl")
        recovered = len(Session(root, "live").records)
    return {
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


def tabs_at_once(n_tabs: int, saves_per_tab: int) -> dict[str, Any]:
    """``n_tabs`` annotators saving through the websocket at the same time."""
    with tempfile.TemporaryDirectory() as tmp:
        tabs = _Tabs(Path(tmp), "tabs", n_tabs)
        try:
            tabs.save(saves_per_tab)
            said = tabs.count("Saved as golden")
        finally:
            tabs.close()
        lines = (Path(tmp) / "tabs" / "records.jsonl").read_text(encoding="utf-8").splitlines()
    parsed = []
    bad = 0
    for line in lines:
        try:
            parsed.append(json.loads(line))
        except ValueError:
            bad += 1
    keys = [(r["env_id"], r["annotator"], tuple(map(str, r["trajectory"]))) for r in parsed]
    return {
        "tabs": n_tabs,
        "confirmed": said,
        "lines": len(lines),
        "interleaved": bad,
        "duplicates": len(keys) - len(set(keys)),
    }


def main(argv: list[str] | None = None) -> int:
    """Run both probes and print the figures.

    Args:
        argv: ``--rounds N``, ``--tabs N``, ``--saves N``, ``--json FILE``.
    """
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=20, help="SIGKILL rounds (default 20)")
    ap.add_argument("--tabs", type=int, default=8, help="concurrent tabs (default 8)")
    ap.add_argument("--saves", type=int, default=10, help="saves per tab (default 10)")
    ap.add_argument("--json", type=Path, help="also write the figures as JSON")
    args = ap.parse_args(argv)
    kills = kill_rounds(args.rounds)
    verdict = "PASS" if kills["lost"] == 0 else "FAIL"
    print(
        f"SIGKILL: {kills['rounds']} rounds, {kills['confirmed']} records confirmed, {kills['recovered']} "
        f"recovered, {kills['lost']} lost, {kills['torn']} torn tails reported  target 0 lost  {verdict}"
    )
    tabs = tabs_at_once(args.tabs, args.saves)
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
    disk = full_disk(args.tabs, max(1, args.saves // 2))
    if disk is None:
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
    race = readers_racing(args.tabs, args.saves)
    ok = race["lost"] == 0 and race["reader_failures"] == 0 and race["internal_errors"] == 0
    ok = ok and race["lines"] == race["confirmed"] == race["recovered"]
    print(
        f"readers racing: {race['tabs']} tabs, {race['confirmed']} confirmed, {race['recovered']} recovered, "
        f"{race['reader_opens']} read-only opens, {race['reader_failures']} reader failures, "
        f"{race['internal_errors']} internal errors, {race['lost']} lost  target 0 / 0 / 0  "
        f"{'PASS' if ok else 'FAIL'}"
        + (f"  first failure: {race['first_failure']}" if race["first_failure"] else "")
    )
    if args.json:
        report = {"sigkill": kills, "tabs": tabs, "full_disk": disk, "readers_racing": race}
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
