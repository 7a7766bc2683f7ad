"""Smoke run of ``bench/gpu_check.py --cpu``: the device check's stages run here, so the script
that waits for a GPU machine does not rot between the days one is lent."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bench_support import load_bench

pytestmark = [pytest.mark.train, pytest.mark.slow]


def test_the_device_check_runs_every_stage_without_cuda(tmp_path: Path) -> None:
    pytest.importorskip("trl")
    check = load_bench("gpu_check")
    assert check.main(["--cpu", "--out", str(tmp_path), "--steps", "2", "--problems", "2"]) == 0
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    states = {row["check"]: row["state"] for row in report["checks"]}
    cuda_only = ("cuda", "sft 4bit", "sft 8bit-adamw", "sft bf16", "dpo 4bit", "dpo 8bit-adamw", "dpo bf16")
    assert {name: states[name] for name in cuda_only} == dict.fromkeys(cuda_only, "skip")
    assert {name: states[name] for name in ("sft", "dpo", "shielded")} == dict.fromkeys(
        ("sft", "dpo", "shielded"), "pass"
    )
    assert set(report["stages"]) == {"setup", "sft", "dpo", "evaluate"}
    assert len(report["stages"]["sft"]["losses"]) >= 1


def test_without_cuda_and_without_cpu_it_fails_in_one_line(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    check = load_bench("gpu_check")
    assert check.main(["--out", str(tmp_path)]) == 1
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert report["checks"] == [
        {
            "check": "cuda",
            "state": "fail",
            "detail": "torch sees no GPU (run with --cpu for a smoke run without one)",
        }
    ]
