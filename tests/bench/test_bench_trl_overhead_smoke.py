"""Smoke run of ``bench/bench_trl_overhead.py --quick``: both trainers run and the ratios are reported."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_trl_overhead.py"

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_quick_run_compares_safenet_with_plain_trl(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = importlib.util.spec_from_file_location("bench_trl_overhead", BENCH)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "b.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    for kind in ("sft", "dpo"):
        ours, trl = r[kind]["safenet_tokens_per_s"], r[kind]["trl_tokens_per_s"]
        assert ours > 0 and trl > 0
        assert r[kind]["ratio"] == pytest.approx(ours / trl, rel=0.01)
    assert "safenet tokens/s" in capsys.readouterr().out
