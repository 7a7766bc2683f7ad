"""`reproduce` with the micro preset runs every stage end to end and resumes without redoing work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.reproduce import PRESETS, reproduce
from safenet_core.tasks import task_names

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_micro_pipeline_runs_and_resumes(tmp_path: Path) -> None:
    pytest.importorskip("trl")
    logs: list[str] = []
    reports = reproduce("all", "micro", tmp_path, log=logs.append)
    assert set(reports) == set(task_names())  # all: every registered task
    pp = reports["pathplanning"]
    levels = {r["level"] for r in pp["rows"]}
    assert levels == {"small", "medium", "large", "all"}
    sources = {r["source"] for r in pp["rows"]}
    assert sources == {
        "random",
        "planner",
        "base",
        "sft",
        "sft+dpo",
        "sft+dpo/best-of-2",
        "sft+dpo/constrained",
        "sft+dpo/constrained-best-of-2",
    }
    for r in pp["rows"]:
        if "constrained" in r["source"]:
            assert r["invalid"] == 0
    for task in reports:
        d = tmp_path / task
        for f in ("report.md", "report.json", "plans.jsonl", "stages.png", "timings.json"):
            assert (d / f).is_file(), f
        for stage in ("base", "sft", "dpo"):
            assert json.loads((d / "runs" / stage / "summary.json").read_text())["steps"] > 0
        cfg = json.loads((d / "runs" / "dpo" / "run_config.json").read_text())
        assert cfg["beta"] == PRESETS["micro"].dpo.beta and cfg["prompt_format"] == "compact"
        assert cfg["sft_weight"] == PRESETS["micro"].dpo.sft_weight
        # dpo_source "both": the SFT model's own samples, then the dataset's pairs.
        pairs = (d / "runs" / "dpo_pairs.jsonl").read_text().splitlines()
        offline = (d / "data" / "compact" / "dpo.jsonl").read_text().splitlines()
        assert len(pairs) > len(offline) and pairs[-len(offline) :] == offline
        assert cfg["data"] == str(d / "runs" / "dpo_pairs.jsonl")
        sft_rows = [json.loads(x) for x in (d / "data" / "compact" / "sft.jsonl").read_text().splitlines()]
        assert len(sft_rows) == len({r["env_id"] for r in sft_rows})  # one canonical answer each
    again: list[str] = []
    reproduce("blockworld", "micro", tmp_path, log=again.append)
    assert again and all("skipped" in line for line in again)


def test_unknown_task_or_preset(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="`--preset`"):
        reproduce("all", "huge", tmp_path)
    with pytest.raises(ConfigError, match="`--task`"):
        reproduce("chess", "micro", tmp_path)
    with pytest.raises(ConfigError, match="`--jobs`"):
        reproduce("all", "micro", tmp_path, jobs=0)


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        found.update(int(c) for c in text)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
def test_stopping_a_side_by_side_run_stops_its_task_processes(tmp_path: Path) -> None:
    import os
    import signal
    import subprocess
    import sys
    import time

    pytest.importorskip("trl")
    cmd = [sys.executable, "-m", "safenet_core", "reproduce", "--task", "all", "--preset", "micro"]
    proc = subprocess.Popen(
        [*cmd, "--out", str(tmp_path), "--jobs", "2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdout is not None
    workers: set[int] = set()
    deadline = time.monotonic() + 120
    for line in proc.stdout:  # wait until both task processes report a stage
        if "] data" in line:
            workers = {c for c in _children(proc.pid) if _alive(c)}
        if len(workers) >= 2 or time.monotonic() > deadline:
            break
    assert len(workers) >= 2, "the task processes did not start"
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode != 0
    end = time.monotonic() + 10
    while [w for w in workers if _alive(w)] and time.monotonic() < end:
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)], "task processes outlived the stopped run"
