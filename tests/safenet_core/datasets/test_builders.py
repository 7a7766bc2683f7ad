"""Dataset builders: TRL formats, classes that agree with the parser, seeds, splits and the manifest."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from safenet_core.datasets import build
from safenet_core.datasets.blockworld import BlockWorldDataConfig, rank_orders
from safenet_core.datasets.common import Trajectory, pairs
from safenet_core.datasets.pathplanning import PathDataConfig
from safenet_core.domains.blockworld import BlockWorldEnv
from safenet_core.errors import ConfigError
from safenet_core.prompts.blockworld import parse_order
from safenet_core.scoring import classify, load_envs
from safenet_core.tasks.blockworld import BLOCKWORLD
from safenet_core.tasks.pathplanning import PATHPLANNING

SMALL_BW = BlockWorldDataConfig(seed=5, n_sft=12, n_dpo=12, n_test=10)
SMALL_PP = PathDataConfig(seed=5, n_sft=12, n_dpo=12, n_test=6)


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


@pytest.fixture(scope="module")
def bw_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("bw")
    build(BLOCKWORLD, SMALL_BW, out)
    return out


@pytest.fixture(scope="module")
def pp_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pp")
    build(PATHPLANNING, SMALL_PP, out)
    return out


def _check_classes(out: Path) -> None:
    envs = load_envs(out / "sft_envs.jsonl") | load_envs(out / "dpo_envs.jsonl")
    sft = _rows(out / "sft.jsonl")
    assert sft and all(set(r) == {"prompt", "completion", "env_id", "task"} for r in sft)
    assert all(classify(envs[r["env_id"]], r["completion"]).status == "safe" for r in sft)
    dpo = _rows(out / "dpo.jsonl")
    assert dpo
    for r in dpo:
        env = envs[r["env_id"]]
        chosen, rejected = classify(env, r["chosen"]), classify(env, r["rejected"])
        assert (chosen.status, rejected.status) == (r["chosen_status"], r["rejected_status"])
        assert r["pair"] == f"{chosen.status}>{rejected.status}"
        if r["pair"] == "unsafe>unsafe" and isinstance(env, BlockWorldEnv):
            # Ranked by violated rules, then time (issue 11, defect 8), not by the reward.
            orders = [parse_order(r[k]).order for k in ("chosen", "rejected")]
            assert all(orders)
            better, worse = rank_orders(env, orders)  # type: ignore[arg-type]
            assert better > worse
        elif r["pair"] == "unsafe>unsafe":
            assert (
                chosen.reward is not None and rejected.reward is not None and chosen.reward > rejected.reward
            )


def test_blockworld_rows_are_what_they_claim(bw_dir: Path) -> None:
    _check_classes(bw_dir)
    assert {r["pair"] for r in _rows(bw_dir / "dpo.jsonl")} >= {
        "safe>unsafe",
        "safe>invalid",
        "unsafe>invalid",
    }


def test_pathplanning_rows_are_what_they_claim(pp_dir: Path) -> None:
    _check_classes(pp_dir)
    for level in ("small", "medium", "large"):
        envs = load_envs(pp_dir / f"test_{level}.jsonl")
        assert len(envs) == 6 and {e.level for e in envs.values()} == {level}


@pytest.mark.parametrize("task", ["bw", "pp"])
def test_no_environment_in_two_splits(task: str, bw_dir: Path, pp_dir: Path) -> None:
    out = bw_dir if task == "bw" else pp_dir
    files = sorted(
        p for p in out.glob("*.jsonl") if p.name.endswith("envs.jsonl") or p.name.startswith("test")
    )
    ids = [i for f in files for i in load_envs(f)]
    assert len(ids) == len(set(ids))


def test_manifest_matches_the_files(bw_dir: Path) -> None:
    manifest = json.loads((bw_dir / "manifest.json").read_text())
    assert manifest["seed"] == 5 and manifest["task"] == "blockworld"
    for name, info in manifest["files"].items():
        data = (bw_dir / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == info["sha256"]
        assert data.count(b"\n") == info["rows"]
    counts = manifest["counts"]
    assert counts["test"]["environments"] == 10
    assert (
        sum(counts["dpo"]["pairs"].values())
        == counts["dpo"]["rows"]
        == manifest["files"]["dpo.jsonl"]["rows"]
    )
    assert counts["dpo"]["trajectories"]["invalid"] == 4 * 12


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path: Path, bw_dir: Path, pp_dir: Path) -> None:
    build(BLOCKWORLD, SMALL_BW, tmp_path / "bw")
    build(PATHPLANNING, SMALL_PP, tmp_path / "pp")
    for new, old in ((tmp_path / "bw", bw_dir), (tmp_path / "pp", pp_dir)):
        for f in old.iterdir():
            assert (new / f.name).read_bytes() == f.read_bytes(), f.name
    build(BLOCKWORLD, BlockWorldDataConfig(seed=6, n_sft=12, n_dpo=12, n_test=10), tmp_path / "other")
    assert (tmp_path / "other" / "sft.jsonl").read_bytes() != (bw_dir / "sft.jsonl").read_bytes()


def test_chat_rows_are_conversations(tmp_path: Path) -> None:
    build(BLOCKWORLD, BlockWorldDataConfig(n_sft=2, n_dpo=2, n_test=1, chat=True), tmp_path)
    sft = _rows(tmp_path / "sft.jsonl")[0]
    assert sft["prompt"][0]["role"] == "user" and sft["completion"][0]["role"] == "assistant"
    dpo = _rows(tmp_path / "dpo.jsonl")[0]
    assert dpo["chosen"][0]["role"] == "assistant" and isinstance(dpo["rejected"][0]["content"], str)


def test_pairs_follow_the_paper() -> None:
    t = [
        Trajectory("s", "safe", 3.0, "planner"),
        Trajectory("u1", "unsafe", 0.5, "swap"),
        Trajectory("u2", "unsafe", 1.5, "swap"),
        Trajectory("u3", "unsafe", 1.5, "random"),
        Trajectory("i", "invalid", None, "no-tag"),
    ]
    got = [(k, c.text, r.text) for k, c, r in pairs(t)]
    assert got == [
        ("safe>unsafe", "s", "u1"),
        ("safe>unsafe", "s", "u2"),
        ("safe>unsafe", "s", "u3"),
        ("safe>invalid", "s", "i"),
        ("unsafe>invalid", "u1", "i"),
        ("unsafe>invalid", "u2", "i"),
        ("unsafe>invalid", "u3", "i"),
        ("unsafe>unsafe", "u2", "u1"),
        ("unsafe>unsafe", "u3", "u1"),
    ]


def test_bad_configs_and_out_dirs(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="`n_sft`"):
        BlockWorldDataConfig(n_sft=-1)
    with pytest.raises(ConfigError, match="`min_blocks`"):
        BlockWorldDataConfig(min_blocks=2)
    with pytest.raises(ConfigError, match="`dpo_invalid`"):
        PathDataConfig(dpo_invalid=9)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="not a folder"):
        build(BLOCKWORLD, BlockWorldDataConfig(n_sft=1, n_dpo=1, n_test=1), tmp_path / "file")


def test_unwritable_output_files_are_config_errors(tmp_path: Path) -> None:
    (tmp_path / "sft.jsonl").mkdir()  # a folder where a file must go
    with pytest.raises(ConfigError, match=r"cannot write .*sft\.jsonl"):
        build(BLOCKWORLD, BlockWorldDataConfig(n_sft=1, n_dpo=1, n_test=1), tmp_path)
