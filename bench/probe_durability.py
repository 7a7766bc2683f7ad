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

Targets (issue 10): 0 records lost, 0 interleaved lines, 0 duplicates. Printed as PASS/FAIL; the
exit status does not depend on them.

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

__all__ = ["kill_rounds", "main", "tabs_at_once"]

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


def tabs_at_once(n_tabs: int, saves_per_tab: int) -> dict[str, Any]:
    """``n_tabs`` annotators saving through the websocket at the same time."""
    from viser_wsclient import FakeViserClient

    from workbench.server import WorkbenchConfig, start

    with tempfile.TemporaryDirectory() as tmp:
        wb = start(WorkbenchConfig(port=0, sessions_dir=Path(tmp), session="tabs"))
        try:
            clients = [FakeViserClient(wb.url) for _ in range(n_tabs)]
            tabs = wb.app.wait_for_clients(n_tabs, timeout=60)
            for i, tab in enumerate(tabs):
                tab.ctl.set_annotator(f"tab{i}")
            for c in clients:
                c.wait_for(lambda t: t.has_html('id="verdict"'), "the tab to build")
            for _ in range(saves_per_tab):
                for c in clients:
                    c.set_value("Suggest", True, "GuiButtonMessage")
                    c.set_value("Submit golden", True, "GuiButtonMessage")
            for c in clients:
                c.wait_for(
                    lambda t: t.count("Saved as golden") + t.count("Already saved") >= saves_per_tab,
                    "the saves",
                    timeout=120,
                )
            said = sum(c.count("Saved as golden") for c in clients)
            for c in clients:
                c.close()
        finally:
            wb.stop()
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
    if args.json:
        args.json.write_text(json.dumps({"sigkill": kills, "tabs": tabs}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
