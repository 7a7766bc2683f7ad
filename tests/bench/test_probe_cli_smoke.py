"""Smoke run of ``bench/probe_cli.py --quick``: every value option of every command, bad paths and bytes.

Asserts outcomes only (0 tracebacks; every command the parser has was probed, the workbench's
and ``reproduce`` included); the seconds it prints are for the README, never asserted.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench


@pytest.mark.slow
def test_quick_cli_sweep_finds_no_traceback(tmp_path: Path) -> None:
    probe = load_bench("probe_cli")
    out = tmp_path / "probe_cli.json"
    assert probe.main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    from safenet_core.cli import build_parser

    commands = {" ".join(o.command) for o in probe.value_options(build_parser())}
    assert set(report["tallies"]) == commands
    assert {"workbench", "reproduce", "evaluate", "train sft"} <= commands
    for name, t in report["tallies"].items():
        assert t["tried"] == t["options"] * len(probe.QUICK_VALUES) > 0, name
        assert t["tracebacks"] == [], (name, t["tracebacks"][:3])
        assert t["clean"] + t["ran"] == t["tried"], name
    assert report["total"]["tracebacks"] == 0


def test_an_exception_that_ends_a_thread_counts_as_a_traceback(monkeypatch: pytest.MonkeyPatch) -> None:
    """The sweep once passed ``workbench --host <70 letters>``: viser's server thread died with a
    traceback and the command then waited, which the sweep took for a server running."""
    probe = load_bench("probe_cli")

    def dies_in_a_thread(argv: list[str]) -> int:
        import threading

        t = threading.Thread(target=lambda: 1 / 0, name="server")
        t.start()
        t.join()
        return 0

    monkeypatch.setattr(probe, "safenet", dies_in_a_thread)
    outcome, detail = probe.run_one(["anything"], 5.0)
    assert outcome == "traceback" and detail.startswith("in server: ZeroDivisionError"), detail
    monkeypatch.setattr(probe, "safenet", lambda argv: 0)
    assert probe.run_one(["anything"], 5.0)[0] == "ran"  # the hook was put back: nothing left over
