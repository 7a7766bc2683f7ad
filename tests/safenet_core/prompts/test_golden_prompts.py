"""Golden prompts: the exact text a model sees for one environment of each task.

Regenerate after an intended change with::

    SAFENET_UPDATE_GOLDEN=1 .venv/bin/pytest tests/safenet_core/prompts/test_golden_prompts.py
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.prompts import blockworld as bw_prompts
from safenet_core.prompts import pathplanning as pp_prompts

GOLDEN = Path(__file__).parent / "golden"


def _cases() -> dict[str, str]:
    env, order = bw.generate(np.random.default_rng(0), 6)
    v = bw_prompts.BlockPromptVariant(collection="pack", rules="constraints", answer="answer", separator=";")
    path_env = pp.generate(np.random.default_rng(0), size=(7, 7), obstacles=(2, 2), level="small")
    pv = pp_prompts.PathPromptVariant(agent="drone", start="kickoff point", axes="ij", brackets="[]")
    plan = pp_prompts.example_plan()
    return {
        "blockworld_prompt.txt": bw_prompts.render_prompt(env, v) + "\n",
        "blockworld_answer.txt": bw_prompts.render_answer(order, v) + "\n",
        "pathplanning_prompt.txt": pp_prompts.render_prompt(path_env, pv) + "\n",
        "pathplanning_answer.txt": pp_prompts.render_answer(plan, pv) + "\n",
        # The representation augmentations (IV-C2): other spellings, parentheses and decimals.
        "blockworld_prompt_words_full_float.txt": bw_prompts.render_prompt(
            env, v.model_copy(update={"notation": "words", "parens": "full", "numbers": "float"})
        )
        + "\n",
        "pathplanning_prompt_ascii_float.txt": pp_prompts.render_prompt(
            path_env, pv.model_copy(update={"notation": "ascii", "numbers": "float"})
        )
        + "\n",
    }


@pytest.mark.parametrize("name", sorted(_cases()))
def test_prompt_text_is_unchanged(name: str) -> None:
    text = _cases()[name]
    path = GOLDEN / name
    if os.environ.get("SAFENET_UPDATE_GOLDEN"):
        path.write_text(text, encoding="utf-8")
    assert path.read_text(encoding="utf-8") == text, f"{name} changed; see this module's docstring"
