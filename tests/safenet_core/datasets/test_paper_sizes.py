"""Builds at the paper's sizes, and determinism across processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from safenet_core.datasets import build
from safenet_core.datasets.blockworld import BlockWorldDataConfig
from safenet_core.tasks.blockworld import BLOCKWORLD

_BUILD = (
    "import sys\n"
    "from safenet_core.datasets import BlockWorldDataConfig, PathDataConfig, build\n"
    "from safenet_core.tasks.blockworld import BLOCKWORLD\n"
    "from safenet_core.tasks.pathplanning import PATHPLANNING\n"
    "build(BLOCKWORLD, BlockWorldDataConfig(seed=3, n_sft=6, n_dpo=6, n_test=6), sys.argv[1] + '/bw')\n"
    "build(PATHPLANNING, PathDataConfig(seed=3, n_sft=6, n_dpo=6, n_test=3), sys.argv[1] + '/pp')\n"
)


def test_same_bytes_under_different_hash_seeds(tmp_path: Path) -> None:
    hashes = []
    for hash_seed in ("1", "2"):
        out = tmp_path / hash_seed
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        subprocess.run([sys.executable, "-c", _BUILD, str(out)], check=True, env=env)
        hashes.append([json.loads((out / t / "manifest.json").read_text())["files"] for t in ("bw", "pp")])
    assert hashes[0] == hashes[1]


@pytest.mark.slow
def test_blockworld_at_paper_size_matches_the_papers_counts(tmp_path: Path) -> None:
    manifest = build(BLOCKWORLD, BlockWorldDataConfig(), tmp_path)
    counts = manifest["counts"]
    assert counts["sft"]["environments"] == 512 and counts["test"]["environments"] == 512
    assert counts["dpo"]["environments"] == 2047
    # The paper: 5,102 SFT rows, 21,354 DPO trajectories, 85,439 pairs.
    assert abs(counts["sft"]["rows"] - 5102) / 5102 < 0.1
    assert abs(sum(counts["dpo"]["trajectories"].values()) - 21354) / 21354 < 0.05
    assert abs(counts["dpo"]["rows"] - 85439) / 85439 < 0.05
