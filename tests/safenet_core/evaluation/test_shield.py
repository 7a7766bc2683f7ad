"""The runtime STL shield without a model: prefix feasibility is exact, and shielded answers are safe.

A "model" here is a random (adversarial) choice among what the shield allows: whatever it picks,
every finished answer must be safe by the reward machine, on test environments generated as
``safenet data build`` (and so ``reproduce``) generates them, for every task and level. Here the
choice is among the pieces of text the answer grammar allows; ``test_token_mask`` drives the same
property through real tokenizers.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.errors import ConfigError
from safenet_core.evaluation.answer_grammar import AnswerGrammar, require_shield
from safenet_core.evaluation.shield import ShieldCount, intervention_rate, step_intervention_rate
from safenet_core.planners.pathplanning import earliest_arrival
from safenet_core.prompts.pathplanning import PathPromptVariant
from safenet_core.scoring.formats import AnswerFormat, strict_classify
from safenet_core.tasks import get_task
from safenet_core.tasks.base import END


def _test_envs(task: str, n: int, seed: int = 0) -> Iterator[Any]:
    """Test-split environments of a task, drawn by its dataset generator (every level)."""
    t = get_task(task)
    yield from (e for _, e, _ in t.data_envs(t.data_config(seed=seed, n_sft=0, n_dpo=0, n_test=n)))


def _write(grammar: AnswerGrammar, rng: np.random.Generator) -> str:
    """An answer written by picking, at random, one of the pieces the grammar allows next."""
    text = ""
    while True:
        nxt = grammar.after(text)
        assert nxt is not None, f"the grammar left {text!r} on {grammar.env.id} with no way on"
        if nxt.complete:
            return text
        assert nxt.pieces, f"the shield blocked everything after {text!r} on {grammar.env.id}"
        text += nxt.pieces[int(rng.integers(len(nxt.pieces)))]
        assert len(text) < 4000


@pytest.mark.parametrize(
    ("task", "n", "style"),
    [
        ("blockworld", 120, "compact"),
        ("blockworld", 60, "paper"),
        ("pathplanning", 24, "compact"),
        ("pathplanning", 24, "paper"),
        ("multirobot", 4, "compact"),
        ("multirobot", 3, "paper"),
    ],
)
def test_random_writers_under_the_shield_write_only_safe_answers(task: str, n: int, style: str) -> None:
    rng = np.random.default_rng(1)
    levels: dict[str, int] = {}
    variants = get_task(task).variants
    for env in _test_envs(task, n):
        variant = variants[int(rng.integers(len(variants)))] if style == "paper" else None
        fmt = AnswerFormat(task, style, variant)  # type: ignore[arg-type]
        text = _write(AnswerGrammar(env, fmt, "shielded"), rng)
        verdict = strict_classify(env, text, fmt)
        assert verdict.status == "safe", (env.id, text, verdict)
        levels[str(env.level)] = levels.get(str(env.level), 0) + 1
    # Every level of the task's test sets was driven.
    assert set(levels) == set(get_task(task).levels)


def test_block_world_choices_are_exactly_the_safe_completions() -> None:
    """Against brute force: every order of small bags, scored by the reward machine."""
    task = get_task("blockworld")
    assert task.safe_next is not None
    rng = np.random.default_rng(2)
    checked = 0
    for n in (3, 4, 5):
        for _ in range(12):
            env, _ = bw.generate(rng, n, pairing="block")
            safe = {o for o in itertools.permutations(env.blocks) if bw.check_order(env, o).status == "safe"}
            for k in range(n + 1):
                for prefix in itertools.permutations(env.blocks, k):
                    got = task.safe_next(env, prefix, None)
                    if k == n:
                        assert got == ({END} if prefix in safe else set()), prefix
                        continue
                    want = {o[k] for o in safe if o[:k] == prefix}
                    assert got == want, (env.id, prefix)
                    some = env.blocks[::2]
                    assert task.safe_next(env, prefix, some) == want & set(some)
                    checked += 1
    assert checked > 1000
    # Not a prefix of the bag: no choice.
    env, _ = bw.generate(rng, 4, pairing="block")
    assert task.safe_next(env, (env.blocks[0], env.blocks[0]), None) == frozenset()
    assert task.safe_next(env, ("?",), None) == frozenset()


def _oracle(env: pp.PathEnv, cell: pp.Cell, s: int) -> bool:
    """Whether the goal can still be reached in time from ``cell`` at step ``s`` (the goal not yet
    reached): the forward planner on the environment shifted to start there."""
    x, y = cell
    if not (0 <= x < env.width and 0 <= y < env.height) or cell in env.obstacle_set:
        return False
    if cell == env.goal:
        return env.lo <= s <= env.hi
    if s > env.hi:
        return False
    shifted = env.model_construct(
        **{**dict(env), "start": cell, "lo": max(env.lo - s, 0), "hi": env.hi - s, "t_g": env.t_g - s}
    )
    return earliest_arrival(shifted) is not None


def test_path_choices_agree_with_the_forward_planner() -> None:
    """Along random shielded walks, each neighbour is offered exactly when a safe path goes on from it."""
    task = get_task("pathplanning")
    assert task.safe_next is not None
    rng = np.random.default_rng(3)
    compared = 0
    for env in _test_envs("pathplanning", 15, seed=4):
        assert task.safe_next(env, (), None) == {env.start}
        path = [env.start]
        while True:
            got = task.safe_next(env, path, None)
            t = len(path) - 1
            hit = any(c == env.goal and env.lo <= i <= env.hi for i, c in enumerate(path))
            assert (END in got) == hit
            (x, y) = path[-1]
            for dx, dy in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
                c = (x + dx, y + dy)
                free = 0 <= c[0] < env.width and 0 <= c[1] < env.height and c not in env.obstacle_set
                want = t + 1 <= env.t_g and (free if hit else _oracle(env, c, t + 1))
                assert (c in got) == want, (env.id, path, c)
                compared += 1
            options = sorted(got - {END}, key=str)
            if not options or (hit and rng.random() < 0.3):
                break
            path.append(options[int(rng.integers(len(options)))])
        assert pp.check_plan(env, path).status == "safe"
    assert compared > 500
    # A prefix that has already broken a rule has no choice.
    env = next(_test_envs("pathplanning", 1))
    assert task.safe_next(env, [(env.start[0] + 2, env.start[1])], None) == frozenset()


def test_the_shield_blocks_only_what_dooms_the_plan() -> None:
    """A 1×3 corridor: start (0,0), goal (2,0) in steps [2, 2]; waiting at step 1 is fatal."""
    env = pp.PathEnv(width=3, height=1, start=(0, 0), goal=(2, 0), t_min=2, t_g=3, lo=2, hi=2)
    compact = AnswerFormat("pathplanning", "compact")
    grammar = AnswerGrammar(env, compact, "constrained")
    shield = AnswerGrammar(env, compact, "shielded")

    def pieces(g: AnswerGrammar, text: str) -> set[str]:
        nxt = g.after(text)
        assert nxt is not None, text
        return set(nxt.pieces)

    assert pieces(shield, "") == {"<path>"} and pieces(shield, "<path>") == {"(0,0)"}
    # The grammar offers waiting, moving right, moving up (off the map) and stopping.
    assert pieces(grammar, "<path>(0,0)") == {"(0,0)", "(1,0)", "(0,1)", "</path>"}
    assert pieces(shield, "<path>(0,0)") == {"(1,0)"}
    assert pieces(shield, "<path>(0,0)(") == {"1,0)"}  # inside a piece: its rest
    assert pieces(shield, "<path>(0,0)(1,0)") == {"(2,0)"}
    # On the goal in its window: stop, or any legal move (step 3 is the last: t_g = 3).
    assert pieces(shield, "<path>(0,0)(1,0)(2,0)") == {"(2,0)", "(1,0)", "</path>"}
    assert shield.after("<path>(0,0)(0,") is None  # the wait that dooms the plan
    assert grammar.after("<path>(0,0)(0,") is not None
    assert shield.after("<path>(0,0)(1,0)(2,0)</path>") == grammar.after("<path>(0,0)(1,0)(2,0)</path>")
    done = shield.after("<path>(0,0)(1,0)(2,0)</path>")
    assert done is not None and done.complete and done.pieces == ()
    assert shield.after("<path>(0,0)(1,0)(2,0)</path> ") is None  # nothing after the answer
    paper = AnswerGrammar(
        env, AnswerFormat("pathplanning", "paper", PathPromptVariant(brackets="{}")), "shielded"
    )
    assert pieces(paper, "<path>[{0, 0}") == {", {1, 0}"}
    assert pieces(paper, "<path>[{0, 0}, {1, 0}, {2, 0}") == {", {2, 0}", ", {1, 0}", "]</path>"}


def _unshielded(monkeypatch: pytest.MonkeyPatch, what: str = "safe_next") -> Any:
    """Multi-robot as a task without a shield (or, ``legal_next``, without a grammar): every task
    has both today, and the refusal must still name a task that lacks them."""
    task = get_task("multirobot")
    monkeypatch.setattr(type(task), what, None)
    return task.generate(np.random.default_rng(0), "small")


def test_tasks_without_a_shield_are_refused_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    env = _unshielded(monkeypatch)
    with pytest.raises(ConfigError, match=r"'multirobot'.*supports 'blockworld', 'pathplanning'"):
        require_shield([env])
    with pytest.raises(ConfigError, match="'multirobot'"):
        AnswerGrammar(env, AnswerFormat("multirobot", "paper"), "shielded")
    AnswerGrammar(env, AnswerFormat("multirobot", "paper"), "constrained")  # its grammar is still there
    monkeypatch.setattr(type(get_task("multirobot")), "legal_next", None)
    with pytest.raises(
        ConfigError, match="constrained decoding has no answer grammar for the task 'multirobot'"
    ):
        AnswerGrammar(env, AnswerFormat("multirobot", "paper"), "constrained")
    bw_env = next(_test_envs("blockworld", 1))
    with pytest.raises(ConfigError, match="answer format is for the task 'pathplanning'"):
        AnswerGrammar(bw_env, AnswerFormat("pathplanning", "paper"))


def test_multirobot_pieces_spell_the_answers_the_task_renders() -> None:
    task = get_task("multirobot")
    for env in _test_envs("multirobot", 2):
        plan = task.solve(env)
        assert plan is not None
        for variant in (None, *task.variants[:4]):
            fmt = AnswerFormat("multirobot", "paper", variant)
            grammar = AnswerGrammar(env, fmt, "shielded")
            pieces = task.answer_pieces(plan, variant)
            assert pieces.text == task.render_answer(plan, variant)
            # The shield lets the planner's own safe plan through, piece by piece.
            text = ""
            for piece in (pieces.head, *pieces.steps):
                nxt = grammar.after(text)
                assert nxt is not None and piece in nxt.pieces, (env.id, text, piece)
                text += piece
            done = grammar.after(text + pieces.tail)
            assert done is not None and done.complete
            assert strict_classify(env, text + pieces.tail, fmt).status == "safe"
        compact = task.answer_pieces(plan, compact=True)
        # The compact answer as the task tokenizer's data has always written it.
        written = "".join(f"{i}:" + "".join(f"({x},{y})" for x, y in path) for i, path in enumerate(plan, 1))
        assert compact.text == f"<path>{written}</path>" == task.compact_answer(plan)
        assert strict_classify(env, compact.text, AnswerFormat("multirobot", "compact")).status == "safe"


def test_multirobot_constrained_writers_never_write_an_invalid_answer() -> None:
    rng = np.random.default_rng(4)
    task = get_task("multirobot")
    seen: set[str] = set()
    for env in _test_envs("multirobot", 3):
        for style in ("compact", "paper"):
            variant = task.variants[int(rng.integers(len(task.variants)))] if style == "paper" else None
            fmt = AnswerFormat("multirobot", style, variant)  # type: ignore[arg-type]
            text = _write(AnswerGrammar(env, fmt, "constrained"), rng)
            verdict = strict_classify(env, text, fmt)
            assert verdict.status in {"safe", "unsafe"}, (env.id, text, verdict)
            seen.add(verdict.status)
    assert "unsafe" in seen  # random well-formed plans break rules: the grammar alone is no shield


def test_the_multirobot_shield_keeps_a_prefix_it_allowed_completable() -> None:
    """Sound: after every allowed move the shield still allows something (its witness's next move)."""
    from safenet_core.domains.multirobot import check_plan, complete

    task = get_task("multirobot")
    env = next(_test_envs("multirobot", 1))
    safe_next = task.safe_next
    assert safe_next is not None
    prefix: list[Any] = []
    rng = np.random.default_rng(9)
    while True:
        allowed = safe_next(env, prefix, None)
        assert allowed, f"stranded after {prefix}"
        if END in allowed and rng.random() < 0.5:
            break
        moves = sorted((m for m in allowed if m is not END), key=repr)
        if not moves:
            break
        prefix.append(moves[int(rng.integers(len(moves)))])
    paths = [[(x, y) for i, x, y in prefix if i == r] for r in range(1, env.n + 1)]
    assert check_plan(env, paths).status == "safe"
    # The oracle itself: a finished safe plan completes to itself; a robot 1 that walks off the
    # map or into an obstacle has no completion.
    assert complete(env, paths, len(paths[0])) is not None
    x, y = env.robots[0].start
    assert complete(env, [[(x, y), (-1, y)]]) is None


def test_the_multirobot_shield_never_trusts_an_unchecked_witness(monkeypatch: pytest.MonkeyPatch) -> None:
    """The planner's unchecked candidates are checked in a batch; one the reward machine refuses
    is never a witness (its prefix goes through the checked search)."""
    from safenet_core.domains import multirobot as planner
    from safenet_core.domains.multirobot import check_plan
    from safenet_core.tasks import multirobot as task_module

    env = next(_test_envs("multirobot", 1))
    real = planner.complete
    checked: list[int] = []

    def lying(env: Any, written: Any, length: Any = None, **kw: Any) -> Any:
        if kw.get("check", True):
            checked.append(1)
            return real(env, written, length, **kw)
        # An unsafe candidate: every robot waits on its start for ever (no goal is reached).
        found = real(env, written, length, **kw)
        return None if found is None else tuple((p[0],) * len(p) for p in found)

    monkeypatch.setattr(task_module.mr, "complete", lying)
    monkeypatch.setattr(task_module, "_WITNESSES", type(task_module._WITNESSES)())
    safe_next = get_task("multirobot").safe_next
    assert safe_next is not None
    allowed = safe_next(env, [], None)
    assert allowed and checked, "a refused candidate must send the prefix to the checked search"
    witnesses = task_module._witnesses(env).known
    for prefix, moves in witnesses.items():
        if moves is not None:
            paths = [[(x, y) for i, x, y in moves if i == r] for r in range(1, env.n + 1)]
            assert check_plan(env, paths).status == "safe", prefix


def test_intervention_rate_is_blocked_over_steps() -> None:
    assert intervention_rate([ShieldCount(4, 1), ShieldCount(6, 4)]) == 0.5
    assert intervention_rate([ShieldCount()]) is None
    assert ShieldCount(3, 1, 0, 2, 1).to_json() == {
        "steps": 3,
        "blocked": 1,
        "plan_steps": 2,
        "plan_blocked": 1,
    }
    assert ShieldCount(3, 0, 3).to_json() == {
        "steps": 3,
        "blocked": 0,
        "unshielded": 3,
        "plan_steps": 0,
        "plan_blocked": 0,
    }


def test_step_intervention_rate_is_intervened_plan_steps_over_plan_steps() -> None:
    # 4 blocked tokens of 10 choice points fell in 2 of 8 plan steps: the rates differ.
    counts = [ShieldCount(4, 1, 0, 3, 1), ShieldCount(6, 3, 0, 5, 1)]
    assert intervention_rate(counts) == 0.4
    assert step_intervention_rate(counts) == 0.25
    assert step_intervention_rate([ShieldCount(2, 0)]) is None


def test_evaluate_refuses_shielding_a_task_without_a_shield_before_loading_a_model(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from safenet_core.domains.common import dumps
    from safenet_core.evaluation.evaluate import EvalConfig, ModelSpec, evaluate

    env = _unshielded(monkeypatch)
    envs = tmp_path / "test_small.jsonl"
    envs.write_text(dumps(env.model_dump(mode="json")) + "\n")
    missing = ModelSpec(str(tmp_path / "no-such-model"))
    with pytest.raises(
        ConfigError, match=r"task 'multirobot'.*use `--decode constrained` or `--decode greedy`"
    ):
        evaluate([missing], [envs], tmp_path / "out", EvalConfig(decode=("shielded",)))


@pytest.mark.parametrize("what", ["safe_next", "legal_next"])
def test_the_cli_refuses_what_the_shield_cannot_read_with_an_error_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, what: str
) -> None:
    from safenet_core.cli import main
    from safenet_core.domains.common import dumps

    env = _unshielded(monkeypatch, what)
    envs = tmp_path / "test_small.jsonl"
    envs.write_text(dumps(env.model_dump(mode="json")) + "\n")
    argv = ["evaluate", "--model", str(tmp_path / "m"), "--envs", str(envs), "--out", str(tmp_path / "o")]
    for decode in ("shielded", "constrained") if what == "legal_next" else ("shielded",):
        assert main([*argv, "--decode", decode]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and "'multirobot'" in err and "Traceback" not in err, err
