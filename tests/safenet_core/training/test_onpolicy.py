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


def _flawed_plans(task, env, rng):  # type: ignore[no-untyped-def]
    good = task.canonical_plan(env)
    plans = [task.random_plan(env, rng) for _ in range(6)]
    if good is not None:
        plans += [task.perturb(env, good, rng, kind) for kind in range(3)]
    return plans


@pytest.mark.parametrize("task_name", ["pathplanning", "blockworld"])
def test_repair_splits_a_plan_at_its_first_infeasible_step_and_completes_the_rest_safely(
    task_name: str,
) -> None:
    import numpy as np

    from safenet_core.tasks import get_task
    from safenet_core.tasks.base import END
    from safenet_core.training.onpolicy import repair

    task = get_task(task_name)
    rng = np.random.default_rng(0)
    repaired = 0
    for i in range(30):
        env = task.generate(rng, task.levels[i % len(task.levels)])
        good = task.canonical_plan(env)
        if good is not None:
            assert repair(env, good) is None  # a safe plan has nothing to repair
        for plan in _flawed_plans(task, env, rng):
            fixed = repair(env, plan)
            if task.check(env, plan).status == "safe":
                assert fixed is None
                continue
            if fixed is None:  # only where the environment has no safe plan at all
                assert task.safe_next(env, [], None) == frozenset() or good is None
                continue
            chosen, rejected = fixed
            repaired += 1
            assert task.check(env, chosen).status == "safe"
            # The rejected plan is the sample up to its first step that leaves every safe
            # completion (or the sample itself, when stopping there was the mistake) ...
            assert tuple(plan[: len(rejected)]) == rejected
            head, last = rejected[:-1], rejected[-1]
            allowed = task.safe_next(
                env, list(rejected[:-1] if len(rejected) < len(plan) else rejected), None
            )
            if len(rejected) < len(plan) or rejected != tuple(plan):
                assert last not in task.safe_next(env, list(head), None)
            else:
                assert END not in allowed
            # ... and the chosen plan shares everything before that step.
            assert chosen[: len(head)] == head
            assert all(s in task.safe_next(env, list(chosen[:j]), None) for j, s in enumerate(chosen))
    assert repaired > 20


def test_repaired_pairs_give_each_sample_its_own_safe_chosen_answer(
    micro_base: Path, pp_raw: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import types

    import numpy as np

    import safenet_core.evaluation.generate as generate
    from safenet_core.training.onpolicy import sample_pairs

    envs = load_envs(pp_raw / "dpo_envs.jsonl")
    rng = np.random.default_rng(1)
    by_prompt = {}
    for env in envs.values():
        task = task_of(env)
        by_prompt[task.compact_prompt(env)] = [
            task.compact_answer(p) for p in _flawed_plans(task, env, rng)[:4]
        ]

    def samples(model, tok, prompts, **kw):  # type: ignore[no-untyped-def]
        # The micro model writes nothing that parses: its samples are flawed plans instead.
        return [by_prompt[p] for p in prompts], types.SimpleNamespace(wall_s=0.0)

    monkeypatch.setattr(generate, "generate_texts", samples)
    out = tmp_path / "pairs.jsonl"
    summary = sample_pairs(
        str(micro_base), list(envs.values()), out, k=4, chosen="repaired", cut=False, log=lambda s: None
    )
    assert summary["chosen"] == "repaired"
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    own = 0
    for r in rows:
        env = envs[r["env_id"]]
        task = task_of(env)
        assert classify(env, r["chosen"]).status == "safe"
        assert r["chosen"] != r["rejected"]
        if r["chosen"] != task.compact_answer(task.canonical_plan(env)):
            own += 1
            # Repaired: the rejected plan ends at its first infeasible step (or its premature
            # end), and its own chosen plan agrees with it on every cell before that step.
            chosen, rejected = task.parse(r["chosen"]).plan, task.parse(r["rejected"]).plan
            assert chosen is not None and rejected is not None
            assert classify(env, r["rejected"]).status != "safe"
            head = (
                rejected
                if len(rejected) < len(chosen) and chosen[: len(rejected)] == rejected
                else rejected[:-1]
            )
            assert chosen[: len(head)] == head
    assert own > 0 and rows
    canonical = sample_pairs(
        str(micro_base), list(envs.values()), tmp_path / "c.jsonl", k=4, log=lambda s: None
    )
    assert canonical["chosen"] == "canonical"
    with pytest.raises(ConfigError, match="`chosen`"):
        sample_pairs(str(micro_base), list(envs.values()), tmp_path / "x.jsonl", chosen="best")  # type: ignore[arg-type]


def test_shielded_pairs_prefer_the_models_own_shielded_twin(
    micro_base: Path, bw_raw: Path, tmp_path: Path
) -> None:
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model
    from safenet_core.scoring.formats import prompt_for, prompt_format_of, strict_classify
    from safenet_core.training.onpolicy import sample_pairs

    envs = list(load_envs(bw_raw / "dpo_envs.jsonl").values())
    out = tmp_path / "pairs.jsonl"
    summary = sample_pairs(str(micro_base), envs, out, k=1, chosen="shielded", log=lambda s: None)
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    # The untrained micro model writes nothing safe greedily; under the shield every answer is.
    assert summary["samples"]["safe"] == 0 and rows
    shielded = summary["shielded"]
    assert shielded["own"] + shielded["fallback"] == len(rows) and shielded["own"] > 0
    assert shielded["cut"] + shielded["not_safe"] + shielded["not_exact"] <= shielded["fallback"]
    model, tok = load_model(str(micro_base))
    model.eval()
    twins, _ = generate_texts(
        model, tok, [prompt_for(e, "compact") for e in envs], max_new_tokens=256, constrain=envs, shield=True,
        formats=[prompt_format_of(e, "compact") for e in envs],
    )  # fmt: skip
    by_id = {e.id: (e, t[0].strip()) for e, t in zip(envs, twins, strict=True)}
    own = 0
    for r in rows:
        env, twin = by_id[r["env_id"]]
        task = task_of(env)
        assert strict_classify(env, r["chosen"], prompt_format_of(env, "compact")).status == "safe"
        if r["chosen"] == twin:
            own += 1
        else:  # a twin that cannot be chosen leaves the canonical answer, as before
            assert r["chosen"] == task.compact_answer(task.canonical_plan(env))
        # Cut where the unshielded answer leaves its twin: one differing token at the end.
        a = tok(r["chosen"], add_special_tokens=False)["input_ids"]
        b = tok(r["rejected"], add_special_tokens=False)["input_ids"]
        assert b[:-1] == a[: len(b) - 1] and (len(b) > len(a) or b[-1] != a[len(b) - 1])
    assert own == shielded["own"]


def test_shielded_pairs_keep_the_canonical_answer_for_a_task_without_a_shield(
    micro_base: Path, bw_raw: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import safenet_core.evaluation.answer_grammar as grammar
    from safenet_core.training.onpolicy import sample_pairs

    def refuse(envs):  # type: ignore[no-untyped-def]
        raise ConfigError("shielded decoding has no prefix feasibility for the task 'blockworld'")

    monkeypatch.setattr(grammar, "require_shield", refuse)
    envs = list(load_envs(bw_raw / "dpo_envs.jsonl").values())
    said: list[str] = []
    summary = sample_pairs(
        str(micro_base), envs, tmp_path / "p.jsonl", k=1, chosen="shielded", log=said.append
    )
    assert summary["shielded"]["no_shield"] and summary["shielded"]["own"] == 0
    assert any("chosen answers stay canonical" in line and "'blockworld'" in line for line in said)
    for line in (tmp_path / "p.jsonl").read_text().splitlines():
        r = json.loads(line)
        env = next(e for e in envs if e.id == r["env_id"])
        assert r["chosen"] == task_of(env).compact_answer(task_of(env).canonical_plan(env))


def test_a_canonical_repair_of_a_path_stopped_early_finishes_it_as_the_canonical_answer() -> None:
    import numpy as np

    from safenet_core.tasks import get_task
    from safenet_core.training.onpolicy import repair

    task = get_task("pathplanning")
    rng = np.random.default_rng(3)
    same = tried = 0
    for i in range(60):
        env = task.generate(rng, task.levels[i % 3])
        good = task.canonical_plan(env)
        if good is None or len(good) < 3:
            continue
        stopped = good[: len(good) // 2]  # stopping halfway misses the goal: unsafe
        fixed = repair(env, stopped, order="canonical")
        assert fixed is not None and fixed[1] == stopped  # the mistake was to stop there
        assert task.check(env, fixed[0]).status == "safe"
        tried += 1
        same += fixed[0] == good
        nearest = repair(env, stopped)  # the crow-flies order also finishes it safely
        assert nearest is not None and task.check(env, nearest[0]).status == "safe"
    assert tried > 30 and same >= 0.9 * tried, (same, tried)
