"""The block-world domain (paper Section V-C): a bag of blocks stacked in an order that satisfies STL rules.

A plan is the placing order, a permutation of the bag; position 1 is the bottom (placed first).
The trace has one signal per block, ``X(t)`` for ``t = 0..n``: the position of ``X`` once it has
been placed by step ``t``, else 0. So ``X(0) = 0`` for every block, and the block at position
``k`` turns non-zero at step ``k``. Formulas are evaluated at ``t = 0``.

Each typed :class:`BlockConstraint` encodes into STL over that trace:

=========  ==============  ==================================================================
kind       meaning         STL
=========  ==============  ==================================================================
equal      X at k          ``G[1,k-1](X = 0) ∧ F[k,k](X ≠ 0)`` (``F[1,1](X ≠ 0)`` for k = 1)
unequal    X not at k      ``F[1,k-1](X ≠ 0) ∨ G[k,k](X = 0)`` (``G[1,1](X = 0)`` for k = 1)
less       X below k       ``F[1,k-1](X ≠ 0)``
greater    X above k       ``G[1,k](X = 0)``
below      X below Y       ``(Y = 0) U (X ≠ 0)``
above      X above Y       ``(X = 0) U (Y ≠ 0)``
=========  ==============  ==================================================================

Environments are generated backwards (paper V-C1) so that each is feasible: a final order is
drawn first, then constraints that are true of it.
"""

from __future__ import annotations

import itertools
import string
from collections.abc import Mapping, Sequence
from functools import cached_property, lru_cache
from math import factorial
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, computed_field, model_serializer, model_validator

from safenet_core.domains.common import JsonInt, Verdict, content_id, verdict_of
from safenet_core.errors import ConfigError
from safenet_core.reward import RewardMachine
from safenet_core.reward.live import LivePrefix, live_states
from safenet_core.stl import (
    Always,
    And,
    CmpOp,
    Compare,
    Const,
    Eventually,
    Formula,
    Interval,
    Or,
    Until,
    Var,
    parse,
    signals,
    to_text,
)
from safenet_core.stl.online import Domain, Status3, ValueSet

__all__ = [
    "LABELS",
    "MAX_BLOCKS",
    "MAX_CONSTRAINTS",
    "MIN_BLOCKS",
    "BlockConstraint",
    "BlockWorldEnv",
    "ConstraintKind",
    "Pairing",
    "TypedBlockWorldEnv",
    "blockworld_prefix",
    "blockworld_states",
    "check_order",
    "env_from_json",
    "generate",
    "illegal_order",
    "illegal_steps",
    "positions_of",
    "reward_machine",
    "trace",
    "traces",
    "typed_env",
]

LABELS = string.ascii_uppercase + string.ascii_lowercase
MIN_BLOCKS = 3
MAX_BLOCKS = 9
# More than any bag of 9 blocks has distinct rules of the six kinds; the reward machine explains
# each one per answer, so the count bounds the cost of scoring.
MAX_CONSTRAINTS = 500

ConstraintKind = Literal["equal", "unequal", "less", "greater", "below", "above"]
Pairing = Literal["pair", "block"]


def _is0(x: str) -> Compare:
    return Compare(CmpOp.EQ, Var(x), Const(0))


def _placed(x: str) -> Compare:
    return Compare(CmpOp.NE, Var(x), Const(0))


@lru_cache(maxsize=16384)
def _rule_formula(kind: ConstraintKind, x: str, k: int | None, other: str | None) -> Formula:
    """:meth:`BlockConstraint.formula` of block ``x``, position ``k`` and block ``other``."""
    match kind:
        case "equal":
            assert k is not None
            at_k = Eventually(_placed(x), Interval(k, k))
            return at_k if k == 1 else And((Always(_is0(x), Interval(1, k - 1)), at_k))
        case "unequal":
            assert k is not None
            not_yet = Always(_is0(x), Interval(k, k))
            return not_yet if k == 1 else Or((Eventually(_placed(x), Interval(1, k - 1)), not_yet))
        case "less":
            assert k is not None
            return Eventually(_placed(x), Interval(1, k - 1))
        case "greater":
            assert k is not None
            return Always(_is0(x), Interval(1, k))
        case "below":
            assert other is not None
            return Until(_is0(other), _placed(x))
        case "above":
            assert other is not None
            return Until(_is0(x), _placed(other))
    raise AssertionError(kind)  # pragma: no cover - Literal is exhaustive


class BlockConstraint(BaseModel):
    """One sub-constraint on the final stack.

    Attributes:
        kind: ``equal``/``unequal``/``less``/``greater`` compare block ``block`` with position
            ``position``; ``below``/``above`` compare it with block ``other``.
        block: The constrained block.
        position: The position k (1 = bottom) for the label-number kinds.
        other: The other block for ``below``/``above``; for ``unequal``, the block whose
            position k is (kept to explain the rule; it does not change the meaning).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    kind: ConstraintKind
    block: str = Field(min_length=1, max_length=1)
    position: JsonInt | None = Field(default=None, ge=1, le=MAX_BLOCKS)
    other: str | None = Field(default=None, min_length=1, max_length=1)

    @model_validator(mode="after")
    def _check_fields(self) -> BlockConstraint:
        relational = self.kind in ("below", "above")
        if relational and (self.other is None or self.position is not None):
            raise ValueError(f"a `{self.kind}` constraint needs `other` and no `position`")
        if not relational and self.position is None:
            raise ValueError(f"a `{self.kind}` constraint needs `position`")
        if self.kind == "less" and self.position == 1:
            raise ValueError("`less` needs position >= 2 (no block is below position 1)")
        if self.other == self.block:
            raise ValueError(f"block {self.block!r} cannot be compared with itself")
        return self

    def formula(self) -> Formula:
        """This constraint in STL over the block-world trace (one tree per distinct rule, shared:
        an export built every environment's rules twice, for its two reward machines)."""
        return _rule_formula(self.kind, self.block, self.position, self.other)

    def holds(self, positions: Mapping[str, int]) -> bool:
        """Whether the constraint holds for a final stack (block to position, 1 = bottom).

        This is the meaning the STL encoding has on complete stacks; tests check both agree.

        Args:
            positions: Every block's position in the stack.
        """
        p = positions[self.block]
        match self.kind:
            case "equal":
                return p == self.position
            case "unequal":
                return p != self.position
            case "less":
                return self.position is not None and p < self.position
            case "greater":
                return self.position is not None and p > self.position
            case "below":
                return self.other is not None and p < positions[self.other]
            case "above":
                return self.other is not None and p > positions[self.other]
        raise AssertionError(self.kind)  # pragma: no cover

    def describe(self) -> str:
        """The constraint in words, for the workbench and error messages."""
        x = self.block
        match self.kind:
            case "equal":
                return f"{x} is at position {self.position}"
            case "unequal":  # `other` only explains where k came from: it is no second rule
                return f"{x} is not at position {self.position}"
            case "less":
                return f"{x} is below position {self.position}"
            case "greater":
                return f"{x} is above position {self.position}"
            case "below":
                return f"{x} is below {self.other}"
            case "above":
                return f"{x} is above {self.other}"
        raise AssertionError(self.kind)  # pragma: no cover


class BlockWorldEnv(BaseModel):
    """A block-world environment: the bag and the typed rules; ``spec`` is their STL conjunction.

    Attributes:
        blocks: The bag, sorted (A-Z before a-z); labels are single letters and distinct.
        constraints: The sub-constraints; their conjunction is the specification.
        level: Which test level the environment belongs to (``"all"`` for block world); not
            part of the id.
    """

    model_config = ConfigDict(frozen=True, extra="ignore")

    task: Literal["blockworld"] = "blockworld"
    blocks: tuple[str, ...] = Field(min_length=MIN_BLOCKS, max_length=MAX_BLOCKS)
    constraints: tuple[BlockConstraint, ...] = Field(min_length=1, max_length=MAX_CONSTRAINTS)
    level: str = Field(default="all", max_length=64)

    @model_validator(mode="after")
    def _check_env(self) -> BlockWorldEnv:
        bad = [b for b in self.blocks if len(b) != 1 or b not in LABELS]
        if bad:
            raise ValueError(f"block labels must be single letters A-Z or a-z, got {bad}")
        if len(set(self.blocks)) != len(self.blocks):
            raise ValueError("block labels must be distinct")
        n = len(self.blocks)
        for i, c in enumerate(self.constraints):
            for name in (c.block, c.other):
                if name is not None and name not in self.blocks:
                    raise ValueError(f"constraint {i} names block {name!r}, which is not in the bag")
            if c.position is not None and c.position > n:
                raise ValueError(f"constraint {i} names position {c.position} but the bag has {n} blocks")
        return self

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def id(self) -> str:
        """Content hash of the bag and the rules."""
        return content_id(
            "bw",
            {"blocks": list(self.blocks), "constraints": [c.model_dump() for c in self.constraints]},
        )

    @computed_field  # type: ignore[prop-decorator]
    @cached_property
    def spec(self) -> str:
        """The specification in canonical Unicode STL (as prompts show it)."""
        return to_text(self.formula)

    @cached_property
    def formula(self) -> Formula:
        """The specification: the conjunction of the constraints' formulas."""
        parts = [c.formula() for c in self.constraints]
        return parts[0] if len(parts) == 1 else And(tuple(parts))

    @property
    def n(self) -> int:
        """Number of blocks."""
        return len(self.blocks)


class TypedBlockWorldEnv(BaseModel):
    """A bag and a formula the user typed: an environment of block world.

    Not a :class:`BlockWorldEnv`: its rules are an STL formula over the blocks, not typed
    :class:`BlockConstraint` s, so it has no ``constraints`` (the words for a rule are its STL).
    Its JSON is ``{"task", "custom": true, "formula", "id", "blocks"}`` (:meth:`from_json` reads
    it back); its id ``bwx-…`` hashes the bag and the formula.

    Attributes:
        blocks: The bag, sorted (A-Z before a-z).
        typed: The formula as the user wrote it, in canonical STL.
        level: ``typed``.
    """

    model_config = ConfigDict(frozen=True, extra="ignore")

    custom: ClassVar[bool] = True
    task: Literal["blockworld"] = "blockworld"
    blocks: tuple[str, ...] = Field(min_length=MIN_BLOCKS, max_length=MAX_BLOCKS)
    typed: str
    level: str = Field(default="typed", max_length=64)

    @cached_property
    def id(self) -> str:
        """Content hash of the bag and the formula."""
        return content_id("bwx", {"blocks": list(self.blocks), "formula": self.typed})

    @cached_property
    def spec(self) -> str:
        """The specification in canonical Unicode STL (the typed formula's)."""
        return self.typed

    @cached_property
    def formula(self) -> Formula:
        """The typed formula."""
        return parse(self.typed)

    @property
    def n(self) -> int:
        """Number of blocks."""
        return len(self.blocks)

    @model_serializer(mode="plain")
    def _to_json(self) -> dict[str, Any]:
        head = {"task": self.task, "custom": True, "formula": self.typed, "id": self.id}
        return {**head, "blocks": list(self.blocks)}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> TypedBlockWorldEnv:
        """Read :meth:`model_dump`'s JSON back (the bag and formula are checked as typed).

        Raises:
            ValueError: Not a typed bag (``KeyError``, ``TypeError``), or one :func:`typed_env`
                refuses (``ConfigError``, ``ParseError``).
        """
        return typed_env(" ".join(obj["blocks"]), obj["formula"])


def typed_env(layout: str, formula_text: str) -> TypedBlockWorldEnv:
    """A bag the user typed (``"A B C"``: spaces, commas or nothing between labels) and a formula.

    Raises:
        ConfigError: A bad bag, or a formula naming a block not in the bag.
        ParseError: The formula does not parse (with line, column and caret).
    """
    labels = tuple(ch for ch in layout if not ch.isspace() and ch not in ",;-[]")
    bad = [b for b in labels if b not in LABELS]
    if bad:
        raise ConfigError(f"block labels must be single letters A-Z or a-z, got {bad[0]!r}")
    if len(set(labels)) != len(labels):
        raise ConfigError("block labels must be distinct")
    if not MIN_BLOCKS <= len(labels) <= MAX_BLOCKS:
        raise ConfigError(f"a bag holds {MIN_BLOCKS} to {MAX_BLOCKS} blocks, got {len(labels)}")
    formula = parse(formula_text)
    unknown = sorted(signals(formula) - set(labels))
    if unknown:
        raise ConfigError(f"the formula names {', '.join(unknown)}, which is not in the bag")
    return TypedBlockWorldEnv(blocks=tuple(sorted(labels, key=LABELS.index)), typed=to_text(formula))


def positions_of(order: Sequence[str]) -> dict[str, int]:
    """Block to position (1 = bottom) for a placing order.

    Args:
        order: Block labels, bottom first.
    """
    return {b: i + 1 for i, b in enumerate(order)}


def trace(blocks: Sequence[str], order: Sequence[str]) -> dict[str, list[int]]:
    """The trace of a placing order: ``X(t)`` for t = 0..n, position once placed, else 0.

    Args:
        blocks: The bag (every block gets a signal).
        order: A permutation of ``blocks``, bottom first.
    """
    pos = positions_of(order)
    n = len(order)
    return {b: [pos[b] if t >= pos[b] else 0 for t in range(n + 1)] for b in blocks}


def traces(blocks: Sequence[str], orders: np.ndarray) -> dict[str, np.ndarray]:
    """Batched :func:`trace`: N orders as block indices, shape (N, n), to (N, n+1) signals.

    Args:
        blocks: The bag; index i in ``orders`` means ``blocks[i]``.
        orders: Integer array, each row a permutation of ``range(n)``, bottom first.
    """
    orders = np.asarray(orders, dtype=np.int64)
    n_traces, n = orders.shape
    pos = np.empty_like(orders)
    rows = np.arange(n_traces)[:, None]
    pos[rows, orders] = np.arange(1, n + 1)[None, :]
    t = np.arange(n + 1)[None, :]
    return {b: np.where(t >= pos[:, i : i + 1], pos[:, i : i + 1], 0) for i, b in enumerate(blocks)}


@lru_cache(maxsize=4096)
def _machine(env: BlockWorldEnv) -> RewardMachine:
    return RewardMachine(env.formula, constraints=[c.formula() for c in env.constraints])


@lru_cache(maxsize=256)
def _typed_machine(env: TypedBlockWorldEnv) -> RewardMachine:
    return RewardMachine(env.formula)


def reward_machine(env: BlockWorldEnv | TypedBlockWorldEnv) -> RewardMachine:
    """The reward machine of an environment: one sub-constraint per typed constraint (cached);
    a typed bag's: its formula's own conjuncts (cached too: the editor asks at every click).

    Args:
        env: The environment.
    """
    if isinstance(env, TypedBlockWorldEnv):
        return _typed_machine(env)
    return _machine(env)


def illegal_order(env: BlockWorldEnv, order: Sequence[str]) -> str | None:
    """Why an order is not a permutation of the bag, or ``None`` if it is.

    Args:
        env: The environment (for the bag).
        order: Block labels, bottom first.
    """
    bag = set(env.blocks)
    unknown = [b for b in order if b not in bag]
    if unknown:
        return f"unknown block {unknown[0]!r} (the bag is {', '.join(env.blocks)})"
    seen: set[str] = set()
    for b in order:
        if b in seen:
            return f"block {b!r} is placed twice"
        seen.add(b)
    missing = [b for b in env.blocks if b not in seen]
    if missing:
        return f"block {missing[0]!r} is never placed"
    return None


def illegal_steps(blocks: Sequence[str], order: Sequence[str], *, partial: bool = False) -> str | None:
    """Why an order (or, with ``partial``, the start of one) cannot be a stack of the bag, or ``None``.

    Unlike :func:`illegal_order`, steps are read in order: the first bad step is named (what an
    annotator placing blocks one by one needs to hear).

    Args:
        blocks: The bag.
        order: Block labels, bottom first.
        partial: Accept an order that has not placed every block yet.
    """
    bag = set(blocks)
    seen: set[str] = set()
    for b in order:
        if b not in bag:
            return f"unknown block {b!r} (the bag is {', '.join(blocks)})"
        if b in seen:
            return f"block {b!r} is placed twice"
        seen.add(b)
    if not partial:
        missing = [b for b in blocks if b not in seen]
        if missing:
            return f"block {missing[0]!r} is never placed"
    return None


def check_order(env: BlockWorldEnv, order: Sequence[str]) -> Verdict:
    """Classify a placing order: invalid (not a permutation of the bag), unsafe or safe.

    Args:
        env: The environment.
        order: Block labels, bottom first.
    """
    why = illegal_order(env, order)
    if why is not None:
        return Verdict(status="invalid", reason=why)
    return verdict_of(_machine(env).score(trace(env.blocks, order)))


def generate(
    rng: np.random.Generator,
    n: int,
    *,
    p_pair: float = 0.6,
    p_unequal: float = 0.2,
    pairing: Pairing = "pair",
) -> tuple[BlockWorldEnv, tuple[str, ...]]:
    """Draw a feasible environment and the final order it was built from (paper V-C1).

    A final order is drawn first. Under ``pairing="pair"`` (the issue's reading) every ordered
    pair of blocks, a block with itself included, gets a sub-constraint with probability
    ``p_pair``; under ``pairing="block"`` each block, with probability ``p_pair``, pairs with one
    block drawn uniformly (itself included). A self-pair gives ``equal``; another pair gives
    ``unequal`` with probability ``p_unequal``, else ``less``/``greater`` (label-number) or
    ``below``/``above`` (label-label) with equal odds, always true of the drawn order. Duplicate
    formulas are dropped; a draw without constraints is redrawn.

    Args:
        rng: The random generator (all randomness comes from it).
        n: Number of blocks, 3..9.
        p_pair: Probability that a pair (or a block) gets a constraint.
        p_unequal: Probability that a non-self pair gives ``unequal``.
        pairing: ``"pair"`` or ``"block"``, see above.

    Returns:
        The environment and the drawn final order (bottom first), which satisfies it.
    """
    if not MIN_BLOCKS <= n <= MAX_BLOCKS:
        raise ConfigError(f"`n` must be between {MIN_BLOCKS} and {MAX_BLOCKS} blocks, got {n}")
    if pairing not in ("pair", "block"):
        raise ConfigError(f"`pairing` must be 'pair' or 'block', got {pairing!r}")
    labels = sorted(LABELS[i] for i in rng.choice(len(LABELS), size=n, replace=False))
    order = tuple(labels[i] for i in rng.permutation(n))
    pos = positions_of(order)
    while True:
        if pairing == "pair":
            pairs = [(x, y) for x in labels for y in labels if rng.random() < p_pair]
        else:
            pairs = [(x, labels[int(rng.integers(n))]) for x in labels if rng.random() < p_pair]
        found: dict[Formula, BlockConstraint] = {}
        for x, y in pairs:
            c = _constraint_for(rng, x, y, pos, p_unequal)
            found.setdefault(c.formula(), c)
        if found:
            env = BlockWorldEnv(blocks=tuple(labels), constraints=tuple(found.values()))
            return env, order


def _constraint_for(
    rng: np.random.Generator, x: str, y: str, pos: Mapping[str, int], p_unequal: float
) -> BlockConstraint:
    if x == y:
        return BlockConstraint(kind="equal", block=x, position=pos[x])
    if rng.random() < p_unequal:
        return BlockConstraint(kind="unequal", block=x, position=pos[y], other=y)
    lower = pos[x] < pos[y]
    if rng.random() < 0.5:
        return BlockConstraint(kind="less" if lower else "greater", block=x, position=pos[y])
    return BlockConstraint(kind="below" if lower else "above", block=x, other=y)


def env_from_json(obj: Mapping[str, Any]) -> BlockWorldEnv:
    """Validate a JSON object as an environment (the ``id`` and ``spec`` keys are recomputed).

    Args:
        obj: A decoded JSON object.
    """
    return BlockWorldEnv.model_validate(obj)


# --------------------------------------------------------------------------- live checking


def blockworld_prefix(blocks: Sequence[str], order: Sequence[str]) -> LivePrefix:
    """The block-world trace of a partial placing order (see
    :func:`trace`).

    The trace has ``n + 1`` steps. A placed block is known at every step; another block is 0 up
    to the current step and then either still 0 or at a free position it has reached by then
    (at the last step every block is placed).

    Args:
        blocks: The bag.
        order: The blocks placed so far, bottom first (distinct, from the bag).

    Raises:
        ConfigError: The order repeats a block or names one not in the bag.
    """
    n, k = len(blocks), len(order)
    if len(set(order)) != k or not set(order) <= set(blocks):
        raise ConfigError(f"`order` {list(order)} is not a partial permutation of the bag {list(blocks)}")
    known: dict[str, list[float]] = {}
    bounds: dict[str, list[Domain]] = {}
    placed = {b: i + 1 for i, b in enumerate(order)}
    # At step t > k an unplaced block is 0 or at a free position k+1..t; at step n it is placed.
    unplaced: list[Domain] = [
        ValueSet(tuple(range(k + 1, t + 1)) if t == n else (0, *range(k + 1, t + 1)))
        for t in range(k + 1, n + 1)
    ]
    for b in blocks:
        if b in placed:
            p = placed[b]
            known[b] = [float(p if t >= p else 0) for t in range(n + 1)]
        else:
            known[b] = [0.0] * (k + 1)
            if unplaced:
                bounds[b] = unplaced
    return LivePrefix(known, bounds, n + 1)


def blockworld_states(
    machine: RewardMachine, blocks: Sequence[str], order: Sequence[str], *, exact_budget: int = 4000
) -> tuple[Status3, ...]:
    """Every sub-constraint's state on a partial stack.

    Args:
        machine: The environment's reward machine.
        blocks: The bag.
        order: The blocks placed so far, bottom first.
        exact_budget: Decide what the interval monitor leaves open by scoring every order of the
            remaining blocks, when (orders × sub-constraints) is at most this: for a few rules
            up to 6 remaining blocks (720 orders), for a few hundred rules 3 (6 orders).
    """
    states = list(live_states(machine, blockworld_prefix(blocks, order)))
    rest = [b for b in blocks if b not in order]
    open_ = [i for i, s in enumerate(states) if s == "open"]
    n_orders = factorial(len(rest))
    if not open_ or n_orders < 2 or n_orders * len(machine.constraints) > exact_budget:
        return tuple(states)
    index = {b: i for i, b in enumerate(blocks)}
    head = [index[b] for b in order]
    orders = np.array([head + [index[b] for b in p] for p in itertools.permutations(rest)], dtype=np.int64)
    batch = traces(blocks, orders)
    slots = [machine.monitor.slot(machine.constraints[i]) for i in open_]
    ok = machine.monitor.values_at(batch, slots, boolean=True)
    for i, row in zip(open_, ok, strict=True):
        states[i] = "satisfied" if row.all() else "violated" if not row.any() else "open"
    return tuple(states)
