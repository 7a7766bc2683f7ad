"""Every DPO run writes dpo_diagnostics.json: pairs, log-prob changes, KL, safe rates."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.training.config import DPORunConfig, SFTRunConfig, resolve_config
from safenet_core.training.diagnostics import DIAGNOSTICS_FILE, split_heldout, summary_line

FAST = {"batch_size": 4, "grad_accum": 1, "logging_steps": 1, "warmup": 0, "prompt_format": "compact"}


def _rows(envs: int, per_env: int) -> list[dict[str, str]]:
    return [
        {"prompt": f"p{e}", "chosen": "a", "rejected": f"b{i}", "env_id": f"e{e}"}
        for e in range(envs)
        for i in range(per_env)
    ]


def test_held_out_pairs_are_whole_environments_and_at_most_a_tenth() -> None:
    rows = _rows(40, 3)
    train, held = split_heldout(rows, 64, seed=1)
    assert len(train) + len(held) == len(rows)
    assert 0 < len(held) <= 12  # a tenth of 120
    held_envs = {r["env_id"] for r in held}
    assert held_envs.isdisjoint(r["env_id"] for r in train)  # no held-out prompt is trained on
    assert len(held) == 3 * len(held_envs)  # every pair of a held-out environment
    assert [r for r in rows if r in train] == train  # order kept
    assert split_heldout(rows, 64, seed=1) == (train, held)  # seeded
    assert split_heldout(rows, 0, seed=1) == (rows, [])
    assert split_heldout(_rows(1, 30), 64, seed=1) == (_rows(1, 30), [])  # one environment: it trains
    assert split_heldout(_rows(5, 1), 64, seed=1)[1] == []  # a tenth of 5 rows is no row


def test_diagnostic_sizes_are_checked(tmp_path: Path) -> None:
    base = {"data": "d.jsonl", "model": "m", "out": str(tmp_path)}
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="diagnostic_envs"):
            resolve_config(DPORunConfig, base, {"diagnostic_envs": bad})


@pytest.mark.train
def test_a_dpo_run_writes_consistent_diagnostics(micro_base: Path, bw_compact: Path, tmp_path: Path) -> None:
    from safenet_core.training.trainers import train_dpo, train_sft

    sft = tmp_path / "sft"
    train_sft(
        resolve_config(
            SFTRunConfig,
            {"data": str(bw_compact / "sft.jsonl"), "model": str(micro_base), "out": str(sft)},
            {**FAST, "max_steps": 10, "learning_rate": 1e-2, "lora_r": 8},
        ),
        log=lambda s: None,
    )
    out = tmp_path / "dpo"
    rows = (bw_compact / "dpo.jsonl").read_text().splitlines()
    logs: list[str] = []
    cfg = resolve_config(
        DPORunConfig,
        {"data": str(bw_compact / "dpo.jsonl"), "model": str(sft), "out": str(out)},
        {**FAST, "max_steps": 20, "learning_rate": 5e-3, "beta": 0.5, "diagnostic_pairs": 64},
    )
    summary = train_dpo(cfg, log=logs.append)
    doc = json.loads((out / DIAGNOSTICS_FILE).read_text())
    assert any(line.startswith("dpo diagnostics: ") for line in logs)
    assert summary["train_rows"] + summary["heldout_rows"] == len(rows)
    assert 0 < summary["heldout_rows"] <= len(rows) // 10
    assert doc["beta"] == 0.5
    assert set(doc["pairs"]) == {"heldout", "train"}
    assert doc["pairs"]["heldout"]["n"] == summary["heldout_rows"]
    assert doc["pairs"]["train"]["n"] == summary["train_rows"]  # fewer rows than the sample size
    for name, s in doc["pairs"].items():
        before, after, change = s["before"], s["after"], s["change"]
        # The reference is the policy DPO started from (same weights, computed again after training).
        assert s["reference_gap"] < 1e-4, name
        assert before["reward_margin"] == before["reward_accuracy"] == before["kl_per_token"] == 0.0
        for side in (before, after):
            assert 0 <= side["preference_accuracy"] <= 1 and 0 <= side["preference_accuracy_per_token"] <= 1
            assert side["chosen_logp"] < 0 and side["rejected_logp"] < 0
        assert 0 <= after["reward_accuracy"] <= 1
        # margin = mean(chosen reward - rejected reward), each reward β·(log π - log π_ref)
        assert after["reward_margin"] == pytest.approx(after["chosen_reward"] - after["rejected_reward"])
        assert after["chosen_reward"] == pytest.approx(0.5 * change["chosen_logp"], abs=1e-4)
        assert after["rejected_reward"] == pytest.approx(0.5 * change["rejected_logp"], abs=1e-4)
        assert change["chosen_logp"] == pytest.approx(after["chosen_logp"] - before["chosen_logp"])
        assert change["both_fall"] == (change["chosen_logp"] < 0 and change["rejected_logp"] < 0)
        assert after["kl_per_token"] > 0 and after["kl_per_answer"] > 0  # the policy moved
    # Trained by DPO on these pairs, the policy prefers their chosen answers more than before.
    train = doc["pairs"]["train"]
    assert train["after"]["reward_margin"] > 0 and train["after"]["reward_accuracy"] > 0.5
    assert train["after"]["preference_accuracy"] >= train["before"]["preference_accuracy"]
    assert train["change"]["chosen_logp"] - train["change"]["rejected_logp"] > 0
    # The safe rate of greedy answers on the training environments, before and after.
    envs = doc["training_envs"]
    held = set(doc["heldout_env_ids"])
    assert held and len(held) < len({json.loads(r)["env_id"] for r in rows})
    assert envs["n"] == len(envs["env_ids"]) > 0 and held.isdisjoint(envs["env_ids"])
    for side in ("before", "after"):
        counts = envs[side]
        assert counts["safe"] + counts["unsafe"] + counts["invalid"] == envs["n"]
        assert counts["r_safe"] == pytest.approx(counts["safe"] / envs["n"])
    assert envs["after"]["safe"] - envs["before"]["safe"] == envs["became_safe"] - envs["stopped_safe"]
    assert 0 <= envs["p_value"] <= 1
    assert "heldout pairs" in summary_line(doc) and "training envs safe" in summary_line(doc)


class _Bigram:
    """A model whose next-token logits are one row of a table per previous token (hand-computable)."""

    def __new__(cls, table: list[list[float]]) -> object:
        torch = pytest.importorskip("torch")

        class Bigram(torch.nn.Module):
            def __init__(self) -> None:
                super().__init__()
                self.table = torch.nn.Parameter(torch.tensor(table, dtype=torch.float64))

            def forward(self, input_ids: object, attention_mask: object = None) -> object:
                from types import SimpleNamespace

                return SimpleNamespace(logits=self.table[input_ids])

        return Bigram()


class _Trainer:
    """What DPODiagnostics reads of TRL's DPOTrainer: the policy, the reference and the tokenizing."""

    def __init__(self, model: object, ref: object) -> None:
        self.model, self.ref_model, self.args = model, ref, None

    def _prepare_dataset(self, ds: object, tok: object, args: object, name: str) -> dict[str, object]:
        rows = list(ds)  # type: ignore[call-overload]
        return {f"{k}_ids": [r[k] for r in rows] for k in ("prompt", "chosen", "rejected")}


def test_the_numbers_are_the_hand_computed_ones_on_two_pairs(tmp_path: Path) -> None:
    """A bigram policy against a uniform reference over 3 tokens: every number by hand."""
    pytest.importorskip("datasets")
    from math import isclose, log
    from types import SimpleNamespace

    from safenet_core.evaluation.report import render_markdown
    from safenet_core.training.diagnostics import DPODiagnostics

    def close(a: float, b: float) -> bool:  # the model's logits are float32
        return isclose(a, b, rel_tol=1e-5, abs_tol=1e-6)

    ln2 = log(2)
    reference = _Bigram([[0.0] * 3] * 3)  # every next token 1/3
    # After token 0: 1/4, 1/2, 1/4; after token 1: 2/5, 1/5, 2/5; after token 2: 1/3 each.
    policy = _Bigram([[0.0, ln2, 0.0], [ln2, 0.0, ln2], [0.0, 0.0, 0.0]])
    pairs = [
        {"prompt": [0], "chosen": [1, 2], "rejected": [2, 2]},
        {"prompt": [2, 0], "chosen": [0], "rejected": [1]},
    ]
    trainer = _Trainer(reference, reference)  # before training the policy is the reference
    beta = 0.5
    diag = DPODiagnostics(
        trainer,
        SimpleNamespace(pad_token_id=0),
        beta=beta,
        heldout=pairs,
        train_sample=[],
        envs=[],
        chat=False,
        heldout_ids=["e1", "e0"],
        batch_size=1,  # one pair per forward pass: batching cannot matter
        log=lambda s: None,
    )
    diag.measure_before()
    trainer.model = policy  # "trained"
    doc = diag.measure_after(tmp_path)
    assert json.loads((tmp_path / DIAGNOSTICS_FILE).read_text()) == doc
    assert doc["heldout_env_ids"] == ["e0", "e1"] and doc["training_envs"] is None
    assert set(doc["pairs"]) == {"heldout"}  # no training pairs sampled: no row for them
    s = doc["pairs"]["heldout"]
    before, after, change = s["before"], s["after"], s["change"]
    third = log(1 / 3)
    # log π: pair 0 chosen 1/2·2/5 = 1/5, rejected 1/4·1/3 = 1/12; pair 1 chosen 1/4, rejected 1/2.
    chosen, rejected = [log(1 / 5), log(1 / 4)], [log(1 / 12), log(1 / 2)]
    ref_chosen, ref_rejected = [2 * third, third], [2 * third, third]
    assert s["n"] == 2 and s["reference_gap"] < 1e-12
    assert close(before["chosen_logp"], (2 * third + third) / 2)
    assert close(after["chosen_logp"], sum(chosen) / 2)
    assert close(after["rejected_logp"], sum(rejected) / 2)
    assert close(after["chosen_logp_per_token"], (log(1 / 5) / 2 + log(1 / 4)) / 2)
    # Implicit reward β·(log π − log π_ref); margins β·ln(12/5) > 0 and β·ln(1/2) < 0.
    margins = [
        beta * ((c - rc) - (r - rr))
        for c, r, rc, rr in zip(chosen, rejected, ref_chosen, ref_rejected, strict=True)
    ]
    assert close(margins[0], beta * log(12 / 5)) and close(margins[1], beta * log(1 / 2))
    assert close(after["reward_margin"], beta / 2 * log(6 / 5))
    assert after["reward_accuracy"] == 0.5
    assert close(after["chosen_reward"], beta * (sum(chosen) - sum(ref_chosen)) / 2)
    assert before["preference_accuracy"] == 0.0  # the uniform reference ties every pair
    assert after["preference_accuracy"] == 0.5  # 1/5 > 1/12, but 1/4 < 1/2
    assert after["preference_accuracy_per_token"] == 0.5  # ln(1/5)/2 > ln(1/12)/2; ln(1/4) < ln(1/2)
    # Both answers gained probability: chosen by ½·ln(27/20), rejected by ½·ln(27/24).
    assert close(change["chosen_logp"], 0.5 * log(27 / 20))
    assert close(change["rejected_logp"], 0.5 * log(27 / 24))
    assert change["both_fall"] is False
    # KL(π ‖ uniform) at each chosen token's position: after token 0 (twice) and after token 1.
    kl = [sum(p * log(3 * p) for p in dist) for dist in ([1 / 4, 1 / 2, 1 / 4], [2 / 5, 1 / 5, 2 / 5])]
    assert close(after["kl_per_token"], (2 * kl[0] + kl[1]) / 3)
    assert close(after["kl_per_answer"], (kl[0] + kl[1] + kl[0]) / 2)

    # Lowering both answers of the pairs is flagged: the uniform policy after the bigram one.
    trainer.model, trainer.ref_model = policy, policy
    diag.measure_before()
    trainer.model = reference
    fell = diag.measure_after(tmp_path)["pairs"]["heldout"]
    assert close(fell["change"]["chosen_logp"], -0.5 * log(27 / 20))
    assert fell["change"]["both_fall"] is True and fell["change"]["both_fall_per_token"] is True
    assert "(both fall)" in summary_line({"pairs": {"heldout": fell}})

    # report.md shows the stage's row with these numbers.
    md = render_markdown([], {}, [], dpo_diagnostics={"sft+dpo": doc})
    row = next(line for line in md.splitlines() if line.startswith("| sft+dpo | heldout |"))
    assert "| 2 | 0.00 → 0.50 |" in row and f"| {beta / 2 * log(6 / 5):.3f} |" in row
    assert f"{0.5 * log(27 / 20):+.3f} / {0.5 * log(27 / 24):+.3f}" in row and "both fall" not in row
