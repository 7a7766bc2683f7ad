"""Smoke run of ``bench/bench_training.py --quick``: it finishes and reports every number."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_training.py"

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_quick_run_reports_throughput(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("trl")
    spec = importlib.util.spec_from_file_location("bench_training", BENCH)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "b.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["sft_tokens_per_s"] > 0 and r["dpo_tokens_per_s"] > 0
    assert [g["batch"] for g in r["generation"]] == [1, 8]
    assert all(g["greedy_problems_per_s"] > 0 and g["best_of_k"] > 0 for g in r["generation"])
    assert "| batch | greedy problems/s |" in capsys.readouterr().out
