"""Smoke run of ``bench/bench_grpo.py --quick``: it finishes and reports every number."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_grpo.py"

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_quick_run_reports_throughput_and_the_reward_share(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("trl")
    spec = importlib.util.spec_from_file_location("bench_grpo", BENCH)
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    out = tmp_path / "b.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["steps"] == 2 and r["prompts_per_step"] == 2 and r["answers_per_step"] == 8
    assert r["prompts_per_s"] > 0 and r["answers_per_s"] > 0 and r["tokens_per_s"] > 0
    assert 0 < r["reward_share"] < 1 and r["reward_share_if_all_valid"] > 0
    sc = r["scoring"]
    assert sc["answers"] == 8 * 4 and 0 < sc["safe_fraction"] < 1
    assert all(
        sc[f"{k}_answers_per_s"] > 0 for k in ("batched_strict", "batched_lenient", "per_answer_lenient")
    )
    printed = capsys.readouterr().out
    assert "| prompts/s |" in printed and "| per answer lenient |" in printed
