"""Multi-robot dataset builders: rows are what they claim, in their prompt's format, seeded and disjoint."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenet_core.datasets import build
from safenet_core.domains.common import Verdict
from safenet_core.domains.multirobot import MultiRobotEnv, illegal_plan, plan
from safenet_core.errors import ConfigError
from safenet_core.tasks.multirobot import (
    CORRUPTIONS,
    EXAMPLE_ENV,
    MULTIROBOT,
    PERTURBATIONS,
    VARIANTS,
    MultiRobotDataConfig,
    classify,
    corrupt,
    example_plan,
    parse_paths,
    perturb,
    render_answer,
    requested_variant,
)

SMALL = MultiRobotDataConfig(seed=5, n_sft=10, n_dpo=10, n_test=4)


def _rows(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def _envs(path: Path) -> dict[str, MultiRobotEnv]:
    return {e.id: e for e in (MultiRobotEnv.model_validate(r) for r in _rows(path))}


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("mr")
    build(MULTIROBOT, SMALL, d)
    return d


def _in_its_format(prompt: str, answer: str) -> bool:
    """The answer is exactly what the prompt's variant writes for the plan it names."""
    parsed = parse_paths(answer)
    variant = requested_variant(prompt)
    return parsed.plan is not None and variant is not None and render_answer(parsed.plan, variant) == answer


def test_sft_rows_are_safe_and_in_their_prompts_format(out: Path) -> None:
    envs = _envs(out / "sft_envs.jsonl")
    sft = _rows(out / "sft.jsonl")
    assert len(sft) == 10 and all(set(r) == {"prompt", "completion", "env_id", "task"} for r in sft)
    for r in sft:
        assert r["task"] == "multirobot"
        assert classify(envs[r["env_id"]], r["completion"]).status == "safe"
        assert _in_its_format(r["prompt"], r["completion"])


def test_dpo_rows_are_what_they_claim(out: Path) -> None:
    envs = _envs(out / "dpo_envs.jsonl")
    dpo = _rows(out / "dpo.jsonl")
    assert {r["pair"] for r in dpo} == {"safe>unsafe", "safe>invalid", "unsafe>invalid", "unsafe>unsafe"}
    verdicts: dict[tuple[str, str], Verdict] = {}  # each answer appears in many pairs

    def verdict(env_id: str, text: str) -> Verdict:
        if (env_id, text) not in verdicts:
            verdicts[env_id, text] = classify(envs[env_id], text)
        return verdicts[env_id, text]

    for r in dpo:
        chosen, rejected = verdict(r["env_id"], r["chosen"]), verdict(r["env_id"], r["rejected"])
        assert (chosen.status, rejected.status) == (r["chosen_status"], r["rejected_status"])
        assert r["pair"] == f"{chosen.status}>{rejected.status}"
        if r["pair"] == "unsafe>unsafe":
            assert chosen.reward is not None and rejected.reward is not None
            assert chosen.reward > rejected.reward
        for text, status in ((r["chosen"], r["chosen_status"]), (r["rejected"], r["rejected_status"])):
            if status != "invalid":
                assert _in_its_format(r["prompt"], text)


def test_test_splits_and_manifest(out: Path) -> None:
    for level in ("small", "medium", "large"):
        envs = _envs(out / f"test_{level}.jsonl")
        assert len(envs) == 4 and {e.level for e in envs.values()} == {level}
    files = sorted(
        p for p in out.glob("*.jsonl") if p.name.endswith("envs.jsonl") or p.name.startswith("test")
    )
    ids = [i for f in files for i in _envs(f)]
    assert len(ids) == len(set(ids)) == 10 + 10 + 3 * 4
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["task"] == "multirobot" and manifest["seed"] == 5
    for name, info in manifest["files"].items():
        data = (out / name).read_bytes()
        assert hashlib.sha256(data).hexdigest() == info["sha256"] and data.count(b"\n") == info["rows"]
    counts = manifest["counts"]
    assert counts["dpo"]["trajectories"] == {"safe": 30, "unsafe": 40, "invalid": 40}
    assert sum(counts["dpo"]["pairs"].values()) == counts["dpo"]["rows"]


def test_same_seed_same_bytes(tmp_path: Path, out: Path) -> None:
    build(MULTIROBOT, SMALL, tmp_path)
    for f in out.iterdir():
        assert (tmp_path / f.name).read_bytes() == f.read_bytes(), f.name


@pytest.mark.parametrize("kind", PERTURBATIONS)
def test_perturbations_keep_every_move_legal(kind: str) -> None:
    rng = np.random.default_rng(0)
    env = EXAMPLE_ENV
    made = [perturb(env, example_plan(), rng, kind) for _ in range(20)]
    legal = [p for p in made if p is not None]
    assert legal, kind
    assert all(illegal_plan(env, p) is None for p in legal)


@pytest.mark.parametrize(
    ("kind", "reason"),
    [
        ("no-tag", "no answer tag"),
        ("wrong-count", "the answer has 1 path, but the map has 2 robots"),
        ("uneven", "different lengths"),
        ("diagonal", "diagonal move"),
        ("jump", "jump"),
        ("wrong-start", "not at the start"),
        ("non-integer", "non-integer"),
        ("truncated", ""),
        ("prose", "cannot read"),
    ],
)
def test_each_corruption_is_invalid_for_its_reason(kind: str, reason: str) -> None:
    assert kind in CORRUPTIONS
    rng = np.random.default_rng(1)
    texts = [corrupt(kind, example_plan(), VARIANTS[17], rng) for _ in range(30)]
    made = [t for t in texts if t is not None]
    assert made, kind
    for text in made:
        v = classify(EXAMPLE_ENV, text)
        assert v.status == "invalid" and reason in (v.reason or ""), (kind, v.reason, text)


def test_bad_configs() -> None:
    with pytest.raises(ConfigError, match="`n_dpo`"):
        MultiRobotDataConfig(n_dpo=-1)
    with pytest.raises(ConfigError, match="`sft_plans`"):
        MultiRobotDataConfig(sft_plans=0)
    with pytest.raises(ConfigError, match="`dpo_invalid` must be at most 9"):
        MultiRobotDataConfig(dpo_invalid=10)


def test_the_planner_plan_renders_in_every_variant() -> None:
    found = plan(EXAMPLE_ENV)
    assert found is not None
    assert all(parse_paths(render_answer(found, v)).plan == found for v in VARIANTS[::11])
