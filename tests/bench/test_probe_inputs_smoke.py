"""Smoke run of ``bench/probe_inputs.py --quick``: every hostile input ends in a clean error or a result.

This asserts outcomes only (no traceback, no hang, nothing written by an empty ``--out``);
the stall times it prints are for the README, never asserted.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench


@pytest.mark.slow
def test_quick_probe_finds_no_traceback_and_no_hang(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    probe = load_bench("probe_inputs")
    out = tmp_path / "probe.json"
    assert probe.main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert set(report["tallies"]) == {"stl parse", "stl check", "plans solve/score", "data build"}
    for name, t in report["tallies"].items():
        assert t["tried"] > 0, name
        assert t["tracebacks"] == [], (name, t["tracebacks"][:3])
        assert t["hangs"] == [], (name, t["hangs"])
        assert t["clean"] + t["accepted"] == t["tried"], name
    assert report["unknown_rows"]["outcome"] == "clean"
    assert "300,000 of 300,000 answers" in report["unknown_rows"]["message"]
    assert "PASS nothing written into the current folder" in capsys.readouterr().out
