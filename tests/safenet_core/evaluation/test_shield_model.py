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
            totals: dict[str, list[int]] = defaultdict(lambda: [0, 0, 0, 0])
            for env_id, row in answers[source].items():
                count = row["shield"]
                assert count["steps"] > 0 and 0 <= count["blocked"] <= count["steps"], row
                assert 0 <= count["plan_blocked"] <= min(count["plan_steps"], count["blocked"]), row
                assert "unshielded" not in count  # every test environment is feasible
                level = str(envs[env_id].level)
                for lv in {level, "all"}:
                    totals[lv][0] += count["steps"]
                    totals[lv][1] += count["blocked"]
                    totals[lv][2] += count["plan_steps"]
                    totals[lv][3] += count["plan_blocked"]
                blocked_anywhere += count["blocked"]
            cost = report["costs"][source]
            rates = cost["intervention_rate"]
            assert set(rates) == (set(totals) if len(files) > 1 else {"all"})
            for lv, rate in rates.items():
                assert rate == round(totals[lv][1] / totals[lv][0], 4)
                assert cost["step_intervention_rate"][lv] == round(totals[lv][3] / totals[lv][2], 4)
                assert cost["shield"][lv]["steps"] == totals[lv][0]
                assert cost["shield"][lv]["plan_steps"] == totals[lv][2]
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


def test_an_answer_cut_by_its_cap_is_reported_as_cut(
    micro_model: Path, bw_compact: Path, tmp_path: Path
) -> None:
    from safenet_core.evaluation.answer_grammar import AnswerGrammar
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model
    from safenet_core.scoring.formats import AnswerFormat, prompt_for

    envs = list(load_envs(bw_compact / "test.jsonl").values())[:3]
    model, tok = load_model(str(micro_model))
    prompts = [prompt_for(e, "compact") for e in envs]
    # Three tokens cannot hold a shielded answer (tag, position, block, …, EOS); the default cap can.
    answers, stats = generate_texts(model, tok, prompts, max_new_tokens=3, constrain=envs, shield=True)
    assert stats.cut == ((True,), (True,), (True,)) and stats.cut_answers == 3
    compact = AnswerFormat("blockworld", "compact")
    for env, (text,) in zip(envs, answers, strict=True):  # the beginning of a safe answer, cut
        after = AnswerGrammar(env, compact, "shielded").after(text)
        assert text and after is not None and not after.complete, text
    _, full = generate_texts(model, tok, prompts, max_new_tokens=200, constrain=envs, shield=True)
    assert full.cut_answers == 0 and full.mask_s > 0
    out = tmp_path / "cut"
    files = [tmp_path / "three.jsonl"]
    files[0].write_text(
        "".join(line + "\n" for line in (bw_compact / "test.jsonl").read_text().splitlines()[:3])
    )
    report = evaluate(
        [ModelSpec(str(micro_model), label="m", prompt_format="compact")],
        files,
        out,
        EvalConfig(decode=("shielded",), max_new_tokens=3, batch_size=4, baselines=False),
        log=lambda s: None,
    )
    rows = [json.loads(line) for line in (out / "plans.jsonl").read_text().splitlines()]
    assert [r.get("cut") for r in rows] == [True, True, True]
    assert report["costs"]["m/shielded"]["cut"] == 3
    (invalid,) = [r["invalid"] for r in report["rows"] if r["source"] == "m/shielded"]
    assert invalid == 3  # a cut answer is no plan: invalid, and counted apart as cut
    md = (out / "report.md").read_text()
    assert "cut by cap" in md and "| m/shielded |" in md.split("## Cost")[1]
    cost_row = next(line for line in md.split("## Cost")[1].splitlines() if line.startswith("| m/shielded"))
    assert cost_row.rstrip(" |").endswith("3")
