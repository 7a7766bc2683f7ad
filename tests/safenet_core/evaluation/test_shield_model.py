"""Shielded decoding through the real generate path: an untrained micro model writes only safe plans.

The shield and constrained decoding see the same logits (same batches), so the two greedy
answers must agree exactly where the shield never blocked the model's top token, and a
constrained answer is safe exactly when the shield had nothing to block.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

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
