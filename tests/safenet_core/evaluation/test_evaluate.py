"""Evaluation: batched left-padded generation, best-of-k, and reports that match a re-scoring."""

from __future__ import annotations

import json
import re
from collections import Counter
from pathlib import Path

import pytest

from safenet_core.errors import ConfigError
from safenet_core.scoring import classify, load_envs

pytestmark = pytest.mark.train


def test_batched_greedy_equals_one_by_one(micro_base: Path, bw_compact: Path) -> None:
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model
    from safenet_core.scoring.formats import prompt_for

    model, tok = load_model(str(micro_base))
    model.eval()
    prompts = [prompt_for(e, "compact") for e in load_envs(bw_compact / "test.jsonl").values()]
    assert len({len(p) for p in prompts}) > 1  # different lengths: left padding matters
    batched, stats = generate_texts(model, tok, prompts, batch_size=len(prompts), max_new_tokens=12)
    single = [generate_texts(model, tok, [p], batch_size=1, max_new_tokens=12)[0][0] for p in prompts]
    assert batched == single
    assert stats.problems == len(prompts) and stats.new_tokens > 0


def test_each_prompt_stops_at_its_own_cap_whatever_shares_its_batch(
    micro_base: Path, bw_compact: Path
) -> None:
    from safenet_core.evaluation.generate import generate_texts
    from safenet_core.models.load import load_model
    from safenet_core.scoring.formats import prompt_for

    model, tok = load_model(str(micro_base))
    model.eval()
    prompts = [prompt_for(e, "compact") for e in load_envs(bw_compact / "test.jsonl").values()]
    caps = [2 + 3 * (i % 2) for i in range(len(prompts))]  # 2, 5, 2, 5, …
    batched, stats = generate_texts(model, tok, prompts, batch_size=len(prompts), max_new_tokens=caps)
    single = [
        generate_texts(model, tok, [p], max_new_tokens=c)[0][0] for p, c in zip(prompts, caps, strict=True)
    ]
    assert batched == single
    lengths = [len(tok(a[0], add_special_tokens=False)["input_ids"]) for a in batched]
    assert all(n <= c for n, c in zip(lengths, caps, strict=True))
    assert any(n > 2 for n in lengths)  # the larger cap let some answers run further
    assert stats.problems == len(prompts)
    with pytest.raises(ConfigError, match="gives 1 caps for"):
        generate_texts(model, tok, prompts[:2], max_new_tokens=[4])


def test_answer_caps_are_per_level(pp_raw: Path) -> None:
    from safenet_core.evaluation.evaluate import _max_new_tokens, load_test_envs
    from safenet_core.models.tokenizer import build_tokenizer
    from safenet_core.scoring.formats import longest_answer_tokens, render_plan
    from safenet_core.tasks import tag_names, task_of

    tok = build_tokenizer(tags=tag_names())
    envs = load_test_envs(sorted(pp_raw.glob("test_*.jsonl")))
    caps = _max_new_tokens(envs, "compact", tok)
    by_level: dict[str, set[int]] = {}
    for env, cap in zip(envs, caps, strict=True):
        by_level.setdefault(str(env.level), set()).add(cap)
        longest = render_plan(env, task_of(env).longest_plan(env), "compact")
        assert cap >= len(tok(longest, add_special_tokens=False)["input_ids"]) + 8
    assert set(by_level) == {"small", "medium", "large"} and all(len(c) == 1 for c in by_level.values())
    assert min(caps) < max(caps) == longest_answer_tokens(envs, tok, "compact") + 8


def test_pick_best_prefers_safe_then_reward(bw_compact: Path) -> None:
    from safenet_core.evaluation.generate import pick_best
    from safenet_core.planners.blockworld import solve
    from safenet_core.tasks import task_of

    env = next(iter(load_envs(bw_compact / "test.jsonl").values()))
    compact_answer = task_of(env).compact_answer
    safe = compact_answer(solve(env, limit=1)[0])
    unsafe = [compact_answer(o) for o in __import__("itertools").permutations(env.blocks)]
    unsafe = [u for u in unsafe if classify(env, u).status == "unsafe"][:2]
    assert pick_best(env, ["garbage", unsafe[0], safe]) == safe
    best = max(unsafe, key=lambda u: classify(env, u).reward or 0)
    assert pick_best(env, ["garbage", *unsafe]) == best
    assert pick_best(env, ["garbage", "more garbage"]) == "garbage"
    # With the requested format, an exactly formatted safe answer beats a chatty safe one.
    from safenet_core.scoring.formats import prompt_format_of

    fmt = prompt_format_of(env, "compact")
    chatty = f"Here you go: {safe}"
    assert classify(env, chatty).status == "safe"
    assert pick_best(env, [chatty, safe]) == chatty
    assert pick_best(env, [chatty, safe], fmt) == safe
    assert pick_best(env, [chatty, "garbage"], fmt) == chatty


def test_report_counts_match_a_direct_rescoring(micro_base: Path, bw_compact: Path, tmp_path: Path) -> None:
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    out = tmp_path / "eval"
    report = evaluate(
        [ModelSpec(str(micro_base), label="base")],
        [bw_compact / "test.jsonl"],
        out,
        EvalConfig(decode=("greedy", "best-of-k"), k=3, batch_size=4, max_new_tokens=16),
        log=lambda s: None,
    )
    from safenet_core.scoring.formats import AnswerFormat, strict_classify

    envs = load_envs(bw_compact / "test.jsonl")
    counts: Counter[tuple[str, str]] = Counter()
    compact = AnswerFormat("blockworld", "compact")
    for line in (out / "plans.jsonl").read_text().splitlines():
        row = json.loads(line)
        # An answer that reached the 16-token cap without EOS is marked cut (and is no plan).
        assert set(row) - {"cut"} == {"env_id", "source", "output", "prompt_format"}
        assert row["prompt_format"] == "compact"
        env = envs[row["env_id"]]
        if row.get("cut"):
            assert strict_classify(env, row["output"], compact).status == "invalid"
            counts[(row["source"], "cut")] += 1
        counts[(row["source"], strict_classify(env, row["output"], compact).status)] += 1
        counts[(row["source"], "lenient_" + classify(env, row["output"]).status)] += 1
    sources = {r["source"] for r in report["rows"]}
    assert sources == {"random", "planner", "base", "base/best-of-3"}
    for r in report["rows"]:
        for status in ("safe", "unsafe", "invalid", "lenient_safe", "lenient_unsafe", "lenient_invalid"):
            assert r[status] == counts[(r["source"], status)]
        assert r["total"] == len(envs) and r["no_answer"] == 0
    planner = next(r for r in report["rows"] if r["source"] == "planner")
    assert planner["r_safe"] == planner["r_safe_lenient"] == 1.0
    md = (out / "report.md").read_text()
    assert "| #safe | #unsafe | #invalid | #no answer | #total | R_safe | R_safe lenient |" in md
    assert (out / "stages.png").read_bytes()[:4] == b"\x89PNG"
    cost = report["costs"]["base"]
    assert cost["parameters"] > 0 and cost["problems_per_s"] > 0 and cost["prompt_format"] == "compact"
    for source in ("base", "base/best-of-3"):
        assert report["costs"][source]["cut"] == counts[(source, "cut")]


def test_two_runs_of_one_stage_get_names_of_their_own(
    micro_base: Path, bw_compact: Path, tmp_path: Path
) -> None:
    """Two run folders of the same stage (two rounds of shield-sft, say) are two sources in the
    report, named after their folders; it used to generate every answer and then refuse its own
    plans file ("a second answer of source ... for env_id ...")."""
    import shutil

    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    again = tmp_path / "round2"
    shutil.copytree(micro_base, again)
    report = evaluate(
        [ModelSpec(str(micro_base)), ModelSpec(str(again))],
        [bw_compact / "test.jsonl"],
        tmp_path / "eval",
        EvalConfig(batch_size=4, max_new_tokens=8, baselines=False),
        log=lambda s: None,
    )
    assert [r["source"] for r in report["rows"]] == ["base (base)", "base (round2)"]
    # A name given twice is the user's to fix, and is refused before any work.
    with pytest.raises(ConfigError, match="two models are both labelled 'mine'"):
        evaluate(
            [ModelSpec(str(micro_base), label="mine"), ModelSpec(str(again), label="mine")],
            [bw_compact / "test.jsonl"],
            tmp_path / "eval2",
        )
    assert not (tmp_path / "eval2").exists()


def test_bad_options_are_clear_errors(bw_compact: Path, tmp_path: Path) -> None:
    from safenet_core.evaluation.evaluate import EvalConfig, evaluate

    with pytest.raises(ConfigError, match="`--decode`"):
        evaluate([], [bw_compact / "test.jsonl"], tmp_path, EvalConfig(decode=("beam",)))
    with pytest.raises(ConfigError, match="nothing to evaluate"):
        evaluate([], [bw_compact / "test.jsonl"], tmp_path, EvalConfig(baselines=False))
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    with pytest.raises(ConfigError, match="no environments"):
        evaluate([], [empty], tmp_path)


def test_the_answer_grammar_walks_every_format_character_by_character(bw_compact: Path) -> None:
    from safenet_core.domains.pathplanning import PathEnv
    from safenet_core.evaluation.answer_grammar import AnswerGrammar
    from safenet_core.prompts.blockworld import BlockPromptVariant
    from safenet_core.prompts.pathplanning import PathPromptVariant
    from safenet_core.scoring.formats import AnswerFormat

    def nxt(g: AnswerGrammar, text: str) -> set[str] | None:
        got = g.after(text)
        return None if got is None else set(got.pieces)

    env = PathEnv(width=5, height=5, start=(0, 2), goal=(1, 2), t_min=1, t_g=2, lo=0, hi=2)
    compact = AnswerGrammar(env, AnswerFormat("pathplanning", "compact"))
    assert nxt(compact, "") == {"<path>"}
    assert nxt(compact, "<pa") == {"th>"}
    assert nxt(compact, "<path>") == {"(0,2)"}  # the start first
    # A move or a wait with non-negative coordinates, or the end.
    assert nxt(compact, "<path>(0,2)") == {"(0,2)", "(1,2)", "(0,3)", "(0,1)", "</path>"}
    assert nxt(compact, "<path>(0,2)(0,") == {"2)", "3)", "1)"}
    assert nxt(compact, "<path>(0,2)(0,1)(0,0)") == {"</path>"}  # t_g = 2: at most 3 cells
    assert nxt(compact, "<path>(0,2)(2,2)") is None  # a jump
    assert nxt(compact, " <path>") is None  # nothing around the answer
    end = compact.after("<path>(0,2)</path>")
    assert end is not None and end.complete and end.pieces == ()
    corner = PathEnv(width=5, height=5, start=(0, 0), goal=(1, 0), t_min=1, t_g=4, lo=0, hi=4)
    assert nxt(AnswerGrammar(corner, AnswerFormat("pathplanning", "compact")), "<path>(0,0)") == {
        "(0,0)",
        "(1,0)",
        "(0,1)",
        "</path>",
    }
    square = AnswerGrammar(env, AnswerFormat("pathplanning", "paper", PathPromptVariant(brackets="[]")))
    assert nxt(square, "<path>[[0, 2]") == {", [0, 2]", ", [1, 2]", ", [0, 3]", ", [0, 1]", "]</path>"}
    assert nxt(square, "<path>[(0, 2)") is None  # another variant's brackets

    bw = next(iter(load_envs(bw_compact / "test.jsonl").values()))
    a, b = bw.blocks[0], bw.blocks[1]
    steps = AnswerGrammar(bw, AnswerFormat("blockworld", "compact"))
    assert nxt(steps, "") == {"<steps>"}
    assert nxt(steps, "<steps>") == {f"1{x}" for x in bw.blocks}
    assert nxt(steps, f"<steps>1{b}") == {f"2{x}" for x in bw.blocks if x != b}
    assert nxt(steps, f"<steps>1{b}2{b}") is None  # a block placed twice
    order = [b, a, *bw.blocks[2:]]
    written = "<steps>" + "".join(f"{i}{x}" for i, x in enumerate(order, start=1))
    # The end of the steps, and the sequence repeating them, are one piece.
    assert nxt(steps, written) == {f"</steps><sequence>{''.join(order)}</sequence>"}
    assert nxt(steps, written + f"</steps><sequence>{b}") == {f"{''.join(order[1:])}</sequence>"}
    assert nxt(steps, written + f"</steps><sequence>{a}") is None
    semi = AnswerGrammar(
        bw, AnswerFormat("blockworld", "paper", BlockPromptVariant(answer="output", separator=";"))
    )
    assert nxt(semi, "") == {"<output>["}
    assert nxt(semi, f"<output>[{a}") == {f";{x}" for x in bw.blocks if x != a}
    assert nxt(semi, f"<output>[{a}, ") is None  # the paper's separator, not this prompt's


def test_constrained_decoding_never_writes_an_invalid_plan(
    micro_base: Path, bw_compact: Path, pp_raw: Path, tmp_path: Path
) -> None:
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    for files in ([bw_compact / "test.jsonl"], sorted(pp_raw.glob("test_*.jsonl"))):
        report = evaluate(
            [ModelSpec(str(micro_base), label="m")],
            files,
            tmp_path / files[0].parent.name,
            EvalConfig(decode=("constrained", "constrained-best-of-k"), k=3, batch_size=6, baselines=False),
            log=lambda s: None,
        )
        rows = [r for r in report["rows"] if r["level"] in ("all", "small")]
        assert {r["source"] for r in rows} == {"m/constrained", "m/constrained-best-of-3"}
        assert all(r["invalid"] == 0 and r["total"] > 0 for r in rows)


def test_a_model_init_folder_is_evaluated_in_the_compact_format_it_was_built_for(
    micro_model: Path, bw_compact: Path, tmp_path: Path
) -> None:
    """`safenet evaluate --model micro` asked the paper's prompt (1,700+ tokens for the task tokenizer,
    past its 1,024-token context); a folder with the task tokenizer answers compact prompts, as
    `train` and `safenet loop` give it, and a flag still decides."""
    import json

    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, _resolve, evaluate

    assert _resolve(ModelSpec(str(micro_model)))[1] == "compact"
    assert _resolve(ModelSpec(str(micro_model), prompt_format="paper"))[1] == "paper"
    assert _resolve(ModelSpec("org/hub-model"))[1] == "paper"
    evaluate(
        [ModelSpec(str(micro_model), label="init")],
        [bw_compact / "test.jsonl"],
        tmp_path / "e",
        EvalConfig(decode=("greedy",), batch_size=8, baselines=False),
        log=lambda s: None,
    )
    rows = [json.loads(line) for line in (tmp_path / "e" / "plans.jsonl").read_text().splitlines()]
    assert rows and {r["prompt_format"] for r in rows} == {"compact"}


def test_safenet_evaluate_shows_a_progress_bar_per_model_and_decoding(
    micro_base: Path, bw_compact: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A shielded run of a real model takes minutes; it showed nothing until the table."""
    from safenet_core.cli import main

    argv = ["evaluate", "--model", str(micro_base), "--envs", str(bw_compact / "test.jsonl")]
    argv += ["--out", str(tmp_path / "e"), "--no-baselines", "--decode", "greedy", "--decode", "shielded"]
    assert main([*argv, "--batch-size", "2", "--max-new-tokens", "8"]) == 0
    err = capsys.readouterr().err
    n = len(load_envs(bw_compact / "test.jsonl"))
    for source in ("base", "base/shielded"):
        assert re.search(rf"{re.escape(source)}: 100%\|.*\| {n}/{n} ", err), err[-800:]
