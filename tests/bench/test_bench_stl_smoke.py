"""Smoke run of ``bench/bench_stl.py --quick``: it finishes, exits 0 and RTAMT agrees with us on
every workload, the arithmetic-term one included."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_stl.py"

pytest.importorskip("rtamt")
pytest.importorskip("argus")
pytest.importorskip("banquo")


def _load() -> ModuleType:
    sys.path.insert(0, str(BENCH.parent))  # bench_stl imports peers_stl from beside it
    try:
        spec = importlib.util.spec_from_file_location("bench_stl", BENCH)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up while the class is built
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH.parent))


def test_quick_run_exits_zero_and_rtamt_agrees_on_every_trace(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bench = _load()
    out = tmp_path / "bench.json"
    assert bench.main(["--quick", "--json", str(out)]) == 0

    report = json.loads(out.read_text())
    assert {w["name"] for w in report["workloads"]} == {"path planning", "block world", "two robots"}
    for workload in report["workloads"]:
        rows = {r["tool"]: r for r in workload["rows"]}
        rtamt = rows["RTAMT"]
        assert rtamt["traces"] > 0
        assert rtamt["agree"] == rtamt["traces"], workload["name"]
        # banquo runs on exact rewrites (equality as two inequalities, until as (φ ∨ ψ) U ψ), and
        # is skipped where the translation has no linear predicate for an atom (abs terms).
        if workload["name"] == "two robots":
            assert "banquo" not in rows
        else:
            assert rows["banquo"]["agree"] == rows["banquo"]["traces"], workload["name"]
        assert all(r["traces_per_s"] > 0 for r in workload["rows"])
    assert [g["length"] for g in report["growth"]] == [40, 400]

    printed = capsys.readouterr().out
    assert "| workload | tool |" in printed  # the Markdown table
    assert "PASS" in printed or "FAIL" in printed
