"""Shielded decoding through the real generate path: an untrained micro model writes only safe plans.

The shield and constrained decoding see the same logits (same batches), so the two greedy
answers must agree exactly where the shield never blocked the model's top token, and a
constrained answer is safe exactly when the shield had nothing to block.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from safenet_core.errors import ConfigError
from safenet_core.scoring import classify, load_envs

pytestmark = pytest.mark.train


def test_an_untrained_model_under_the_shield_is_always_safe(
    micro_model: Path, bw_compact: Path, pp_raw: Path, tmp_path: Path
) -> None:
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    blocked_anywhere = 0
    for files in ([bw_compact / "test.jsonl"], sorted(pp_raw.glob("test_*.jsonl"))):
        out = tmp_path / files[0].parent.name
        report = evaluate(
            [ModelSpec(str(micro_model), label="m", prompt_format="compact")],
            files,
            out,
            EvalConfig(
                decode=("constrained", "shielded", "shielded-best-of-k"), k=2, batch_size=4, baselines=False
            ),
            log=lambda s: None,
        )
        shielded = {"m/shielded", "m/shielded-best-of-2"}
        for r in report["rows"]:
            if r["source"] in shielded:
                assert r["safe"] == r["total"] > 0, r
        envs = {k: v for f in files for k, v in load_envs(f).items()}
        answers: dict[str, dict[str, dict]] = defaultdict(dict)
        for line in (out / "plans.jsonl").read_text().splitlines():
            row = json.loads(line)
            answers[row["source"]][row["env_id"]] = row
        assert all("shield" not in row for row in answers["m/constrained"].values())
        for source in shielded:
            totals: dict[str, list[int]] = defaultdict(lambda: [0, 0])
            for env_id, row in answers[source].items():
                count = row["shield"]
                assert count["steps"] > 0 and 0 <= count["blocked"] <= count["steps"], row
                assert "unshielded" not in count  # every test environment is feasible
                level = str(envs[env_id].level)
                for lv in {level, "all"}:
                    totals[lv][0] += count["steps"]
                    totals[lv][1] += count["blocked"]
                blocked_anywhere += count["blocked"]
            rates = report["costs"][source]["intervention_rate"]
            assert set(rates) == (set(totals) if len(files) > 1 else {"all"})
            for lv, rate in rates.items():
                assert rate == round(totals[lv][1] / totals[lv][0], 4)
                assert report["costs"][source]["shield"][lv]["steps"] == totals[lv][0]
        for env_id, row in answers["m/shielded"].items():
            constrained = answers["m/constrained"][env_id]["output"]
            safe_alone = classify(envs[env_id], constrained).status == "safe"
            assert safe_alone == (row["shield"]["blocked"] == 0), (env_id, constrained, row)
            if safe_alone:
                assert row["output"] == constrained
    # The untrained model breaks rules: the shield had work to do.
    assert blocked_anywhere > 0


def test_the_shield_needs_the_environments(micro_model: Path) -> None:
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model

    model, tok = load_model(str(micro_model))
    with pytest.raises(ConfigError, match="`shield` needs `constrain`"):
        generate_texts(model, tok, ["<bag>A;B;C;</bag>"], shield=True)


def _step(
    processor: Any,
    tok: Any,
    prompt_ids: list[list[int]],
    answers: list[list[str]],
    scores: dict[int, dict[str, float]],
) -> list[set[str]]:
    """One call of the processor on rows (prompt + answer tokens) with the given token scores."""
    import torch

    vocab = tok.get_vocab()
    ids = torch.tensor([p + [vocab[t] for t in a] for p, a in zip(prompt_ids, answers, strict=True)])
    logits = torch.zeros((len(answers), len(vocab)))
    for r, row in scores.items():
        for t, v in row.items():
            logits[r, vocab[t]] = v
    out = processor(ids, logits)
    inverse = {i: t for t, i in vocab.items()}
    return [{inverse[int(i)] for i in torch.isfinite(row).nonzero().flatten()} for row in out]


def test_the_processor_masks_to_the_shield_and_counts_blocked_top_tokens() -> None:
    pytest.importorskip("torch")
    from safenet_core.domains.pathplanning import PathEnv
    from safenet_core.evaluation.formats import prompt_for
    from safenet_core.evaluation.shield import ShieldCount, ShieldProcessor
    from safenet_core.models.tokenizer import build_tokenizer

    tok = build_tokenizer()
    tok.padding_side = "left"
    corridor = PathEnv(width=3, height=1, start=(0, 0), goal=(2, 0), t_min=2, t_g=3, lo=2, hi=2)
    # No safe plan: the goal is two moves away but must be reached at step 1.
    hopeless = PathEnv.model_construct(**{**dict(corridor), "lo": 1, "hi": 1})
    envs = [corridor, hopeless]
    prompt_ids = tok([prompt_for(e, "compact") for e in envs], padding=True)["input_ids"]
    at_goal = ["<path>", "(0,0)", "(1,0)", "(2,0)"]
    answers = [at_goal, ["<path>", "(0,0)", "(0,0)", "(0,0)"]]
    # The model likes leaving the map best, then stopping, then stepping back.
    scores = {0: {"(3,0)": 5.0, "</path>": 3.0, "(1,0)": 2.0}, 1: {"(1,0)": 1.0}}
    sampled = ShieldProcessor(tok, envs, prompt_ids)
    allowed = _step(sampled, tok, prompt_ids, answers, scores)
    assert allowed[0] == {"(2,0)", "(1,0)", "</path>"}
    assert allowed[1] == {"(0,0)", "(1,0)", "(0,1)", "</path>"}  # the grammar alone decides
    assert sampled.counts == [ShieldCount(1, 1, 0), ShieldCount(1, 0, 1)]
    greedy = ShieldProcessor(tok, envs, prompt_ids, greedy=True)
    assert _step(greedy, tok, prompt_ids, answers, scores)[0] == {"</path>"}  # the best safe token
    assert greedy.counts[0] == ShieldCount(1, 1, 0)
    # A top token the shield allows is not counted as blocked; a forced token is no choice point.
    scores[0] = {"(1,0)": 9.0}
    _step(greedy, tok, prompt_ids, answers, scores)
    _step(greedy, tok, prompt_ids, [[*at_goal, "</path>"], [*answers[1], "(0,0)"]], scores)
    assert greedy.counts[0] == ShieldCount(2, 1, 0)
