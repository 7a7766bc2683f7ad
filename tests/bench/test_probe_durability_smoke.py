"""Smoke run of ``bench/probe_durability.py``: one SIGKILL round and two tabs lose and mix nothing."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")


@pytest.mark.slow
@pytest.mark.gui
def test_a_kill_round_and_two_tabs_lose_and_mix_nothing(tmp_path: Path) -> None:
    out = tmp_path / "probe.json"
    assert (
        load_bench("probe_durability").main(
            ["--rounds", "1", "--tabs", "2", "--saves", "3", "--json", str(out)]
        )
        == 0
    )
    report = json.loads(out.read_text())
    kills, tabs = report["sigkill"], report["tabs"]
    assert kills["confirmed"] > 0 and kills["lost"] == 0 and kills["recovered"] >= kills["confirmed"]
    assert tabs["confirmed"] == tabs["lines"] == 6 and tabs["interleaved"] == tabs["duplicates"] == 0
