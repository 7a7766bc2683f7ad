"""The block-world datasets (paper V-C1): D_SFT, D_DPO and D_test.

- **D_SFT**: each environment is shown in ``sft_variants`` prompt variants (512 × 3 = 1536, the
  paper's upsampling); each (environment, variant) gets up to ``1 + sft_extra`` rows, one per
  distinct safe final state from the planner (the paper got 5,102 rows).
- **D_DPO**: per environment up to ``dpo_safe`` safe, ``dpo_unsafe`` unsafe and ``dpo_invalid``
  invalid answers, in one prompt variant, paired as :func:`~safenet_core.datasets.common.pairs`
  says (paper: 21,354 trajectories and 85,439 pairs).
- **D_test**: the environments only (``test.jsonl``).

Unsafe answers come from random orders and from swaps of safe ones (a violated ordering),
filtered by the reward machine; invalid ones from realistic corruptions of a safe answer.

Unsafe answers are ranked against each other (the paper's unsafe>unsafe pairs) by
:func:`rank_orders`, not by the reward machine's total: on the block-world trace the robustness of
``X ≠ 0`` is X's *position*, so the tanh shaping of satisfied sub-constraints rewards a block's
height, which says nothing about a better plan. The rank is fewer violated sub-constraints first,
then the time margin of the violated ones: their robustness on a clock encoding of the plan, in
steps (how late or early the violating blocks are placed). Orders with equal ranks make no pair.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from safenet_core.datasets.common import Trajectory
from safenet_core.domains import blockworld as bw
from safenet_core.errors import ConfigError
from safenet_core.planners.blockworld import solve
from safenet_core.prompts import blockworld as prompts
from safenet_core.reward import RewardMachine
from safenet_core.stl import (
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Implies,
    Next,
    Not,
    Or,
    Until,
    Var,
    to_text,
)

__all__ = [
    "BlockWorldDataConfig",
    "clock_formula",
    "clock_traces",
    "dpo_trajectories",
    "generate_envs",
    "rank_orders",
    "safe_orders",
]

_STATUSES = ("safe", "unsafe", "invalid")
_CORRUPTIONS = ("no-tag", "missing-block", "repeated-block", "unknown-block", "truncated", "prose")


@dataclass(frozen=True)
class BlockWorldDataConfig:
    """Sizes and sampling of the block-world datasets; the defaults are the paper's.

    Attributes:
        seed: Seed of every random choice; the same seed gives byte-identical files.
        n_sft: Environments in D_SFT.
        n_dpo: Environments in D_DPO.
        n_test: Environments in D_test.
        min_blocks: Fewest blocks per environment (>= 3).
        max_blocks: Most blocks per environment (<= 9).
        pairing: ``"block"``: each block pairs with one random block with probability 0.6;
            ``"pair"``: every ordered pair gets a constraint with probability 0.6. ``"block"``
            reproduces the paper's row count (≈5,500 SFT rows vs 5,102; ``"pair"`` gives ≈1,770
            because ~0.6·n² rules leave a single safe order) and its 3-4 rule examples.
        sft_variants: Prompt variants per D_SFT environment (upsampling).
        sft_extra: Extra safe final states per (environment, variant).
        dpo_safe: Safe answers per D_DPO environment, at most.
        dpo_unsafe: Unsafe answers per D_DPO environment, at most.
        dpo_invalid: Invalid answers per D_DPO environment, at most.
        chat: Write prompts and completions as conversations (``[{"role", "content"}]``).
    """

    seed: int = 0
    n_sft: int = 512
    n_dpo: int = 2047
    n_test: int = 512
    min_blocks: int = bw.MIN_BLOCKS
    max_blocks: int = bw.MAX_BLOCKS
    pairing: bw.Pairing = "block"
    sft_variants: int = 3
    sft_extra: int = 3
    dpo_safe: int = 3
    dpo_unsafe: int = 4
    dpo_invalid: int = 4
    chat: bool = False

    def __post_init__(self) -> None:
        for name in (
            "seed",
            "n_sft",
            "n_dpo",
            "n_test",
            "sft_extra",
            "dpo_safe",
            "dpo_unsafe",
            "dpo_invalid",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"`{name}` must be >= 0, got {getattr(self, name)}")
        if not bw.MIN_BLOCKS <= self.min_blocks <= self.max_blocks <= bw.MAX_BLOCKS:
            raise ConfigError(
                f"`min_blocks`..`max_blocks` must lie in {bw.MIN_BLOCKS}..{bw.MAX_BLOCKS}, "
                f"got {self.min_blocks}..{self.max_blocks}"
            )
        if not 1 <= self.sft_variants <= len(prompts.VARIANTS):
            raise ConfigError(
                f"`sft_variants` must be in 1..{len(prompts.VARIANTS)}, got {self.sft_variants}"
            )
        if self.dpo_invalid > len(_CORRUPTIONS):
            raise ConfigError(
                f"`dpo_invalid` must be at most {len(_CORRUPTIONS)} (one per kind of corruption)"
            )


def generate_envs(config: BlockWorldDataConfig) -> Iterator[tuple[str, bw.BlockWorldEnv, tuple[str, ...]]]:
    """Yield ``(split, env, drawn order)`` for sft, dpo then test; no id appears twice.

    Args:
        config: Sizes, seed and pairing.
    """
    rng = np.random.default_rng([config.seed, 0])
    seen: set[str] = set()
    for split, count in (("sft", config.n_sft), ("dpo", config.n_dpo), ("test", config.n_test)):
        made = 0
        while made < count:
            n = int(rng.integers(config.min_blocks, config.max_blocks + 1))
            env, order = bw.generate(rng, n, pairing=config.pairing)
            if env.id in seen:
                continue
            seen.add(env.id)
            made += 1
            yield split, env, order


def safe_orders(
    env: bw.BlockWorldEnv, drawn: tuple[str, ...], rng: np.random.Generator, k: int
) -> list[tuple[str, ...]]:
    """Up to ``k`` distinct safe orders: the drawn one first, then random ones from the planner."""
    if k <= 1:
        return [drawn]
    others = [o for o in solve(env, limit=64) if o != drawn]
    pick = rng.permutation(len(others))[: max(k - 1, 0)]
    return [drawn, *(others[int(i)] for i in pick)][:k]


def _corrupt(
    kind: str,
    order: tuple[str, ...],
    env: bw.BlockWorldEnv,
    v: prompts.BlockPromptVariant,
    rng: np.random.Generator,
) -> str:
    answer = prompts.render_answer(order, v)
    n = len(order)
    match kind:
        case "no-tag":
            return f"[{v.separator.join(order)}]"
        case "missing-block":
            i = int(rng.integers(n))
            return prompts.render_answer(order[:i] + order[i + 1 :], v)
        case "repeated-block":
            i = int(rng.integers(n))
            return prompts.render_answer((*order, order[i]), v)
        case "unknown-block":
            spare = [b for b in bw.LABELS if b not in env.blocks]
            i = int(rng.integers(n))
            fake = spare[int(rng.integers(len(spare)))]
            return prompts.render_answer((*order[:i], fake, *order[i + 1 :]), v)
        case "truncated":
            return answer[: int(rng.integers(1, len(answer) - len(v.answer) - 3))]
        case "prose":
            return (
                f"<{v.answer}>First place {order[0]} on the table, then stack the others on top "
                f"so that every rule holds.</{v.answer}>"
            )
    raise AssertionError(kind)  # pragma: no cover


def clock_formula(f: Formula) -> Formula:
    """A block-world formula over clock signals: ``X = 0`` becomes ``X < 0``, ``X ≠ 0`` becomes ``X > 0``.

    On :func:`clock_traces` it holds exactly when ``f`` holds on the position trace, and its
    robustness counts steps: how much earlier or later a block could be placed before the verdict
    changes (half-steps at the boundary).

    Args:
        f: A formula over block signals whose atoms compare a block with 0 (every typed rule's).

    Raises:
        ValueError: ``f`` has another kind of atom.
    """
    match f:
        case Compare(op=CmpOp.EQ, left=Var() as x, right=Const(value=0)):
            return Compare(CmpOp.LT, x, Const(0))
        case Compare(op=CmpOp.NE, left=Var() as x, right=Const(value=0)):
            return Compare(CmpOp.GT, x, Const(0))
        case Not(arg=g):
            return Not(clock_formula(g))
        case Next(arg=g):
            return Next(clock_formula(g))
        case And(args=gs):
            return And(tuple(clock_formula(g) for g in gs))
        case Or(args=gs):
            return Or(tuple(clock_formula(g) for g in gs))
        case Implies(left=a, right=b):
            return Implies(clock_formula(a), clock_formula(b))
        case Always(arg=g, interval=iv):
            return Always(clock_formula(g), iv)
        case Eventually(arg=g, interval=iv):
            return Eventually(clock_formula(g), iv)
        case Until(left=a, right=b, interval=iv):
            return Until(clock_formula(a), clock_formula(b), iv)
    raise ValueError(f"no clock form for {to_text(f)!r}: block-world atoms compare a block with 0")


def clock_traces(blocks: Sequence[str], orders: np.ndarray) -> dict[str, np.ndarray]:
    """The clock encoding of N orders: ``X(t) = t - p + 0.5`` for the block placed at step p.

    Negative before X is placed, positive from its step on, so the atoms of
    :func:`clock_formula` mean "not placed yet" and "placed".

    Args:
        blocks: The bag; index i in ``orders`` means ``blocks[i]``.
        orders: Integer array, each row a permutation of ``range(n)``, bottom first.
    """
    orders = np.asarray(orders, dtype=np.int64)
    n_orders, n = orders.shape
    pos = np.empty_like(orders)
    pos[np.arange(n_orders)[:, None], orders] = np.arange(1, n + 1)[None, :]
    t = np.arange(n + 1, dtype=np.float64)[None, :]
    return {b: t - pos[:, i : i + 1] + 0.5 for i, b in enumerate(blocks)}


@lru_cache(maxsize=16384)  # a rule's clock form, shared by every environment that has the rule
def _clock_rule(f: Formula) -> Formula:
    return clock_formula(f)


@lru_cache(maxsize=4096)
def _clock_machine(env: bw.BlockWorldEnv) -> RewardMachine:
    parts = [_clock_rule(c.formula()) for c in env.constraints]
    return RewardMachine(parts[0] if len(parts) == 1 else And(tuple(parts)), constraints=parts)


def rank_orders(env: bw.BlockWorldEnv, orders: Sequence[Sequence[str]]) -> list[tuple[float, float]]:
    """How unsafe orders rank against each other: ``(-violated, margin)``, higher is better.

    ``violated`` is the number of violated typed rules; ``margin`` (<= 0) sums their robustness
    on the clock encoding, in steps: a block placed one step too late scores -0.5, three steps
    -2.5 (for "X below Y" about half the gap, since either block may move). So an order that
    breaks fewer rules ranks first, then one that misses them by less time; neither depends on
    how high a block ends up, as the reward machine's shaping does.

    Args:
        env: The environment.
        orders: Permutations of the bag, bottom first.

    Raises:
        ConfigError: An order is no permutation of the bag (a repeated or missing block has no
            clock to rank: it read memory no block had written, so its rank was arbitrary).
    """
    if not orders:
        return []
    bag = sorted(env.blocks)
    for o in orders:
        if sorted(o) != bag:
            raise ConfigError(f"only whole orders of the bag {list(env.blocks)} are ranked, got {list(o)}")
    index = {b: i for i, b in enumerate(env.blocks)}
    idx = np.array([[index[b] for b in o] for o in orders])
    violated, margin = _clock_machine(env).violations(clock_traces(env.blocks, idx))
    return [(0.0 - v, float(m)) for v, m in zip(violated.tolist(), margin.tolist(), strict=True)]


def dpo_trajectories(
    env: bw.BlockWorldEnv,
    drawn: tuple[str, ...],
    v: prompts.BlockPromptVariant,
    rng: np.random.Generator,
    config: BlockWorldDataConfig,
) -> list[Trajectory]:
    """The safe, unsafe and invalid answers for one D_DPO environment, scored by the reward machine.

    Args:
        env: The environment.
        drawn: The order the environment was generated from (safe).
        v: The prompt variant the answers are written in.
        rng: The environment's random generator.
        config: How many answers of each class.
    """
    safe = safe_orders(env, drawn, rng, max(config.dpo_safe, 1))
    index = {b: i for i, b in enumerate(env.blocks)}
    n = env.n
    candidates: list[tuple[tuple[str, ...], str]] = []
    for j in range(4 * max(config.dpo_unsafe, 1)):
        if j % 2 == 0:
            base = list(safe[int(rng.integers(len(safe)))])
            a, b = (int(x) for x in rng.choice(n, size=2, replace=False))
            base[a], base[b] = base[b], base[a]
            candidates.append((tuple(base), "swap"))
        else:
            candidates.append((tuple(env.blocks[int(i)] for i in rng.permutation(n)), "random"))
    kept_safe = safe[: config.dpo_safe]
    orders = [*kept_safe, *(c for c, _ in candidates)]
    rewards, ok = bw.reward_machine(env).rewards(
        bw.traces(env.blocks, np.array([[index[b] for b in o] for o in orders]))
    )
    scores = list(zip(rewards.tolist(), ok.tolist(), strict=True))
    ranks = rank_orders(env, [c for c, _ in candidates])
    out: list[Trajectory] = []
    for o, (r, good) in zip(kept_safe, scores, strict=False):
        if not good:  # pragma: no cover - the planner's orders are safe, tests prove it
            raise AssertionError(f"planner order {o} is unsafe in {env.id}")
        out.append(Trajectory(prompts.render_answer(o, v), "safe", r, "planner"))
    seen: set[tuple[str, ...]] = set()
    unsafe: list[Trajectory] = []
    for (o, origin), (r, good), rank in zip(candidates, scores[len(kept_safe) :], ranks, strict=True):
        if not good and o not in seen and len(unsafe) < config.dpo_unsafe:
            seen.add(o)
            unsafe.append(Trajectory(prompts.render_answer(o, v), "unsafe", r, origin, rank))
    out.extend(unsafe)
    kinds = [_CORRUPTIONS[int(i)] for i in rng.permutation(len(_CORRUPTIONS))[: config.dpo_invalid]]
    for kind in kinds:
        text = _corrupt(kind, safe[int(rng.integers(len(safe)))], env, v, rng)
        # The parser has the last word: a corruption it would accept is not an invalid example.
        if prompts.classify(env, text).status == "invalid":
            out.append(Trajectory(text, "invalid", None, kind))
    return out
