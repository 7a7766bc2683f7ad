"""Rows packed in one process (a worker's) and written in another are the rows written directly."""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from safenet_core.datasets.common import DatasetWriter, RowBuffer, Trajectory
from safenet_core.tasks import get_task


def _rows(w: DatasetWriter | RowBuffer, env: Any, text: str) -> None:
    w.add_env("sft", env)
    prompt = w.prompt(text)
    w.add_sft(env.id, prompt, "<answer>[A, B]</answer>")
    w.add_sft(env.id, prompt, "<answer>[B, A]</answer>  ünïcode")
    w.add_env("dpo", env)
    w.add_dpo(
        env.id,
        prompt,
        [
            Trajectory("<answer>[A, B]</answer>", "safe", 2.0, "golden", provenance={"kind": "hand"}),
            Trajectory("<answer>[B, A]</answer>", "unsafe", 0.5, "swap"),
            Trajectory("<answer>[A]", "invalid", None, "truncated"),
        ],
    )


def test_packed_rows_write_the_same_files_and_manifest(tmp_path: Path) -> None:
    task = get_task("blockworld")
    rng = np.random.default_rng(0)
    envs = [task.generate(rng, task.levels[0]) for _ in range(3)]
    direct, packed = tmp_path / "direct", tmp_path / "packed"
    direct.mkdir(), packed.mkdir()
    a = DatasetWriter(direct, "blockworld", (), chat=True)
    b = DatasetWriter(packed, "blockworld", (), chat=True)
    for i, env in enumerate(envs):
        _rows(a, env, f"prompt {i}")
        buf = RowBuffer("blockworld", (), chat=True)
        _rows(buf, env, f"prompt {i}")
        b.add_packed(pickle.loads(pickle.dumps(buf.pack())))  # as it crosses to the parent process
    ma = a.finish(seed=0, parameters={})
    mb = b.finish(seed=0, parameters={})
    assert ma == mb
    assert ma["counts"]["dpo"]["rows"] == 3 * 3 and ma["counts"]["sft"]["rows"] == 3 * 2
    for name in ("sft.jsonl", "dpo.jsonl", "sft_envs.jsonl", "dpo_envs.jsonl", "manifest.json"):
        assert (direct / name).read_bytes() == (packed / name).read_bytes(), name
    # An environment in two splits is one line in each file (dumped once, written twice).
    assert (direct / "sft_envs.jsonl").read_text().splitlines() == (
        direct / "dpo_envs.jsonl"
    ).read_text().splitlines()
