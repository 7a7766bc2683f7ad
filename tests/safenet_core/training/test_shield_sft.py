"""Learning from the shield (issue 24 item 5): the shielded samples an SFT stage is trained on.

An untrained micro model (built from its config) is sampled with the shield on a few block-world
and path-planning environments: every kept row must be a safe answer in exactly the requested
format, the counts must add up, and an interrupted collection must resume chunk by chunk.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.scoring import classify, load_envs
from safenet_core.scoring.formats import prompt_for, prompt_format_of, strict_classify
from safenet_core.training.shield_sft import collect_shielded, summary_path

pytestmark = pytest.mark.train


def _envs(bw_raw: Path, pp_raw: Path) -> list:
    bw = list(load_envs(bw_raw / "dpo_envs.jsonl").values())[:3]
    pp = list(load_envs(pp_raw / "dpo_envs.jsonl").values())[:2]
    return bw + pp


def test_kept_answers_are_safe_and_counted(
    micro_model: Path, bw_raw: Path, pp_raw: Path, tmp_path: Path
) -> None:
    envs = _envs(bw_raw, pp_raw)
    out = tmp_path / "shield_sft_data.jsonl"
    logs: list[str] = []
    got = collect_shielded(str(micro_model), envs, out, k=3, batch_size=6, chunk=2, log=logs.append)
    rows = [json.loads(x) for x in out.read_text().splitlines()]
    by_id = {e.id: e for e in envs}
    assert rows and got["kept"] == len(rows)
    for row in rows:
        env = by_id[row["env_id"]]
        assert row["prompt"] == prompt_for(env, "compact")
        assert classify(env, row["completion"]).status == "safe"
        assert strict_classify(env, row["completion"], prompt_format_of(env, "compact")).status == "safe"
    # Distinct answers per environment, at most k each.
    per_env: dict[str, list[str]] = {}
    for row in rows:
        per_env.setdefault(row["env_id"], []).append(row["completion"])
    assert all(len(v) == len(set(v)) <= 3 for v in per_env.values())
    assert got["envs"] == 5 and got["samples"] == 15 and got["envs_kept"] == len(per_env)
    # Every sample is safe, not safe, or cut (and a safe one kept or not exact or a duplicate).
    assert got["safe"] + got["not_safe"] + got["cut"] == got["samples"]
    assert got["kept"] <= got["safe"] - got["not_exact"]
    assert got["not_safe"] == 0 and got["cut"] == 0  # the shield lets nothing unsafe through
    # Each row says how many of its plan steps the shield overruled (an untrained model: some).
    assert all(isinstance(r["corrected"], int) and r["corrected"] >= 0 for r in rows)
    assert got["corrected"] == sum(1 for r in rows if r["corrected"]) > 0
    assert sum(r["corrected"] for r in rows) <= got["plan_blocked"]
    # An untrained model is overruled often: the rates are those of the samples themselves.
    assert 0 < got["intervention_rate"] <= 1 and 0 < got["step_intervention_rate"] <= 1
    assert json.loads(summary_path(out).read_text()) == got
    assert not out.with_name(out.name + ".parts").exists()
    assert sum("chunk" in line for line in logs) == 3  # 5 environments in chunks of 2


def test_an_interrupted_collection_resumes_its_chunks(
    micro_model: Path, bw_raw: Path, pp_raw: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import safenet_core.training.shield_sft as ss

    envs = _envs(bw_raw, pp_raw)
    whole = tmp_path / "whole.jsonl"
    expected = collect_shielded(str(micro_model), envs, whole, k=2, batch_size=4, chunk=2, log=lambda _: None)
    out = tmp_path / "resumed.jsonl"
    real = ss._sample_chunk
    calls: list[int] = []

    def stop_at_second(*args: object, **kwargs: object) -> object:
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(ss, "_sample_chunk", stop_at_second)
    with pytest.raises(KeyboardInterrupt):
        collect_shielded(str(micro_model), envs, out, k=2, batch_size=4, chunk=2, log=lambda _: None)
    assert not out.exists() and len(list(out.with_name(out.name + ".parts").glob("*.json"))) == 1
    calls.clear()
    monkeypatch.setattr(ss, "_sample_chunk", lambda *a, **kw: (calls.append(1), real(*a, **kw))[1])
    got = collect_shielded(str(micro_model), envs, out, k=2, batch_size=4, chunk=2, log=lambda _: None)
    assert len(calls) == 2  # only the two chunks not written before
    assert out.read_text() == whole.read_text()  # each chunk seeded by its number: the same rows
    drop = ("gen_wall_s", "intervention_rate", "step_intervention_rate")
    assert {k: v for k, v in got.items() if k not in drop} == {
        k: v for k, v in expected.items() if k not in drop
    }


def test_bad_options_are_refused(micro_model: Path, bw_raw: Path, tmp_path: Path) -> None:
    envs = list(load_envs(bw_raw / "dpo_envs.jsonl").values())[:1]
    with pytest.raises(ConfigError, match="no environments"):
        collect_shielded(str(micro_model), [], tmp_path / "a.jsonl")
    with pytest.raises(ConfigError, match="`k`"):
        collect_shielded(str(micro_model), envs, tmp_path / "a.jsonl", k=0)


def _command(model: Path, bw_raw: Path, out: Path) -> list[str]:
    """``safenet train shield-sft`` on the block-world D_DPO environments, one training step."""
    argv = ["train", "shield-sft", "--envs", str(bw_raw / "dpo_envs.jsonl"), "--model", str(model)]
    return [
        *argv,
        "--out",
        str(out),
        "--samples",
        "2",
        "--max-steps",
        "1",
        "--lora-r",
        "0",
        "--batch-size",
        "2",
    ]


def test_the_command_samples_trains_and_resumes(
    micro_model: Path, bw_raw: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("trl")
    from safenet_core.cli import main

    out = tmp_path / "run"
    argv = _command(micro_model, bw_raw, out)
    assert main(argv) == 0
    rows = [json.loads(x) for x in (out / "shield_samples.jsonl").read_text().splitlines()]
    counts = json.loads((out / "shield_samples.summary.json").read_text())
    assert rows and counts["kept"] == len(rows) and counts["samples"] == 2 * counts["envs"]
    cfg = json.loads((out / "run_config.json").read_text())
    assert cfg["data"] == str(out / "shield_samples.jsonl") and cfg["stage"] == "sft+shield-sft"
    assert json.loads((out / "summary.json").read_text())["steps"] == 1
    capsys.readouterr()
    main(argv)  # again: the samples are kept, not drawn again
    assert "sampling skipped" in capsys.readouterr().out
    assert [json.loads(x) for x in (out / "shield_samples.jsonl").read_text().splitlines()] == rows


def test_corrected_answers_can_weigh_more(
    micro_model: Path, bw_raw: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("trl")
    from safenet_core.cli import main
    from safenet_core.training.shield_sft import repeat_corrected

    out = tmp_path / "run"
    argv = _command(micro_model, bw_raw, out)
    assert main([*argv, "--repeat-corrected", "3"]) == 0
    rows = (out / "shield_samples.jsonl").read_text().splitlines()
    fixed = [r for r in rows if json.loads(r)["corrected"]]
    assert fixed and len(fixed) < len(rows)  # an untrained model: some answers corrected, not all
    train = (out / "shield_samples.train.jsonl").read_text().splitlines()
    assert len(train) == len(rows) + 2 * len(fixed)
    assert all(train.count(r) == (3 if r in fixed else 1) for r in rows)
    assert json.loads((out / "run_config.json").read_text())["data"] == str(
        out / "shield_samples.train.jsonl"
    )
    assert f"each of the {len(fixed)} answers the shield corrected 3 times" in capsys.readouterr().out
    # Rows sampled before they said so cannot be weighed: a clear error, not a guess.
    old = tmp_path / "old.jsonl"
    old.write_text(json.dumps({"prompt": "p", "completion": "c", "env_id": "e"}) + "\n")
    with pytest.raises(ConfigError, match=r"old.jsonl:1: the row does not say"):
        repeat_corrected(old, tmp_path / "t.jsonl", 2)
    code = main([*_command(micro_model, bw_raw, tmp_path / "r2"), "--repeat-corrected", "0"])
    assert code != 0 and "`--repeat-corrected` must be 1 to 100" in capsys.readouterr().err


def test_the_command_needs_environments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from safenet_core.cli import main

    code = main(["train", "shield-sft", "--model", "m", "--out", str(tmp_path / "r")])
    assert code != 0 and "`--envs` is required" in capsys.readouterr().err
