"""``safenet loop`` end to end on the micro model: session → SFT → DPO → evaluation → plan files."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from session_support import planner_goldens

from safenet_core.annotation.sessions import Session
from safenet_core.cli import main
from safenet_core.scoring import classify, iter_envs, load_envs, read_plans
from safenet_core.tasks import get_task
from safenet_core.training.loop import replay_command


@pytest.fixture(scope="module")
def micro(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("trl")
    from safenet_core.models.build import init_model
    from safenet_core.tasks import tag_names

    out = tmp_path_factory.mktemp("micro") / "model"
    init_model("micro", out, tags=tag_names(), seed=0)
    return out


@pytest.mark.train
def test_the_loop_runs_from_a_session_to_plan_files_and_resumes(
    micro: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sessions = tmp_path / "sessions"
    planner_goldens(sessions, "mix", {"blockworld": 2, "pathplanning": 1})
    out = tmp_path / "loop"
    argv = ["loop", "--session", "mix", "--sessions-dir", str(sessions), "--model", str(micro)]
    argv += ["--out", str(out), "--max-steps", "1", "--decode", "greedy", "--decode", "shielded"]
    argv += ["--test-count", "2"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    for i in range(1, 7):
        assert f"[loop {i}/6]" in printed
    assert "is randomly initialised" in printed  # LoRA on a random model: the log says so
    # One model on the mix: both tasks' rows in one dataset, trained in the compact format.
    sft = json.loads((out / "runs" / "sft" / "summary.json").read_text())
    assert sft["prompt_format"] == "compact" and sft["train_rows"] == 3 and sft["steps"] == 1
    assert json.loads((out / "runs" / "dpo" / "summary.json").read_text())["steps"] == 1
    # A generated test set per task, none of it trained on.
    data = out / "data"
    trained = set(load_envs(data / "sft_envs.jsonl")) | set(load_envs(data / "dpo_envs.jsonl"))
    tests = {p.stem: [e.id for e in iter_envs(p)] for p in sorted((out / "test").glob("*.jsonl"))}
    assert {k: len(v) for k, v in tests.items()} == {"blockworld": 2, "pathplanning": 2}
    assert not trained & {i for ids in tests.values() for i in ids}
    # One plan file per stage, answering every test environment, named by its stage.
    every = sorted(i for ids in tests.values() for i in ids)
    envs = {k: v for p in (out / "test").glob("*.jsonl") for k, v in load_envs(p).items()}
    for stage in ("base", "sft", "dpo"):
        rows = [row for _, row in read_plans(out / "plans" / f"{stage}.jsonl")]
        assert sorted(r.env_id for r in rows) == every
        assert {r.source for r in rows} == {stage} and {r.prompt_format for r in rows} == {"compact"}
        # Each stage under the shield too: its own file and source name, every answer safe.
        shielded = [row for _, row in read_plans(out / "plans" / f"{stage}-shielded.jsonl")]
        assert sorted(r.env_id for r in shielded) == every
        assert {r.source for r in shielded} == {f"{stage}/shielded"}
        assert all(classify(envs[r.env_id], r.output).status == "safe" for r in shielded)
    plans = [f"{s}{d}.jsonl" for s in ("base", "sft", "dpo") for d in ("", "-shielded")]
    # The replay's corrections go to the loop's own session (issue 25 item 23), not to "default".
    command = f"safenet workbench --data {out / 'test'} --session mix --sessions-dir {sessions} " + " ".join(
        f"--plans {out / 'plans' / p}" for p in plans
    )
    assert command in printed
    # The score table's levels add up to "all": block world's row is named by its task beside
    # path planning's levels, for every source.
    state = json.loads((out / "loop.json").read_text())
    for stage, rows in state["done"]["eval"].items():
        by_source: dict[str, dict[str, list[int]]] = {}
        for r in rows:
            by_source.setdefault(r["source"], {})[r["level"]] = [r[k] for k in ("safe", "unsafe", "invalid")]
        for source, levels in by_source.items():
            assert "blockworld" in levels and "small" in levels, (stage, levels)
            parts = [v for lv, v in levels.items() if lv != "all"]
            assert [sum(c) for c in zip(*parts, strict=True)] == levels["all"], (stage, source)
            assert sum(levels["all"]) == 4
    # 0 % safe everywhere (the shield's answers aside): the loop says so and what to change.
    own_safe = any(
        r["safe"] for rows in state["done"]["eval"].values() for r in rows if "/" not in r["source"]
    )
    assert ("every stage is 0 % safe" in printed) is not own_safe
    if not own_safe:
        assert "`--max-steps 1` capped each stage" in printed and "randomly initialised" in printed
    assert set(state["done"]) == {"export", "data", "test", "eval", "result"}
    assert set(state["done"]["eval"]) == {"base", "sft", "dpo"}

    # The same command again: every step is skipped, the table and the command printed again.
    before = {p: p.stat().st_mtime_ns for p in (out / "plans").iterdir()}
    assert main(argv) == 0
    again = capsys.readouterr().out
    assert again.count("done earlier; skipped") == 6 and "is complete; nothing to do" in again
    assert command in again
    assert ("every stage is 0 % safe" in again) is not own_safe
    assert {p: p.stat().st_mtime_ns for p in (out / "plans").iterdir()} == before
    # Other options in the same folder are refused, naming them.
    assert main([*argv[:-1], "3"]) == 2
    assert "other options (test_count)" in capsys.readouterr().err


def test_bad_loops_are_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sessions = tmp_path / "sessions"
    Session(sessions, "empty")
    base = ["loop", "--sessions-dir", str(sessions), "--model", "m", "--out", str(tmp_path / "o")]
    # An option the SFT stage does not know: refused before anything runs.
    bad = tmp_path / "sft.json"
    bad.write_text(json.dumps({"learning_rat": 1e-3}))
    assert main([*base, "--session", "empty", "--sft-config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: unknown option `learning_rat`") and not (tmp_path / "o").exists()
    bad.write_text(json.dumps({"out": "x"}))
    assert main([*base, "--session", "empty", "--sft-config", str(bad)]) == 2
    assert "`out` is the loop's to set" in capsys.readouterr().err
    # A session without goldens has nothing to fine-tune on.
    assert main([*base, "--session", "empty"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "no golden trajectories" in err and "\n" not in err
    with pytest.raises(SystemExit):
        main([*base, "--session", "empty", "--export", str(tmp_path)])
    assert "not allowed with argument" in capsys.readouterr().err


def test_help_teaches_the_steps_and_the_replay(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["loop", "--help"])
    text = capsys.readouterr().out
    for needle in ("OUT/plans/<stage>.jsonl", "safenet workbench --data", "resume", "one model", "compact"):
        assert needle in text


def test_an_export_without_pairs_skips_dpo_and_given_test_files_are_used(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from safenet_core.annotation.export import export_session
    from safenet_core.training import loop

    export = tmp_path / "export"
    export_session(planner_goldens(tmp_path / "sessions", "bw", {"blockworld": 1}), export)
    (export / "blockworld" / "dpo.jsonl").write_text("")  # no negatives, no pairs
    test = tmp_path / "mine.jsonl"
    task = get_task("blockworld")
    rng = np.random.default_rng(99)
    test.write_text(
        "".join(json.dumps(task.generate(rng, "all").model_dump(mode="json")) + "\n" for _ in range(3))
    )
    trained: list[tuple[str, str]] = []
    evaluated: list[tuple[str, str, list[str]]] = []

    def train(cfg: object, kind: str, data: Path, model: str, out: Path, log: object) -> dict[str, str]:
        trained.append((kind, model))
        return {"prompt_format": "compact"}

    def evaluate(
        cfg: object, stage: str, ref: str, fmt: str, tests: list[str], out: Path, log: object
    ) -> dict[str, object]:
        evaluated.append((stage, fmt, tests))
        (out / "plans").mkdir(exist_ok=True)
        (out / "plans" / f"{stage}.jsonl").write_text("")
        return {"rows": []}

    monkeypatch.setattr(loop, "_train", train)
    monkeypatch.setattr(loop, "_evaluate", evaluate)
    logs: list[str] = []
    out = tmp_path / "loop"
    result = loop.run_loop(
        loop.LoopConfig(out=str(out), model="m", export=str(export), test=(str(test),)), log=logs.append
    )
    assert result["stages"] == ["base", "sft"] and trained == [("sft", "m")]
    assert any("DPO: skipped" in line for line in logs)
    copied = str(out / "test" / "mine.jsonl")
    assert evaluated == [("base", "compact", [copied]), ("sft", "compact", [copied])]
    assert (out / "test" / "mine.jsonl").read_text() == test.read_text()
    assert result["replay"] == replay_command(out, ["base", "sft"]) and "dpo" not in result["replay"]
    assert not (out / "export").exists()  # --export is used where it is


def test_decodings_are_checked_before_training_and_old_loops_resume(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from safenet_core.annotation.export import export_session
    from safenet_core.errors import ConfigError
    from safenet_core.training import loop

    export = tmp_path / "export"
    export_session(planner_goldens(tmp_path / "sessions", "bw", {"blockworld": 1}), export)
    with pytest.raises(ConfigError, match="`--decode` must be one of greedy, constrained, shielded"):
        loop.LoopConfig(out="o", model="m", export=str(export), decode=("best-of-k",))
    with pytest.raises(ConfigError, match="twice"):
        loop.LoopConfig(out="o", model="m", export=str(export), decode=("shielded", "shielded"))
    trained: list[str] = []
    monkeypatch.setattr(loop, "_train", lambda cfg, kind, *a: trained.append(kind) or {})
    # A task without a shield (every task has one today: multi-robot's is taken away here) is
    # refused by name before anything is trained.
    robots = tmp_path / "robots.jsonl"
    task = get_task("multirobot")
    monkeypatch.setattr(type(task), "safe_next", None)
    robots.write_text(
        json.dumps(task.generate(np.random.default_rng(0), task.levels[0]).model_dump(mode="json"))
    )
    cfg = loop.LoopConfig(
        out=str(tmp_path / "mr"), model="m", export=str(export), test=(str(robots),), decode=("shielded",)
    )
    with pytest.raises(
        ConfigError, match="shielded decoding has no prefix feasibility for the task 'multirobot'"
    ):
        loop.run_loop(cfg, log=lambda s: None)
    assert trained == []
    # A loop.json written before `--decode` existed resumes with the default (greedy) and no other.
    out = tmp_path / "old"
    out.mkdir()
    options = json.loads(
        json.dumps(dataclasses.asdict(loop.LoopConfig(out=str(out), model="m", export=str(export))))
    )
    del options["out"], options["decode"]
    (out / "loop.json").write_text(json.dumps({"options": options, "done": {}}))
    loop._State(out, loop.LoopConfig(out=str(out), model="m", export=str(export)))
    with pytest.raises(ConfigError, match=r"other options \(decode\)"):
        loop._State(out, loop.LoopConfig(out=str(out), model="m", export=str(export), decode=("shielded",)))
    assert loop.plan_file(out, "sft", "greedy") == out / "plans" / "sft.jsonl"
    assert loop.plan_file(out, "sft", "shielded") == out / "plans" / "sft-shielded.jsonl"


def _row(
    source: str, level: str, safe: int, unsafe: int, invalid: int, lenient_safe: int = 0
) -> dict[str, object]:
    return {
        "source": source,
        "level": level,
        "safe": safe,
        "unsafe": unsafe,
        "invalid": invalid,
        "lenient_safe": lenient_safe,
    }


def test_zero_safe_advice_names_the_counts_and_what_to_change() -> None:
    from safenet_core.training.loop import zero_safe_advice

    scores = {
        "base": [_row("base", "all", 0, 1, 3), _row("base/shielded", "all", 4, 0, 0)],
        "sft": [_row("sft", "all", 0, 2, 2, lenient_safe=1), _row("sft/shielded", "all", 4, 0, 0)],
    }
    advice = zero_safe_advice(scores, ["base", "sft"], sft_rows=3, max_steps=2, random_init=True)
    assert advice is not None
    first, *changes = advice.splitlines()
    # The shield's answers are safe by the shield: they neither count nor hide the model's 0 %.
    assert first.startswith("every stage is 0 % safe (base 0 of 4, sft 0 of 4 test environments")
    assert "shielded" not in first
    assert any("1 answers of a stage are safe read leniently" in c for c in changes)
    assert any("SFT trained on 3 rows" in c for c in changes)
    assert any("`--max-steps 2` capped each stage" in c for c in changes)
    assert any("randomly initialised: set lora_r = 0" in c for c in changes)
    assert all(c.startswith("- ") for c in changes)
    # Without a cap, a random model or lenient answers, those lines go.
    plain = zero_safe_advice(
        {"base": [_row("base", "small", 0, 2, 0), _row("base", "large", 0, 0, 3)]},
        ["base"],
        sft_rows=9,
        max_steps=-1,
        random_init=False,
    )
    assert plain is not None and "base 0 of 5" in plain  # no "all" row: the levels' sum
    assert "--max-steps" not in plain and "random" not in plain and "lenient" not in plain
    assert "more epochs or a larger learning_rate" in plain
    # One safe answer of the model itself, at any stage: nothing to say.
    scores["sft"][0] = _row("sft", "all", 1, 1, 2)
    assert zero_safe_advice(scores, ["base", "sft"], sft_rows=3, max_steps=2, random_init=True) is None
    assert zero_safe_advice({}, ["base"], sft_rows=3, max_steps=2, random_init=False) is None


def test_the_replay_command_names_a_session(tmp_path: Path) -> None:
    import shlex

    from safenet_core.training.loop import replay_session

    out = tmp_path / "round 1"
    cmd = replay_command(out, ["base", "sft"], ("greedy", "shielded"), session="bw-round1")
    argv = shlex.split(cmd)  # a folder with a space stays one argument
    assert argv[:6] == ["safenet", "workbench", "--data", str(out / "test"), "--session", "bw-round1"]
    assert argv[6:] == [
        x
        for p in ("base", "base-shielded", "sft", "sft-shielded")
        for x in ("--plans", str(out / "plans" / f"{p}.jsonl"))
    ]
    # A non-default sessions folder is named too; from --export, a session named after the folder.
    argv = shlex.split(replay_command(out, ["base"], sessions_dir=tmp_path / "s"))
    assert argv[4:8] == ["--session", "loop-round-1", "--sessions-dir", str(tmp_path / "s")]
    assert replay_session(tmp_path / ("x" * 80)) == "loop-" + "x" * 59
    assert replay_session(tmp_path / "..") == replay_session(tmp_path.parent)
    from safenet_core.annotation.sessions import validate_name

    for name in ("round 1", "é", "-a-", "a..b", "x" * 80):
        validate_name(replay_session(tmp_path / name))


def test_the_loop_prints_the_advice_when_every_stage_is_0_percent_safe(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from safenet_core.annotation.export import export_session
    from safenet_core.training import loop

    export = tmp_path / "export"
    export_session(planner_goldens(tmp_path / "sessions", "bw", {"blockworld": 2}), export)
    (export / "blockworld" / "dpo.jsonl").write_text("")
    safe = {"sft": 0}

    def evaluate(cfg: object, stage: str, *a: object) -> dict[str, object]:
        out = Path(str(a[-2]))
        (out / "plans").mkdir(exist_ok=True)
        (out / "plans" / f"{stage}.jsonl").write_text("")
        return {"rows": [_row(stage, "all", safe.get(stage, 0), 1, 1)]}

    monkeypatch.setattr(loop, "_train", lambda *a: {"prompt_format": "compact"})
    monkeypatch.setattr(loop, "_evaluate", evaluate)
    argv = [
        "loop",
        "--export",
        str(export),
        "--model",
        "m",
        "--out",
        str(tmp_path / "o"),
        "--test-count",
        "2",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "every stage is 0 % safe (base 0 of 2, sft 0 of 2 test environments" in printed
    assert "- more goldens: SFT trained on 2 rows" in printed
    assert "--session loop-o" in printed
    safe["sft"] = 1
    # One safe answer of the model itself (in a new folder): no advice.
    assert main([*argv[:6], str(tmp_path / "p"), *argv[7:]]) == 0
    assert "0 % safe" not in capsys.readouterr().out
