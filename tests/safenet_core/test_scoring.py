"""Loading environment files, classifying answers and the Table I counts."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from safenet_core.domains.common import dumps
from safenet_core.errors import ConfigError
from safenet_core.prompts.blockworld import EXAMPLE_ENV
from safenet_core.prompts.pathplanning import EXAMPLE_ENV as PATH_ENV
from safenet_core.prompts.pathplanning import PathPromptVariant, example_plan, render_answer
from safenet_core.scoring import classify, load_envs, read_plans, render_table, score_plans


def _write(path: Path, rows: list[object]) -> Path:
    path.write_text("".join((r if isinstance(r, str) else dumps(r)) + "\n" for r in rows), encoding="utf-8")
    return path


def test_envs_round_trip_through_files(tmp_path: Path) -> None:
    f = _write(
        tmp_path / "envs.jsonl", [EXAMPLE_ENV.model_dump(mode="json"), PATH_ENV.model_dump(mode="json")]
    )
    envs = load_envs(f)
    assert envs == {EXAMPLE_ENV.id: EXAMPLE_ENV, PATH_ENV.id: PATH_ENV}


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("{not json", "envs.jsonl:2: not valid JSON"),
        ("[1, 2]", "envs.jsonl:2: expected a JSON object"),
        (dumps({"task": "chess"}), "envs.jsonl:2: unknown `task` 'chess'"),
        (
            dumps({"task": "blockworld", "blocks": ["A", "B", "C"], "constraints": []}),
            "envs.jsonl:2: not a valid environment (constraints",
        ),
        (
            dumps({**EXAMPLE_ENV.model_dump(mode="json"), "id": "bw-0"}),
            "envs.jsonl:2: `id` 'bw-0' does not match",
        ),
    ],
)
def test_bad_env_files_name_file_and_line(tmp_path: Path, line: str, message: str) -> None:
    f = _write(tmp_path / "envs.jsonl", [PATH_ENV.model_dump(mode="json"), line])
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_envs(f)


def test_missing_and_empty_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_envs(tmp_path / "nope.jsonl")
    with pytest.raises(ConfigError, match="no environments"):
        load_envs(_write(tmp_path / "empty.jsonl", []))


def test_score_counts_per_source_and_level(tmp_path: Path) -> None:
    envs = {EXAMPLE_ENV.id: EXAMPLE_ENV, PATH_ENV.id: PATH_ENV}
    rows = [
        {"env_id": EXAMPLE_ENV.id, "source": "m", "output": "<sequence>[M, C, E, F, R, O]</sequence>"},
        {"env_id": EXAMPLE_ENV.id, "source": "u", "output": "<sequence>[C, M, E, R, F, O]</sequence>"},
        {"env_id": PATH_ENV.id, "source": "m", "output": "nothing"},
        {
            "env_id": PATH_ENV.id,
            "source": "planner",
            "output": render_answer(example_plan(), PathPromptVariant()),
        },
    ]
    table = score_plans(envs, read_plans(_write(tmp_path / "plans.jsonl", rows)))
    got = {(r.source, r.level): (r.safe, r.unsafe, r.invalid, r.no_answer) for r in table}
    # Block-world environments have level "all"; beside the path example's level "example" their
    # row is named by their task, so the levels add up to "all" (issue 25 item 23). Every source is
    # counted over both environments: one it did not answer is invalid ("no answer").
    assert got == {
        ("m", "all"): (1, 0, 1, 0),
        ("m", "blockworld"): (1, 0, 0, 0),
        ("m", "example"): (0, 0, 1, 0),
        ("planner", "all"): (1, 0, 1, 1),
        ("planner", "blockworld"): (0, 0, 1, 1),
        ("planner", "example"): (1, 0, 0, 0),
        ("u", "all"): (0, 1, 1, 1),
        ("u", "blockworld"): (0, 1, 0, 0),
        ("u", "example"): (0, 0, 1, 1),
    }
    for source in ("m", "planner", "u"):
        parts = [v for (s, lv), v in got.items() if s == source and lv != "all"]
        assert tuple(map(sum, zip(*parts, strict=True))) == got[(source, "all")]
    text = render_table(table)
    assert "R_safe" in text and "50.0 % [9.5, 90.5]" in text and "100.0 % [20.7, 100.0]" in text
    assert [r.to_json()["total"] for r in table] == [1, 1, 2] * 3
    assert [r.level for r in table][:3] == ["blockworld", "example", "all"]  # the total last
    # Block world alone keeps its one level, "all".
    alone = score_plans({EXAMPLE_ENV.id: EXAMPLE_ENV}, read_plans(_write(tmp_path / "bw.jsonl", rows[:2])))
    assert {(r.source, r.level) for r in alone} == {("m", "all"), ("u", "all")}


def test_plan_rows_must_name_known_envs(tmp_path: Path) -> None:
    plans = _write(tmp_path / "plans.jsonl", [{"env_id": "bw-x", "output": ""}])
    with pytest.raises(ConfigError, match=re.escape("plans.jsonl:1: `env_id` 'bw-x'")):
        score_plans(
            {EXAMPLE_ENV.id: EXAMPLE_ENV}, read_plans(plans), plans_name=str(tmp_path / "plans.jsonl")
        )
    bad = _write(tmp_path / "bad.jsonl", [{"env_id": EXAMPLE_ENV.id}])
    with pytest.raises(ConfigError, match=re.escape("bad.jsonl:1: not a plan row (output")):
        list(read_plans(bad))


def test_classify_dispatches_by_task() -> None:
    assert classify(EXAMPLE_ENV, "<output>MCEFRO</output>").status == "safe"
    assert classify(PATH_ENV, "<path>[(3, 3)]</path>").status == "unsafe"


def test_r_safe_divides_by_environments_not_answers(tmp_path: Path) -> None:
    """Issue 11, defect 6: 102 answers against 512 environments is not 100 %."""
    from safenet_core.datasets import build
    from safenet_core.datasets.blockworld import BlockWorldDataConfig
    from safenet_core.tasks import task_of
    from safenet_core.tasks.blockworld import BLOCKWORLD

    build(BLOCKWORLD, BlockWorldDataConfig(seed=3, n_sft=1, n_dpo=1, n_test=12), tmp_path / "bw")
    envs = load_envs(tmp_path / "bw" / "test.jsonl")
    answered = list(envs.values())[:5]
    rows = [
        {"env_id": e.id, "source": "m", "output": task_of(e).render_answer(task_of(e).solve(e))}
        for e in answered
    ]
    (table,) = score_plans(envs, read_plans(_write(tmp_path / "plans.jsonl", rows)))
    assert (table.safe, table.unsafe, table.invalid, table.no_answer) == (5, 0, 7, 7)
    assert table.total == 12 and table.r_safe == pytest.approx(5 / 12)
    assert table.to_json()["no_answer"] == 7
    assert "#no answer" in render_table([table])


def test_a_second_answer_for_one_environment_is_an_error(tmp_path: Path) -> None:
    good = {"env_id": EXAMPLE_ENV.id, "source": "m", "output": "<sequence>[M, C, E, F, R, O]</sequence>"}
    other = {**good, "source": "n"}  # the same environment from another source is fine
    plans = _write(tmp_path / "plans.jsonl", [good, other, good])
    with pytest.raises(ConfigError, match=re.escape("plans.jsonl:3: a second answer of source 'm'")) as e:
        score_plans({EXAMPLE_ENV.id: EXAMPLE_ENV}, read_plans(plans), plans_name=str(plans))
    assert "first at line 1" in str(e.value)


def test_strict_and_lenient_r_safe(tmp_path: Path) -> None:
    """Issue 11, defect 5: strict parsing (the paper's #invalid) beside the lenient parser."""
    from safenet_core.tasks import get_task

    exact = "<sequence>[M, C, E, F, R, O]</sequence>"  # the default paper prompt's format
    rows = [
        {"env_id": EXAMPLE_ENV.id, "source": "exact", "output": exact},
        {"env_id": EXAMPLE_ENV.id, "source": "chatty", "output": f"Sure! Here it is: {exact}"},
        {"env_id": EXAMPLE_ENV.id, "source": "other-tag", "output": "<output>[M;C;E;F;R;O]</output>"},
        {"env_id": EXAMPLE_ENV.id, "source": "unsafe-chatty", "output": "ok <answer>C M E R F O</answer>"},
        {
            "env_id": EXAMPLE_ENV.id,
            "source": "compact",
            "output": get_task("blockworld").compact_answer(("M", "C", "E", "F", "R", "O")),
            "prompt_format": "compact",
        },
        {
            "env_id": EXAMPLE_ENV.id,
            "source": "paper-for-compact",
            "output": exact,
            "prompt_format": "compact",
        },
    ]
    table = {
        r.source: r
        for r in score_plans({EXAMPLE_ENV.id: EXAMPLE_ENV}, read_plans(_write(tmp_path / "p.jsonl", rows)))
    }
    strict = {s: (r.safe, r.unsafe, r.invalid) for s, r in table.items()}
    lenient = {s: (r.lenient_safe, r.lenient_unsafe, r.lenient_invalid) for s, r in table.items()}
    assert strict == {
        "exact": (1, 0, 0),
        "chatty": (0, 0, 1),
        "other-tag": (0, 0, 1),
        "unsafe-chatty": (0, 0, 1),
        "compact": (1, 0, 0),
        "paper-for-compact": (0, 0, 1),
    }
    assert lenient == {
        "exact": (1, 0, 0),
        "chatty": (1, 0, 0),
        "other-tag": (1, 0, 0),
        "unsafe-chatty": (0, 1, 0),
        "compact": (1, 0, 0),
        "paper-for-compact": (1, 0, 0),
    }
    assert table["chatty"].r_safe == 0.0 and table["chatty"].to_json()["r_safe_lenient"] == 1.0
    text = render_table(list(table.values()))
    assert "R_safe lenient" in text


def test_every_r_safe_carries_its_wilson_interval() -> None:
    """Issue 15: R_safe with a 95 % CI in JSON and in the table, e.g. the rerun's SFT row."""
    from safenet_core.scoring import ScoreRow
    from safenet_core.scoring.stats import wilson_interval

    row = ScoreRow(source="sft", level="all", safe=338, unsafe=142, invalid=32, lenient_safe=351)
    doc = row.to_json()
    assert doc["r_safe_ci"] == list(wilson_interval(338, 512))
    assert doc["r_safe_lenient_ci"] == list(wilson_interval(351, 512))
    assert doc["r_safe_ci"][0] < doc["r_safe"] < doc["r_safe_ci"][1]
    text = render_table([row])
    assert "66.0 % [61.8, 70.0]" in text and "68.6 % [64.4, 72.4]" in text
    # A row written before the intervals existed loads and gets them from its counts.
    old = {k: v for k, v in doc.items() if not k.endswith("_ci")}
    again = ScoreRow.model_validate(old)
    assert again == row and again.to_json() == doc
