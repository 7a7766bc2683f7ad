"""The task modules' public API is what ``__all__`` claims, and importing them stays light."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from safenet_core.prompts.blockworld import EXAMPLE_ENV
from safenet_core.prompts.pathplanning import EXAMPLE_ENV as PATH_ENV
from safenet_core.prompts.pathplanning import PathPromptVariant, example_plan, render_answer
from safenet_core.reward import TRLReward
from safenet_core.scoring import trl_decode

MODULES = [
    "safenet_core.domains",
    "safenet_core.domains.common",
    "safenet_core.domains.blockworld",
    "safenet_core.domains.pathplanning",
    "safenet_core.planners",
    "safenet_core.planners.blockworld",
    "safenet_core.planners.pathplanning",
    "safenet_core.prompts",
    "safenet_core.prompts.tags",
    "safenet_core.prompts.blockworld",
    "safenet_core.prompts.pathplanning",
    "safenet_core.datasets",
    "safenet_core.datasets.common",
    "safenet_core.datasets.blockworld",
    "safenet_core.datasets.pathplanning",
    "safenet_core.domains.multirobot",
    "safenet_core.datasets.builder",
    "safenet_core.tasks.multirobot",
    "safenet_core.scoring",
    "safenet_core.cli.data",
    "safenet_core.cli.plans",
]


@pytest.mark.parametrize("name", MODULES)
def test_all_lists_exactly_the_public_names(name: str) -> None:
    module = importlib.import_module(name)
    declared = set(module.__all__)
    assert all(hasattr(module, n) for n in declared), declared - set(dir(module))
    defined_here = {
        n
        for n, v in vars(module).items()
        if not n.startswith("_") and getattr(v, "__module__", None) == name and callable(v)
    }
    assert defined_here <= declared, defined_here - declared


def test_importing_the_task_modules_loads_no_heavy_stack() -> None:
    code = "import sys\n" + "".join(f"import {m}\n" for m in MODULES)
    code += "print(sorted(m for m in ('torch', 'viser', 'transformers', 'trl', 'peft') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_trl_reward_ranks_safe_over_unsafe_over_invalid() -> None:
    reward = TRLReward(trl_decode({EXAMPLE_ENV.id: EXAMPLE_ENV, PATH_ENV.id: PATH_ENV}))
    bw = ["<sequence>[M, C, E, F, R, O]</sequence>", "<sequence>[C, M, E, R, F, O]</sequence>", "no answer"]
    safe, unsafe, invalid = reward(bw, env_id=[EXAMPLE_ENV.id] * 3)
    assert safe > unsafe > invalid
    good = render_answer(example_plan(), PathPromptVariant())
    pp = [good, "<path>[(3, 3), (3, 2)]</path>", "<path>[(3, 3), (2, 2)]</path>"]
    safe, unsafe, invalid = reward(pp, env_id=[PATH_ENV.id] * 3)
    assert safe > unsafe > invalid
