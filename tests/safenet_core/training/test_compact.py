"""The compact prompt format: answers read back by the domain parsers, datasets rewritten faithfully."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from safenet_core.scoring import classify, load_envs
from safenet_core.training.compact import compact_answer, compact_prompt, oracle_answer, random_answer


def test_compact_answers_classify_like_the_originals(bw_raw: Path, bw_compact: Path) -> None:
    envs = load_envs(bw_raw / "sft_envs.jsonl")
    raw = [json.loads(line) for line in (bw_raw / "sft.jsonl").read_text().splitlines()]
    new = [json.loads(line) for line in (bw_compact / "sft.jsonl").read_text().splitlines()]
    assert len(raw) == len(new)
    for a, b in zip(raw, new, strict=True):
        env = envs[a["env_id"]]
        assert b["prompt"] == compact_prompt(env)
        assert classify(env, a["completion"]) == classify(env, b["completion"])
        assert b["completion"].startswith("<sequence>")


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
    assert compact_answer(("D", "C", "a")) == "<sequence>DCa</sequence>"
    assert compact_answer(((0, 0), (1, 0))) == "<path>(0,0)(1,0)</path>"
