"""Smoke run of ``bench/bench_shield.py --quick``: it finishes and reports every decode of every task."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_quick_run_reports_every_decode(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("transformers")
    bench = load_bench("bench_shield")
    out = tmp_path / "b.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    got = [(row["task"], row["decode"]) for row in r["rows"]]
    assert got == [(t, d) for t in ("blockworld", "pathplanning") for d in bench.DECODES]
    assert all(row["problems_per_s"] > 0 and row["problems"] == 8 for row in r["rows"])
    for row in r["rows"]:
        if row["decode"] == "shielded":
            assert row["safe_rate"] == 1.0 and 0 <= row["intervention_rate"] <= 1
        else:
            assert row["intervention_rate"] is None
        if row["decode"] == "greedy":
            assert row["problems_vs_greedy"] == 1.0 and row["mask_ms_per_token"] == 0
        else:  # masked: the mask cost something, and the character cap of evaluate cuts nothing
            assert row["mask_ms_per_token"] > 0 and row["time_per_token_vs_greedy"] > 0 and row["cut"] == 0
    assert r["vocabulary"]["tokens"] > 1000 and r["vocabulary"]["trie_build_s"] > 0
    printed = capsys.readouterr().out
    assert (
        "| task | decode | problems/s | × greedy | ms/token |" in printed
        and "prefix tree built in" in printed
    )
