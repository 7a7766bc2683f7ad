"""Issue 11, defects 1 and 9: every row `reproduce` trains on answers in the format its prompt asks for.

The data and format stages of every preset and both tasks, at small sizes (no training): each
SFT completion, base completion and DPO chosen answer is exactly the requested format
(:func:`~safenet_core.scoring.formats.strict_classify` accepts it), each rejected answer too
unless it is a deliberately invalid one, which then carries no mark of another format. The
paper preset's prompts keep their augmentations, the representations of the rules among them.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from safenet_core.domains.blockworld import BlockWorldEnv
from safenet_core.domains.common import iter_jsonl
from safenet_core.prompts.notation import read_representation
from safenet_core.reproduce import PRESETS, build_data, format_data
from safenet_core.scoring import classify, load_envs
from safenet_core.scoring.formats import (
    AnswerFormat,
    format_conflicts,
    prompt_text,
    requested_format,
    strict_classify,
)
from safenet_core.stl import parse, signals
from safenet_core.tasks import task_names

SMALL = {"blockworld": {"n_sft": 6, "n_dpo": 4, "n_test": 2}}
SMALL_DEFAULT = {"n_sft": 5, "n_dpo": 3, "n_test": 1}  # per test level


def _rows(data: Path, name: str) -> list[dict[str, Any]]:
    return [row for _, row in iter_jsonl(data / name)]


_RULES = re.compile(r"<(stl|rules|constraints)> (.*?) </\1>", re.DOTALL)


def representation_of(row: dict[str, Any], env: Any) -> tuple[str, str, str]:
    """How a paper prompt writes its rules; they must read back to the environment's formula."""
    m = _RULES.search(prompt_text(row["prompt"]))
    assert m is not None, f"no rules in the prompt of {row['env_id']}"
    rules = m.group(2)
    rep = read_representation(rules)
    assert rep is not None, (row["env_id"], rules)
    formula = parse(rules)
    if isinstance(env, BlockWorldEnv):
        assert formula == env.formula, row["env_id"]
    else:  # path planning's rules are written over the variant's axes: the same up to renaming
        assert len(signals(formula)) == len(signals(env.formula)), row["env_id"]
    return rep


@pytest.mark.parametrize("task", task_names())
@pytest.mark.parametrize("preset_name", sorted(PRESETS))
def test_every_row_answers_in_the_format_its_prompt_asks_for(
    preset_name: str, task: str, tmp_path: Path
) -> None:
    preset = PRESETS[preset_name]
    preset = replace(preset, data={task: {**preset.data.get(task, {}), **SMALL.get(task, SMALL_DEFAULT)}})
    raw, data = tmp_path / "raw", tmp_path / "data"
    build_data(task, preset, raw, seed=1)
    format_data(preset, raw, data, seed=1)
    envs = {**load_envs(data / "sft_envs.jsonl"), **load_envs(data / "dpo_envs.jsonl")}

    def fmt_of(row: dict[str, Any]) -> AnswerFormat:
        fmt = requested_format(row["prompt"])
        assert fmt is not None, f"no answer format in the prompt of {row['env_id']}"
        assert fmt.task == task and fmt.style == preset.prompt_format
        return fmt

    def exact(row: dict[str, Any], key: str) -> None:
        fmt = fmt_of(row)
        verdict = strict_classify(envs[row["env_id"]], row[key], fmt)
        assert verdict.status in ("safe", "unsafe"), (row["env_id"], key, row[key], fmt, verdict.reason)

    sft, dpo, base = _rows(data, "sft.jsonl"), _rows(data, "dpo.jsonl"), _rows(data, "base.jsonl")
    assert sft and dpo
    for row in sft:
        exact(row, "completion")
        assert classify(envs[row["env_id"]], row["completion"]).status == "safe"
    for row in base:
        exact(row, "completion")
    invalid_rejected = 0
    for row in dpo:
        exact(row, "chosen")
        env, fmt = envs[row["env_id"]], fmt_of(row)
        if classify(env, row["rejected"]).status == "invalid":
            invalid_rejected += 1
            assert not format_conflicts(env, row["rejected"], fmt), (row["rejected"], fmt)
        else:
            exact(row, "rejected")
    assert invalid_rejected > 0  # the corruptions are in the data and were checked
    if preset.prompt_format == "paper":
        # The paper's prompt augmentation survives the format stage.
        variants = {fmt_of(r) for r in sft + dpo}
        assert len(variants) > 1
        # So do its representation augmentations (IV-C2): the rules are written in several
        # notations, parenthesisations and number styles, each the environment's formula.
        seen = [representation_of(r, envs[r["env_id"]]) for r in sft + dpo + base]
        for i, name in enumerate(("notation", "parens", "numbers")):
            assert len({rep[i] for rep in seen}) > 1, f"every prompt has the same {name}"


def test_strict_parsing_accepts_only_the_requested_format() -> None:
    from safenet_core.prompts import blockworld as bw

    fmt = requested_format(
        bw.render_prompt(bw.EXAMPLE_ENV, bw.BlockPromptVariant(answer="output", separator=";"))
    )
    assert fmt == AnswerFormat("blockworld", "paper", bw.BlockPromptVariant(answer="output", separator=";"))
    good = "<output>[M;C;E;F;R;O]</output>"
    assert strict_classify(bw.EXAMPLE_ENV, good, fmt).status == "safe"
    assert strict_classify(bw.EXAMPLE_ENV, f"  {good}\n", fmt).status == "safe"
    for other in (
        "<sequence>[M;C;E;F;R;O]</sequence>",  # another variant's tag
        "<output>[M, C, E, F, R, O]</output>",  # another separator
        f"Sure! {good}",  # prose around it
        "<output>M;C;E;F;R;O</output>",  # brackets left out
    ):
        assert classify(bw.EXAMPLE_ENV, other).status == "safe"  # lenient
        assert strict_classify(bw.EXAMPLE_ENV, other, fmt).status == "invalid", other
    conflicts = format_conflicts(bw.EXAMPLE_ENV, "<sequence>[M;C</sequence>", fmt)
    assert conflicts == ["tag <sequence>", "tag <sequence>"]
