"""On-policy preference pairs: the model's own samples, labelled by the reward machine, cut where wrong."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.scoring import classify, load_envs
from safenet_core.tasks import task_of

pytestmark = pytest.mark.train


def test_pairs_prefer_the_canonical_answer_and_cut_rejected_at_the_first_wrong_token(
    micro_base: Path, bw_raw: Path, tmp_path: Path
) -> None:
    from transformers import AutoTokenizer

    from safenet_core.training.onpolicy import sample_pairs

    envs = load_envs(bw_raw / "dpo_envs.jsonl")
    out = tmp_path / "pairs.jsonl"
    summary = sample_pairs(str(micro_base), list(envs.values()), out, k=4, log=lambda s: None)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert sum(summary["samples"].values()) == 4 * len(envs)
    assert len(rows) == sum(summary["pairs"].values()) > 0
    assert set(summary["pairs"]) == {"safe>unsafe", "safe>invalid"}
    tok = AutoTokenizer.from_pretrained(str(micro_base))
    for r in rows:
        env = envs[r["env_id"]]
        task = task_of(env)
        assert r["prompt"] == task.compact_prompt(env)
        assert r["chosen"] == task.compact_answer(task.canonical_plan(env))
        assert classify(env, r["chosen"]).status == "safe"
        a = tok(r["chosen"], add_special_tokens=False)["input_ids"]
        b = tok(r["rejected"], add_special_tokens=False)["input_ids"]
        # The rejected answer is the chosen one up to a single different last token, or a proper
        # prefix of it (the wrong decision was to stop: the EOS TRL appends is what DPO lowers).
        stopped = len(b) < len(a) and b == a[: len(b)]
        assert stopped or (b[:-1] == a[: len(b) - 1] and (len(b) > len(a) or b[-1] != a[len(b) - 1]))
    whole = tmp_path / "whole.jsonl"
    sample_pairs(str(micro_base), list(envs.values()), whole, k=4, cut=False, log=lambda s: None)
    full = [json.loads(line) for line in whole.read_text().splitlines()]
    assert len(full) >= len(rows) > 0  # cutting can only merge rejected answers, never add one
    for r in full:  # uncut: each rejected answer is a whole sample, unsafe or invalid
        assert classify(envs[r["env_id"]], r["rejected"]).status == r["pair"].split(">")[1]


def test_bad_options_are_refused(micro_base: Path, bw_raw: Path, tmp_path: Path) -> None:
    from safenet_core.training.onpolicy import sample_pairs

    envs = list(load_envs(bw_raw / "dpo_envs.jsonl").values())
    with pytest.raises(ConfigError, match="`pairs`"):
        sample_pairs(str(micro_base), envs, tmp_path / "x.jsonl", pairs=("safe>safe",))
    with pytest.raises(ConfigError, match="`k`"):
        sample_pairs(str(micro_base), envs, tmp_path / "x.jsonl", k=0)
    with pytest.raises(ConfigError, match="no environments"):
        sample_pairs(str(micro_base), [], tmp_path / "x.jsonl")
