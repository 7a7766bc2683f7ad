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


def test_child_processes_import_the_core_that_pythonpath_names_not_the_current_folder(tmp_path: Path) -> None:
    """Started from a checkout, ``python -c`` imported that checkout's core whatever PYTHONPATH
    said: a comparison of two codes measured one of them twice."""
    import subprocess

    (tmp_path / "safenet_core").mkdir()
    (tmp_path / "safenet_core" / "__init__.py").write_text("")
    code = "import safenet_core, pathlib; print(pathlib.Path(safenet_core.__file__).parent)"
    bench = load_bench("bench_sessions")
    out = subprocess.run(
        [*bench._PYTHON, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert Path(out.stdout.strip()) != tmp_path / "safenet_core"
