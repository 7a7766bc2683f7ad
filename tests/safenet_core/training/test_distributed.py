"""Training in several processes: the launcher environment, and torch DDP over gloo on this CPU."""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.training.distributed import check_launch, is_main_process, world_size


def test_world_size_and_rank_from_the_launcher() -> None:
    assert world_size({}) == 1 and is_main_process({})
    assert world_size({"WORLD_SIZE": "2", "RANK": "1"}) == 2
    assert not is_main_process({"WORLD_SIZE": "2", "RANK": "1"})
    assert is_main_process({"WORLD_SIZE": "2", "RANK": "0"})
    assert world_size({"OMPI_COMM_WORLD_SIZE": "4"}) == 4


def test_accelerate_cpu_launch_that_started_one_process_is_refused() -> None:
    # What `accelerate launch --cpu --num_processes 2` hands its single process.
    env = {"ACCELERATE_USE_CPU": "True", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "29500"}
    with pytest.raises(ConfigError, match="--multi_gpu --num_processes N"):
        check_launch(env)
    check_launch({"ACCELERATE_USE_CPU": "True"})  # --cpu with one process: fine
    check_launch({**env, "WORLD_SIZE": "2"})  # mpirun / torchrun started them all: fine
    check_launch({})


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _compact_data(tmp: Path) -> tuple[Path, Path]:
    from safenet_core.cli import main
    from safenet_core.training.compact import convert_dataset

    assert main(["model", "init", "--preset", "micro", "--out", str(tmp / "micro")]) == 0
    args = ["data", "build", "--task", "blockworld", "--out", str(tmp / "raw")]
    assert main([*args, "--n-sft", "8", "--n-dpo", "4", "--n-test", "4"]) == 0
    convert_dataset(tmp / "raw", tmp / "data")
    return tmp / "data" / "sft.jsonl", tmp / "micro"


@pytest.mark.train
@pytest.mark.slow
def test_two_process_ddp_on_cpu_trains_one_run(tmp_path: Path) -> None:
    accelerate = shutil.which("accelerate", path=str(Path(sys.executable).parent))
    assert accelerate, "accelerate's launcher is part of the train extra"
    data, model = _compact_data(tmp_path)
    train = ["-m", "safenet_core", "train", "sft", "--data", str(data), "--model", str(model)]
    train += ["--max-steps", "3", "--batch-size", "4", "--grad-accum", "1", "--logging-steps", "1"]
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", "CI": ""}

    def run(launcher: list[str], out: Path) -> dict:
        r = subprocess.run(
            [*launcher, *train, "--out", str(out)], env=env, capture_output=True, text=True, timeout=240
        )
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert r.stdout.count("sft done") == 1, r.stdout  # only the main process reports
        return json.loads((out / "summary.json").read_text())

    one = run([sys.executable], tmp_path / "one")
    two = run(
        [
            accelerate,
            "launch",
            "--multi_gpu",
            "--num_processes",
            "2",
            "--main_process_port",
            str(_free_port()),
        ],
        tmp_path / "two",
    )
    assert one["world_size"] == 1 and two["world_size"] == 2
    # Each of the two processes takes its own batch of 4 from its half of the rows: an epoch is
    # half as many steps.
    rows = one["train_rows"]
    assert two["train_rows"] == rows
    assert one["epochs"] == pytest.approx(3 / math.ceil(rows / 4))
    assert two["epochs"] == pytest.approx(3 / math.ceil(rows / 2 / 4))
    assert (tmp_path / "two" / "adapter_model.safetensors").is_file()
    cpu = subprocess.run(
        [accelerate, "launch", "--cpu", "--num_processes", "2", *train, "--out", str(tmp_path / "cpu")],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    # accelerate turns the child's exit status 2 into its own failure
    assert (
        cpu.returncode != 0
        and "error: `accelerate launch --cpu --num_processes N` started one process" in cpu.stderr
    ), cpu.stderr[-2000:]


@pytest.mark.train
@pytest.mark.slow
def test_two_process_grpo_on_cpu_writes_one_run(tmp_path: Path) -> None:
    accelerate = shutil.which("accelerate", path=str(Path(sys.executable).parent))
    assert accelerate
    data, model = _compact_data(tmp_path)
    out = tmp_path / "grpo"
    args = ["-m", "safenet_core", "train", "grpo", "--data", str(data), "--model", str(model)]
    args += ["--out", str(out), "--max-steps", "2", "--batch-size", "4", "--grad-accum", "1"]
    args += ["--num-generations", "4", "--logging-steps", "1", "--max-completion-length", "24"]
    env = {**os.environ, "OMP_WAIT_POLICY": "PASSIVE", "OMP_NUM_THREADS": "1", "CI": ""}
    launch = [accelerate, "launch", "--multi_gpu", "--num_processes", "2"]
    launch += ["--main_process_port", str(_free_port())]
    r = subprocess.run([*launch, *args], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    # Only the main process reports and writes: one "grpo done", one summary with both processes.
    assert r.stdout.count("grpo done") == 1, r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 2
    assert (out / "adapter_model.safetensors").is_file()
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    # One writer, and one distributed run: each step logged once (two independent runs that each
    # believed they were rank 0 wrote every step twice).
    assert [r["step"] for r in rows if "reward" in r] == [1, 2]
