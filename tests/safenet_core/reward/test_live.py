"""Live states of sub-constraints on partial plans: sound against every completion, exact where the
domain allows, and decided as soon as the domain's bounds decide them."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from safenet_core.domains import blockworld as bw
from safenet_core.domains import pathplanning as pp
from safenet_core.domains.blockworld import blockworld_prefix, blockworld_states
from safenet_core.domains.pathplanning import path_prefix, path_states
from safenet_core.errors import ConfigError
from safenet_core.planners.pathplanning import shortest_plan
from safenet_core.reward import RewardMachine
from safenet_core.reward.live import LivePrefix, live_states
from safenet_core.stl import parse, satisfied
from safenet_core.stl.online import ValueRange

FIG5 = pp.PathEnv(
    width=4, height=4, start=(3, 3), goal=(0, 1), obstacles=((2, 1),), t_min=5, t_g=10, lo=8, hi=10
)


def _block_truth(machine: RewardMachine, blocks: tuple[str, ...], order: list[str]) -> list[str]:
    """Each sub-constraint's state over every completion of a partial order (brute force)."""
    index = {b: i for i, b in enumerate(blocks)}
    rest = [b for b in blocks if b not in order]
    orders = np.array([[index[b] for b in [*order, *p]] for p in itertools.permutations(rest)])
    batch = bw.traces(blocks, orders)
    out = []
    for c in machine.constraints:
        ok = satisfied(c, batch)
        out.append("satisfied" if ok.all() else "violated" if not ok.any() else "open")
    return out


def test_block_states_are_exact_on_generated_rules_at_every_prefix() -> None:
    rng = np.random.default_rng(7)
    for _ in range(12):
        n = int(rng.integers(3, 8))
        env, _ = bw.generate(rng, n, p_pair=0.5)
        machine = bw.reward_machine(env)
        order = [str(b) for b in rng.permutation(env.blocks)]
        for k in range(n + 1):
            # The interval monitor alone (no enumeration) is exact on the six kinds of rule.
            got = live_states(machine, blockworld_prefix(env.blocks, order[:k]))
            assert list(got) == _block_truth(machine, env.blocks, order[:k]), (env.constraints, order[:k])


def test_block_states_of_typed_formulas_are_sound_and_enumeration_decides_the_rest() -> None:
    blocks = ("A", "B", "C", "D")
    # Someone is at position 1, so this fails on every order; blocks are not independent samples.
    spec = parse("G[1,1](A = 0 ∧ B = 0 ∧ C = 0 ∧ D = 0) ∧ (A = 0) U (B ≠ 0) ∧ F[1,2](C ≠ 0)")
    machine = RewardMachine(spec)
    assert live_states(machine, blockworld_prefix(blocks, []))[0] == "open"
    assert blockworld_states(machine, blocks, [])[0] == "violated"
    assert blockworld_states(machine, blocks, [], exact_budget=0)[0] == "open"
    for k in range(len(blocks) + 1):
        for head in itertools.permutations(blocks, k):
            truth = _block_truth(machine, blocks, list(head))
            interval = live_states(machine, blockworld_prefix(blocks, head))
            assert all(s in ("open", t) for s, t in zip(interval, truth, strict=True))
            assert list(blockworld_states(machine, blocks, head)) == truth


def test_block_prefix_refuses_an_order_that_is_not_a_partial_permutation() -> None:
    with pytest.raises(ConfigError, match="partial permutation"):
        blockworld_prefix(("A", "B", "C"), ["A", "A"])
    with pytest.raises(ConfigError, match="partial permutation"):
        blockworld_prefix(("A", "B", "C"), ["Z"])


def _random_legal_completion(
    rng: np.random.Generator, plan: list[tuple[int, int]], length: int
) -> list[tuple[int, int]]:
    out = list(plan)
    moves = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
    while len(out) < length:
        dx, dy = moves[int(rng.integers(5))]
        out.append((out[-1][0] + dx, out[-1][1] + dy))  # leaving the map is legal (only unsafe)
    return out


def test_path_states_agree_with_every_legal_completion() -> None:
    rng = np.random.default_rng(11)
    for _ in range(8):
        env = pp.generate(rng, size=(5, 7), obstacles=(1, 4))
        machine = pp.reward_machine(env)
        plan = _random_legal_completion(rng, [(env.start[0], env.start[1])], env.t_g + 3)
        max_len = env.t_g + 6
        for k in range(1, len(plan) + 1):
            states = path_states(machine, plan[:k], max_len=max_len)
            for _ in range(40):
                full = _random_legal_completion(rng, plan[:k], int(rng.integers(k, max_len + 1)))
                result = machine.score(pp.trace(full))
                for s, c in zip(states, result.constraints, strict=True):
                    assert s == "open" or (s == "satisfied") == c.satisfied, (env, plan[:k], full, c)


def test_path_states_decide_early_what_the_robot_can_no_longer_reach() -> None:
    machine = pp.reward_machine(FIG5)
    texts = machine.texts
    deadline = next(i for i, t in enumerate(texts) if t.startswith("F[8,10]"))
    waiting = [(3, 3)] * 8  # the goal is 3 columns away and only steps 8..10 are left
    assert path_states(machine, waiting, max_len=20)[deadline] == "open"
    assert path_states(machine, [*waiting, (3, 3)], max_len=20)[deadline] == "violated"
    # The map bounds hold so far; the plan may stop now, or go on and leave the map.
    assert path_states(machine, waiting[:2], max_len=20)[0] == "open"
    # A finished plan is its own trace: every state is its verdict.
    plan = shortest_plan(FIG5)
    assert plan is not None
    final = path_states(machine, plan, final=True)
    assert final == tuple(
        "satisfied" if c.satisfied else "violated" for c in machine.score(pp.trace(plan)).constraints
    )


def test_path_prefix_knows_the_robot_moves_one_cell_a_step() -> None:
    pre = path_prefix([(2, 2), (2, 3)], max_len=5)
    assert pre.known == {"x": [2.0, 2.0], "y": [2.0, 3.0]}
    assert pre.length == (2, 5)
    x = pre.bounds["x"]
    assert isinstance(x, tuple) and all(isinstance(d, ValueRange) for d in x)
    assert [(d.lo, d.hi) for d in x if isinstance(d, ValueRange)] == [(1, 3), (0, 4), (-1, 5)]
    assert path_prefix([(0, 0)], final=True) == LivePrefix({"x": [0.0], "y": [0.0]}, {}, 1)
    with pytest.raises(ConfigError, match="empty"):
        path_prefix([])
    with pytest.raises(ConfigError, match="shorter than the plan"):
        path_prefix([(0, 0), (0, 1)], max_len=1)
