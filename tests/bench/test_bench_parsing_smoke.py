"""Smoke run of ``bench/bench_parsing.py --quick``: it finishes, exits 0 and reports every shape."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench


def test_quick_run_reports_every_shape_and_length(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bench = load_bench("bench_parsing")
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    shapes = {r["shape"] for r in report["rows"]}
    assert shapes == set(bench.SHAPES)
    assert len(report["rows"]) == 2 * len(bench.SHAPES)
    assert all(r["tag_ms"] >= 0 and r["classify_ms"] > 0 for r in report["rows"])
    assert {g["shape"] for g in report["growth"]} == shapes
    assert [p["spaces"] for p in report["peer"]] == [1000, 2000, 4000]
    printed = capsys.readouterr().out
    assert "PASS" in printed or "FAIL" in printed


def test_every_shape_is_the_length_it_claims() -> None:
    bench = load_bench("bench_parsing")
    for name, (make, _task) in bench.SHAPES.items():
        assert 0.9 * 4096 <= len(make(4096)) <= 1.25 * 4096, name
