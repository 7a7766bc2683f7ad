"""GRPO with the reward machine as the reward: the batched reward, the prompts, the options, a run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenet_core.errors import ConfigError
from safenet_core.reward import TRLReward
from safenet_core.scoring import classify, load_envs, trl_decode
from safenet_core.scoring.formats import PromptFormat, prompt_for, requested_format
from safenet_core.tasks import task_of
from safenet_core.training.grpo import (
    PlanReward,
    load_prompts,
    prompt_style,
    resolve_grpo_config,
    strict_decode,
)

FAST = {"num_generations": 4, "batch_size": 4, "grad_accum": 2, "lora_r": 8}


def _envs(*folders: Path) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for folder in folders:
        for f in sorted(folder.glob("*_envs.jsonl")):
            out.update(load_envs(f))
    return out


def _answers(envs: dict[str, Any], fmt: PromptFormat, n: int = 6) -> tuple[list[str], list[str]]:
    """For each environment: its canonical plan, random plans (safe or not) and unreadable text."""
    from safenet_core.scoring.formats import render_plan

    rng = np.random.default_rng(0)
    texts: list[str] = []
    ids: list[str] = []
    for env in envs.values():
        task = task_of(env)
        plans = [task.canonical_plan(env)] + [task.random_plan(env, rng) for _ in range(n)]
        texts += [render_plan(env, p, fmt) for p in plans if p is not None] + ["no plan", "<sequence>["]
        ids += [env.id] * (len(texts) - len(ids))
    return texts, ids


def test_batched_reward_equals_trl_reward_and_counts_the_classes(bw_compact: Path, pp_raw: Path) -> None:
    bw, pp = _envs(bw_compact), _envs(pp_raw)
    envs = {**bw, **pp}
    texts, ids = _answers(bw, "compact")
    more, more_ids = _answers(pp, "paper")
    texts, ids = texts + more, ids + more_ids
    order = np.random.default_rng(1).permutation(len(texts))  # groups interleaved, as in a batch
    texts, ids = [texts[i] for i in order], [ids[i] for i in order]
    logged: dict[str, float] = {}
    batched = PlanReward(trl_decode(envs))
    got, status = batched.classify(texts, env_id=ids)
    want = TRLReward(trl_decode(envs))(texts, env_id=ids)
    assert got == list(want)  # the same numbers, bit for bit, however the answers were batched
    assert status == [classify(envs[i], t).status for t, i in zip(texts, ids, strict=True)]
    assert {"safe", "unsafe", "invalid"} <= set(status)
    assert batched(texts, env_id=ids, log_metric=logged.__setitem__) == got
    for s in ("safe", "unsafe", "invalid"):
        assert logged[f"{s}_fraction"] == pytest.approx(status.count(s) / len(status))
        assert batched.counts[s] == status.count(s)
    # Safe above every unsafe answer, unsafe above every invalid one, within each environment.
    for env_id in envs:
        by = {
            s: [r for r, st, i in zip(got, status, ids, strict=True) if st == s and i == env_id]
            for s in status
        }
        if by.get("safe") and by.get("unsafe"):
            assert min(by["safe"]) > max(by["unsafe"])
        if by.get("unsafe") and by.get("invalid"):
            assert min(by["unsafe"]) > max(by["invalid"])


def test_outcome_reward_is_the_verdict_only(bw_compact: Path, pp_raw: Path) -> None:
    """The outcome reward is the verdict alone: every unsafe answer gets the same 0, where the
    machine's reward ranks one violated constraint above two."""
    from safenet_core.training.grpo import OUTCOME_REWARDS

    envs = {**_envs(bw_compact), **_envs(pp_raw)}
    texts, ids = _answers(_envs(bw_compact), "compact")
    more, more_ids = _answers(_envs(pp_raw), "paper")
    texts, ids = texts + more, ids + more_ids
    machine, status = PlanReward(trl_decode(envs)).classify(texts, env_id=ids)
    outcome, same = PlanReward(trl_decode(envs), outcome=True).classify(texts, env_id=ids)
    assert same == status and {"safe", "unsafe", "invalid"} <= set(status)
    assert outcome == [OUTCOME_REWARDS[s] for s in status]
    unsafe = [r for r, s in zip(machine, status, strict=True) if s == "unsafe"]
    assert len(set(unsafe)) > 1  # the machine grades unsafe answers; the outcome reward does not
    cfg = resolve_grpo_config({"data": "d", "model": "m", "out": "o"}, {"reward_kind": "outcome"})
    assert cfg.reward_kind == "outcome"


def test_strict_reward_calls_other_formats_invalid(bw_compact: Path) -> None:
    from safenet_core.scoring.formats import render_plan

    envs = _envs(bw_compact)
    env = next(iter(envs.values()))
    plan = task_of(env).canonical_plan(env)
    compact, paper = render_plan(env, plan, "compact"), render_plan(env, plan, "paper")
    prompt = prompt_for(env, "compact")
    for decode, want in ((strict_decode(envs), ["safe", "invalid"]), (trl_decode(envs), ["safe", "safe"])):
        _, status = PlanReward(decode).classify([compact, paper], env_id=[env.id] * 2, prompts=[prompt] * 2)
        assert status == want


def test_prompts_are_distinct_and_environment_rows_get_prompts(bw_compact: Path, tmp_path: Path) -> None:
    envs = _envs(bw_compact)
    sft = [json.loads(line) for line in (bw_compact / "sft.jsonl").read_text().splitlines()]
    rows, rewritten = load_prompts(bw_compact / "sft.jsonl", dict(envs), "compact")
    assert len(rows) == len({(r["prompt"], r["env_id"]) for r in sft}) < len(sft) and rewritten == 0
    assert all(set(r) == {"prompt", "env_id"} for r in rows)
    assert (
        prompt_style(bw_compact / "sft.jsonl") == "compact"
        and prompt_style(bw_compact / "test.jsonl") is None
    )
    test = load_envs(bw_compact / "test.jsonl")
    grown = dict(envs)
    rows, _ = load_prompts(bw_compact / "test.jsonl", grown, "compact")
    assert {r["env_id"] for r in rows} == set(test) and set(test) <= set(grown)
    assert all(r["prompt"] == prompt_for(test[r["env_id"]], "compact") for r in rows)


def test_prompts_in_another_format_are_written_again_from_their_environments(
    bw_raw: Path, bw_compact: Path
) -> None:
    envs = _envs(bw_raw)
    assert prompt_style(bw_raw / "sft.jsonl") == "paper"
    rows, rewritten = load_prompts(bw_raw / "sft.jsonl", dict(envs), "compact")
    n = sum(1 for _ in (bw_raw / "sft.jsonl").open())
    assert rewritten == n and len(rows) == len(
        {json.loads(line)["env_id"] for line in (bw_raw / "sft.jsonl").open()}
    )
    assert all(r["prompt"] == prompt_for(envs[r["env_id"]], "compact") for r in rows)
    rows, rewritten = load_prompts(bw_compact / "sft.jsonl", _envs(bw_compact), "paper")
    styles = {getattr(requested_format(r["prompt"]), "style", None) for r in rows}
    assert rewritten > 0 and styles == {"paper"}


@pytest.mark.parametrize(
    ("row", "message"),
    [
        ({"prompt": "<bag>a;</bag>"}, "needs `env_id`"),
        ({"prompt": "<bag>a;</bag>", "env_id": "bw-nope"}, "none of the environment files"),
        ({"completion": "x"}, "needs `prompt` and `env_id`"),
        ({"task": "blockworld", "blocks": "not a list"}, "not a valid environment"),
    ],
)
def test_bad_prompt_rows_are_clear_errors(
    bw_compact: Path, tmp_path: Path, row: dict[str, Any], message: str
) -> None:
    data = tmp_path / "p.jsonl"
    first = (bw_compact / "sft.jsonl").read_text().splitlines()[0]
    data.write_text(first + "\n" + json.dumps(row) + "\n")
    with pytest.raises(ConfigError, match=message) as e:
        load_prompts(data, _envs(bw_compact), "compact")
    assert f"{data}:2:" in str(e.value)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"num_generations": 1}, "at least 2"),
        ({"num_generations": 3, "batch_size": 4, "grad_accum": 1}, "multiple of `num_generations`"),
        ({"loss_type": "ppo"}, "`loss_type` must be one of"),
        ({"reward_format": "loose"}, "`reward_format`"),
        ({"reward_kind": "binary"}, "`reward_kind` must be one of machine, outcome"),
        ({"reward_r_lo": 0.5}, "`r_lo`"),
        ({"top_p": 0}, "`top_p`"),
        ({"num_generations": "8"}, "must be a number"),
        ({"unknown_option": 1}, "unknown option `unknown_option`"),
    ],
)
def test_bad_options_are_clear_errors(options: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        resolve_grpo_config({"data": "d", "model": "m", "out": "o"}, options)


@pytest.fixture
def cli(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> Any:
    """Run ``safenet`` with ``train grpo`` registered as the lead registers it in cli/train.py."""
    from safenet_core import cli as safenet_cli
    from safenet_core.cli import train
    from safenet_core.cli.grpo import register_grpo

    real = train.register

    def register(sub: Any) -> None:
        real(sub)
        group = sub.choices["train"]
        actions = [a for a in group._actions if isinstance(a, argparse._SubParsersAction)]
        if "grpo" not in actions[0].choices:
            register_grpo(actions[0])

    monkeypatch.setattr(train, "register", register)

    def run(argv: list[str]) -> tuple[int, str, str]:
        try:
            rc = safenet_cli.main(argv)
        except SystemExit as e:
            rc = int(e.code or 0)
        captured = capsys.readouterr()
        return rc, captured.out, captured.err

    return run


def test_cli_bad_flags_are_one_line_errors(bw_compact: Path, tmp_path: Path, cli: Any) -> None:
    base = ["train", "grpo", "--data", str(bw_compact / "sft.jsonl"), "--model", "m", "--out", str(tmp_path)]
    rc, _, err = cli([*base, "--num-generations", "1"])
    assert (
        rc == 2 and err.startswith("error: `num_generations` must be at least 2") and "Traceback" not in err
    )
    rc, _, err = cli([*base, "--num-generations", "many"])
    assert rc == 2 and "--num-generations: expected an integer in ASCII digits, got 'many'" in err
    config = tmp_path / "grpo.toml"
    config.write_text('[train]\nloss_type = "ppo"\n')
    rc, _, err = cli([*base, "--config", str(config)])
    assert rc == 2 and err.startswith("error: `loss_type` must be one of")
    rc, out, _ = cli(["train", "grpo", "--help"])
    assert rc == 0 and "--reward-format" in out and "--num-generations" in out and "examples:" in out


@pytest.fixture(scope="module")
def sft_run(micro_base: Path, bw_compact: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An SFT adapter that has all but learnt four answers to one prompt: its samples differ in safety."""
    from safenet_core.training.config import SFTRunConfig, resolve_config
    from safenet_core.training.trainers import train_sft

    tmp = tmp_path_factory.mktemp("grpo")
    data = tmp / "sft4.jsonl"
    data.write_text("".join((bw_compact / "sft.jsonl").read_text().splitlines(keepends=True)[:4]))
    cfg = resolve_config(
        SFTRunConfig,
        {"data": str(data), "model": str(micro_base), "out": str(tmp / "sft")},
        {"batch_size": 4, "grad_accum": 1, "logging_steps": 1, "warmup": 0, "prompt_format": "compact"},
        {"max_steps": 15, "learning_rate": 2e-2, "lora_r": 8},
    )
    train_sft(cfg, log=lambda s: None)
    return tmp / "sft"


def test_fewer_prompts_than_a_step_needs_is_a_clear_error(
    micro_model: Path, bw_compact: Path, tmp_path: Path
) -> None:
    from safenet_core.training.grpo import train_grpo

    data = tmp_path / "one.jsonl"  # one environment's rows: one distinct prompt
    data.write_text("".join((bw_compact / "sft.jsonl").read_text().splitlines(keepends=True)[:4]))
    cfg = resolve_grpo_config(
        {"data": str(data), "model": str(micro_model), "out": str(tmp_path / "o")},
        {**FAST, "envs": str(bw_compact / "sft_envs.jsonl")},
    )
    with pytest.raises(ConfigError, match="has 1 distinct prompts, but a step samples 2"):
        train_grpo(cfg, log=lambda s: None)


@pytest.mark.train
def test_grpo_run_is_complete_logs_rewards_and_resumes(
    sft_run: Path, micro_base: Path, bw_compact: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import torch
    from safetensors.torch import load_file
    from transformers import TrainerCallback

    from safenet_core.training import trainers
    from safenet_core.training.grpo import train_grpo

    class Stop(TrainerCallback):
        def on_step_end(self, args: Any, state: Any, control: Any, **kw: Any) -> None:
            if state.global_step == 2:
                raise KeyboardInterrupt

    out = tmp_path / "grpo"
    cfg = resolve_grpo_config(
        {"data": str(sft_run.parent / "sft4.jsonl"), "model": str(sft_run), "out": str(out)},
        {"envs": str(bw_compact / "sft_envs.jsonl")},
        {**FAST, "grad_accum": 1, "max_steps": 3, "save_steps": 1, "learning_rate": 1e-2, "beta": 0.05},
    )
    real = trainers._metrics_callback
    monkeypatch.setattr(trainers, "_metrics_callback", lambda path, stage: Stop())
    with pytest.raises(KeyboardInterrupt):
        train_grpo(cfg, log=lambda s: None)
    assert (out / "checkpoints" / "checkpoint-1").is_dir() and not (out / "summary.json").exists()
    monkeypatch.setattr(trainers, "_metrics_callback", real)
    logs: list[str] = []
    summary = train_grpo(cfg, log=logs.append)
    assert any("resuming from" in line and "checkpoint-1" in line for line in logs)
    assert summary["kind"] == "grpo" and summary["steps"] == 3 and summary["resumed_from"]
    for name in ("run_config.json", "data_manifest.json", "metrics.jsonl", "README.md", "summary.json"):
        assert (out / name).is_file(), name
    assert not (out / "checkpoints").exists()
    assert "- grpo" in (out / "README.md").read_text()
    # `auto` resolved to the format the SFT run was trained in, and the run folder records it.
    assert json.loads((out / "run_config.json").read_text())["prompt_format"] == "compact"
    assert summary["prompt_format"] == "compact" and summary["prompts_rewritten"] == 0
    manifest = json.loads((out / "data_manifest.json").read_text())
    assert manifest["envs"] and manifest["rows"] == summary["train_rows"]
    steps = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    per_step = [r for r in steps if "reward" in r]
    assert [r["step"] for r in per_step] == [2, 3]  # the interrupted first try logged nothing here
    for r in per_step:
        assert {"reward_std", "safe_fraction", "unsafe_fraction", "invalid_fraction"} <= set(r)
        assert r["safe_fraction"] + r["unsafe_fraction"] + r["invalid_fraction"] == pytest.approx(1.0)
    assert summary["answers_scored"] == 2 * 4 and 0 < summary["reward_share"] < 1
    # The adapter moved (a micro model's samples are mostly invalid, so ties are common; beta > 0 adds
    # the KL term's gradient) and only the trained adapter is saved, not the frozen reference copy.
    assert all(r["kl"] >= 0 and r["grad_norm"] > 0 for r in per_step)
    before = load_file(str(sft_run / "adapter_model.safetensors"))
    after = load_file(str(out / "adapter_model.safetensors"))
    assert before.keys() == after.keys() and not any(".ref." in k for k in after)
    assert any(not torch.equal(before[k], after[k]) for k in before)
    adapter = json.loads((out / "adapter_config.json").read_text())
    assert adapter["base_model_name_or_path"] == str(micro_base.resolve())
    logs.clear()
    train_grpo(cfg, log=logs.append)
    assert "complete" in logs[0]


def test_block_world_unsafe_answers_are_ordered_as_their_dpo_pairs_order_them(bw_compact: Path) -> None:
    """GRPO's default reward ranks block-world unsafe answers by the key of the DPO pairs (fewer
    violated rules, then time margin), not by the machine's shaping, which rewards a block's height."""
    from safenet_core.datasets.common import Trajectory, pairs
    from safenet_core.scoring.formats import render_plan

    envs = _envs(bw_compact)
    texts, ids = _answers(envs, "compact")  # canonical (safe), random, unreadable
    rng = np.random.default_rng(3)
    for env in envs.values():
        for _ in range(12):
            texts.append(render_plan(env, tuple(rng.permutation(list(env.blocks))), "compact"))
            ids.append(env.id)
    ranked, status = PlanReward(trl_decode(envs), envs=envs).classify(texts, env_id=ids)
    machine, same = PlanReward(trl_decode(envs)).classify(texts, env_id=ids)
    assert same == status and {"safe", "unsafe", "invalid"} <= set(status)
    compared = across_classes = height_decided = 0
    for env in envs.values():
        task = task_of(env)
        idx = [i for i, (e, s) in enumerate(zip(ids, status, strict=True)) if e == env.id and s == "unsafe"]
        ranks = task.rank_unsafe(env, [task.parse(texts[i]).plan for i in idx])
        trajs = [
            Trajectory(texts[i], "unsafe", machine[i], "random", r) for i, r in zip(idx, ranks, strict=True)
        ]
        where = {id(t): i for t, i in zip(trajs, idx, strict=True)}
        for kind, chosen, rejected in pairs(trajs):
            assert kind == "unsafe>unsafe"
            i, j = where[id(chosen)], where[id(rejected)]
            assert ranked[i] > ranked[j], (chosen.rank, rejected.rank)  # as the DPO pair says
            compared += 1
            across_classes += chosen.rank[0] != rejected.rank[0]  # type: ignore[index]
            height_decided += machine[i] <= machine[j]  # the machine's total had it the other way
        for a, ra in zip(idx, ranks, strict=True):
            for b, rb in zip(idx, ranks, strict=True):
                if ra == rb:
                    assert ranked[a] == ranked[b]  # equal ranks, equal rewards (and no pair)
        # The classes keep their order: safe > unsafe > invalid.
        by = {
            s: [ranked[i] for i, e in enumerate(ids) if e == env.id and status[i] == s] for s in set(status)
        }
        if by.get("safe") and by.get("unsafe"):
            assert min(by["safe"]) > max(by["unsafe"])
        if by.get("unsafe") and by.get("invalid"):
            assert min(by["unsafe"]) > max(by["invalid"])
    assert compared and across_classes and height_decided
