"""Smoke run of ``bench/bench_sessions.py``: a small log opens, then opens again from the cache."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench


@pytest.mark.slow
def test_a_small_log_reopens_without_a_recheck(tmp_path: Path) -> None:
    out = tmp_path / "sessions.json"
    assert load_bench("bench_sessions").main(["--sizes", "100", "--json", str(out)]) == 0
    (row,) = json.loads(out.read_text())
    first, *cached = row["opens"]
    assert row["records"] == 100 and first["records"] == 100 and first["rechecked"] == 100
    assert all(o["records"] == 100 and o["rechecked"] == 0 for o in cached)


@pytest.mark.slow
def test_the_export_is_timed_in_one_process_and_over_the_cores(tmp_path: Path) -> None:
    out = tmp_path / "sessions.json"
    assert (
        load_bench("bench_sessions").main(["--sizes", "50", "--opens", "2", "--export", "--json", str(out)])
        == 0
    )
    (row,) = json.loads(out.read_text())
    assert row["export_s"] > 0 and row["export_parallel_s"] > 0 and row["export_identical"] is True
    assert row["export_workers"] >= 1
    # The CPU of the parent (which writes the files) and of its workers, for each way.
    assert row["export_parent_cpu_s"] > 0 and row["export_parallel_parent_cpu_s"] > 0
    assert row["export_parallel_workers_cpu_s"] >= 0
