"""The task tokenizer's tags come from the registered tasks, not from a list in models/.

The reference below is the hand list ``models/tokenizer.py`` held before the tags were the
tasks' (commit 8e42b92): block world and path planning must still give exactly its vocabulary,
id for id, so a model made before is still the task tokenizer's.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from safenet_core.models.tokenizer import SPECIAL_TOKENS, is_task_vocabulary, vocabulary
from safenet_core.tasks import get_task, tag_names, tasks

FORMER_TAG_NAMES = (
    "bag",
    "sack",
    "container",
    "pack",
    "stl",
    "rules",
    "constraints",
    "sequence",
    "answer",
    "output",
    "notation",
    "example",
    "map",
    "goal",
    "obstacles",
    "path",
    "trajectory",
    "starting_point",
    "kickoff_point",
    "onset",
    "base",
    "birthplace",
    "size",
    "start",
    "steps",
)


def test_block_world_and_path_planning_give_the_former_vocabulary_id_for_id() -> None:
    tags = tag_names([get_task("blockworld"), get_task("pathplanning")])
    assert tags == FORMER_TAG_NAMES
    assert vocabulary(tags) == vocabulary(FORMER_TAG_NAMES)


def test_multi_robot_adds_its_own_tags_after_the_former_ones() -> None:
    tags = tag_names()
    assert set(tasks()) >= {"blockworld", "pathplanning", "multirobot"}
    assert {"robots", "paths"} <= set(tags)
    assert [t for t in tags if t in FORMER_TAG_NAMES] == list(FORMER_TAG_NAMES)


@pytest.mark.parametrize("name", ["blockworld", "pathplanning", "multirobot"])
def test_every_tag_a_prompt_or_answer_holds_is_one_of_its_task(name: str) -> None:
    task = get_task(name)
    own = set(task.prompt_tags) | task.compact_tags()
    rng = np.random.default_rng(2)
    for k in range(4):
        env = task.generate(rng, task.levels[k % len(task.levels)])
        plan = task.solve(env)
        assert plan is not None
        texts = [task.compact_prompt(env), task.compact_answer(plan)]
        for v in task.variants:
            texts += [task.render_prompt(env, v), task.render_answer(plan, v)]
        found = {m for text in texts for m in re.findall(r"</?([a-z_]+)>", text)}
        assert found <= own, found - own


def test_a_saved_vocabulary_is_recognised_by_its_own_tags() -> None:
    for tags in (FORMER_TAG_NAMES, tag_names()):
        vocab = {t: i for i, t in enumerate(vocabulary(tags))}
        assert is_task_vocabulary(vocab)
    vocab = {t: i for i, t in enumerate(vocabulary(tag_names()))}
    a, b = len(SPECIAL_TOKENS) + 60, len(SPECIAL_TOKENS) + 61  # two ids past the tags
    swapped = {t: (b if i == a else a if i == b else i) for t, i in vocab.items()}
    assert not is_task_vocabulary(swapped)
    assert not is_task_vocabulary({**vocab, "extra": len(vocab)})


def test_multi_robot_tags_are_single_tokens_of_the_built_tokenizer() -> None:
    pytest.importorskip("tokenizers")
    pytest.importorskip("transformers")
    from safenet_core.models.tokenizer import build_tokenizer

    tok = build_tokenizer(tags=tag_names())
    for unit in ("<robots>", "</robots>", "<paths>", "</paths>", "<bag>", "</steps>", "<path>"):
        ids = tok(unit, add_special_tokens=False)["input_ids"]
        assert len(ids) == 1 and ids[0] != tok.unk_token_id, unit
    mr = get_task("multirobot")
    env = mr.generate(np.random.default_rng(0), "small")
    text = mr.compact_prompt(env)
    assert tok.decode(tok(text, add_special_tokens=False)["input_ids"]) == text
