"""Smoke run of ``bench/bench_workbench.py --quick``: it finishes, exits 0 and prints both environments."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

pytest.importorskip("viser", reason="the gui extra (viser) is not installed")

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_workbench.py"


@pytest.mark.gui
def test_quick_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("bench_workbench", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    out = tmp_path / "r.json"
    assert module.main(["--quick", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "blockworld 9 blocks" in printed and "40 steps" in printed
    edits = json.loads(out.read_text())["edits"]
    assert all(row["edit_median"] > 0 for row in edits.values())
