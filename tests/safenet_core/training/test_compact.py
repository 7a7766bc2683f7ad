"""The compact prompt format: answers read back by the domain parsers, datasets rewritten faithfully."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.evaluation.evaluate import oracle_answer, random_answer
from safenet_core.scoring import classify, load_envs
from safenet_core.tasks import get_task, task_of
from safenet_core.tasks.blockworld import block_rules
from safenet_core.training.compact import convert_dataset


def compact_prompt(env: object) -> str:
    return task_of(env).compact_prompt(env)


def canonical_plan(env: object) -> object:
    return task_of(env).canonical_plan(env)


def compact_answer(env: object, plan: object) -> str:
    return task_of(env).compact_answer(plan)


def test_compact_answers_classify_like_the_originals(bw_raw: Path, bw_compact: Path) -> None:
    envs = load_envs(bw_raw / "sft_envs.jsonl")
    raw = [json.loads(line) for line in (bw_raw / "sft.jsonl").read_text().splitlines()]
    new = [json.loads(line) for line in (bw_compact / "sft.jsonl").read_text().splitlines()]
    assert len(raw) == len(new)
    for a, b in zip(raw, new, strict=True):
        env = envs[a["env_id"]]
        assert b["prompt"] == compact_prompt(env)
        assert classify(env, a["completion"]) == classify(env, b["completion"])
        assert b["completion"].startswith("<steps>1")


def test_dpo_pairs_keep_their_order_of_preference(bw_raw: Path, bw_compact: Path) -> None:
    envs = {**load_envs(bw_raw / "dpo_envs.jsonl")}
    rank = {"safe": 2, "unsafe": 1, "invalid": 0}
    rows = [json.loads(line) for line in (bw_compact / "dpo.jsonl").read_text().splitlines()]
    assert 0 < len(rows) <= 24
    for r in rows:
        env = envs[r["env_id"]]
        c, j = classify(env, r["chosen"]), classify(env, r["rejected"])
        assert rank[c.status] >= rank[j.status]
        if c.status == j.status:
            assert (c.reward or 0) > (j.reward or 0)


def test_base_answers_are_well_formed_but_unchecked(bw_raw: Path, pp_raw: Path, bw_compact: Path) -> None:
    rows = [json.loads(line) for line in (bw_compact / "base.jsonl").read_text().splitlines()]
    envs = {**load_envs(bw_raw / "sft_envs.jsonl"), **load_envs(bw_raw / "dpo_envs.jsonl")}
    assert len(rows) == 2 * len(envs)
    assert all(classify(envs[r["env_id"]], r["completion"]).status != "invalid" for r in rows)
    rng = np.random.default_rng(0)
    for env in load_envs(pp_raw / "sft_envs.jsonl").values():
        for _ in range(5):
            assert classify(env, random_answer(env, rng)).status in ("safe", "unsafe")
        answer = oracle_answer(env)
        assert answer is not None and classify(env, answer).status == "safe"


def test_compact_answer_forms() -> None:
    blocks, paths = get_task("blockworld"), get_task("pathplanning")
    assert blocks.compact_answer(("D", "C", "a")) == "<steps>1D2C3a</steps><sequence>DCa</sequence>"
    assert paths.compact_answer(((0, 0), (1, 0))) == "<path>(0,0)(1,0)</path>"


def test_block_prompt_lists_every_rule_once_on_the_block_that_waits() -> None:
    c = bw.BlockConstraint
    env = bw.BlockWorldEnv(
        blocks=("A", "B", "C", "D"),
        constraints=(
            c(kind="equal", block="A", position=2),
            c(kind="below", block="B", other="C"),  # B below C: C waits for B
            c(kind="above", block="D", other="B"),  # D above B: D waits for B
            c(kind="greater", block="C", position=1),
            c(kind="unequal", block="B", position=3, other="C"),
            c(kind="less", block="D", position=4),
        ),
    )
    assert compact_prompt(env) == "<bag>A:=2;B:≠3;C:>B>1;D:>B<4;</bag>"
    assert sum(len(v) for v in block_rules(env).values()) == len(env.constraints)


def test_path_prompt_lists_obstacles_as_cells() -> None:
    env = pp.PathEnv(
        width=5, height=5, start=(0, 0), goal=(2, 0), obstacles=((1, 0),), t_min=4, t_g=6, lo=0, hi=6
    )
    prompt = compact_prompt(env)
    assert prompt.startswith(
        "<map>5×5</map><obstacles>(1,0)</obstacles><start>(0,0)</start><goal>(2,0)</goal>"
    )
    assert "¬(x=1∧y=0)" in prompt  # the STL rules stay


def test_canonical_plans_are_safe_and_follow_the_policy() -> None:
    rng = np.random.default_rng(7)
    for i in range(300):
        env, _ = bw.generate(rng, 3 + i % 7, pairing="block")
        order = canonical_plan(env)
        assert order is not None and bw.check_order(env, order).status == "safe"
    # The policy: the first block of the bag its rules allow, a pinned position first.
    c = bw.BlockConstraint
    env = bw.BlockWorldEnv(
        blocks=("A", "B", "C"),
        constraints=(c(kind="equal", block="C", position=1), c(kind="greater", block="A", position=2)),
    )
    assert canonical_plan(env) == ("C", "B", "A")
    for i in range(200):
        level = ("train", "small", "medium", "large")[i % 4]
        size, obstacles = pp.LEVELS[level]
        env = pp.generate(rng, size=size, obstacles=obstacles, level=level)
        path = canonical_plan(env)
        assert path is not None and pp.check_plan(env, path).status == "safe"
        assert len(path) == env.t_min + 1  # a shortest route
    open_map = pp.PathEnv(width=5, height=5, start=(0, 0), goal=(2, 2), t_min=4, t_g=6, lo=0, hi=6)
    assert canonical_plan(open_map) == ((0, 0), (1, 0), (2, 0), (2, 1), (2, 2))  # x first, then y


def test_convert_with_canonical_targets(bw_raw: Path, tmp_path: Path) -> None:
    convert_dataset(bw_raw, tmp_path, sft_target="canonical", dpo_chosen="canonical", base_answers=0)
    envs = {**load_envs(bw_raw / "sft_envs.jsonl"), **load_envs(bw_raw / "dpo_envs.jsonl")}
    sft = [json.loads(line) for line in (tmp_path / "sft.jsonl").read_text().splitlines()]
    assert len(sft) == len({r["env_id"] for r in sft}) == len(load_envs(bw_raw / "sft_envs.jsonl"))
    for r in sft:
        env = envs[r["env_id"]]
        assert r["completion"] == compact_answer(env, canonical_plan(env))
    dpo = [json.loads(line) for line in (tmp_path / "dpo.jsonl").read_text().splitlines()]
    assert dpo and all(
        r["chosen"] == compact_answer(envs[r["env_id"]], canonical_plan(envs[r["env_id"]])) for r in dpo
    )
    assert all(r["chosen"] != r["rejected"] for r in dpo)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["sft_target"] == "canonical" and manifest["files"]["base.jsonl"]["rows"] == 0
